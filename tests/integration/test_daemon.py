"""The real daemon over ZeroMQ (SIL, lockstep). No wall-clock timing is asserted anywhere: a VM freeze
only slows the loop down."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from mrairc_rt import protocol as proto
from mrairc_rt.clients.client import Client, DaemonError, DaemonTimeout, run_scan
from mrairc_rt.clients.recorder import read_recording


pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]

SCAN = dict(freq_hz=10.0, amplitude_um=2.0, offset_um=10.0, periods=5.0, hold_s=0.2)
#: status fields that bad input must not change (the IRC keeps fixed gains, so these are stable)
STABLE_FIELDS = ("state", "mode", "fault", "controller", "kd", "kt", "gamma_d", "gamma_t", "adapting",
                 "load_g", "y_d_um", "scan", "driver")


def snapshot(c: Client) -> dict:
    st = c.status()
    return {k: st[k] for k in STABLE_FIELDS}


def wait_for(pred, c: Client, timeout: float = 20.0, what: str = "condition") -> dict:
    t_end = time.monotonic() + timeout
    while True:
        st = c.status()
        if pred(st):
            return st
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}; last status: "
                                 f"{ {k: st.get(k) for k in ('state', 'mode', 'y_um', 'y_d_um', 'fault')} }")
        time.sleep(0.05)


# ---- scans ------------------------------------------------------------------------------------------------------
def test_scans_both_controllers_two_loads_mrairc_beats_irc_at_1000g(daemon):
    c, sub = daemon.client(), daemon.subscriber()
    st = c.wait_ready()
    assert st["state"] == "run" and st["driver"] == "sil" and st["hal"]["timing"] == "lockstep"
    res = {}
    for load in (0.0, 1000.0):
        c.set_load(load)
        for ctrl in ("irc", "mrairc"):
            c.set_controller(ctrl)
            rec = run_scan(c, sub, **SCAN)
            assert rec.finished, rec.event
            assert rec.gaps == 0
            yd, y = rec.metric_arrays()
            assert len(yd) == rec.reply["n_hold"] + rec.reply["n_scan"]
            # samples of the scan are contiguous and the reference starts at the old setpoint (no step)
            assert np.all(np.diff(rec.columns["seq"]) == 1)
            m = rec.metrics()
            dm = rec.event["metrics"]
            assert math.isfinite(m.rms_um) and math.isfinite(m.max_um)
            # the daemon's own Eqs. 21-22 over the same samples
            assert dm["rms_um"] == pytest.approx(m.rms_um, rel=1e-9)
            assert dm["max_um"] == pytest.approx(m.max_um, rel=1e-9)
            assert rec.event["controller_end"] == ctrl and rec.event["load_g"] == load
            assert rec.event["params"]["freq_hz"] == 10.0
            res[(load, ctrl)] = m.rms_um
    assert res[(1000.0, "mrairc")] < res[(1000.0, "irc")], res


def test_scan_approach_is_smooth_and_bounded(daemon):
    c, sub = daemon.client(), daemon.subscriber()
    c.set_controller("irc")
    c.set_load(0.0)
    c.set_setpoint(5.0, ramp_um_s=200.0)
    wait_for(lambda s: s["mode"] == "hold" and abs(s["y_d_um"] - 5.0) < 1e-9, c, what="move to 5 um")
    rec = run_scan(c, sub, **dict(SCAN, periods=2.0, offset_um=10.0, ramp_um_s=50.0))
    assert rec.finished
    seg, yd = rec.columns["seg"], rec.columns["y_d"]
    ramp = yd[seg == proto.SEG_MOVE]
    assert len(ramp) == rec.reply["n_ramp"] > 0
    assert ramp[0] - 5.0 < 1e-3 and ramp[-1] == pytest.approx(10.0)
    ts = rec.ts_s
    assert np.max(np.abs(np.diff(ramp))) / ts <= 50.0 * 1.001  # the ramp's peak velocity is the rate asked
    assert np.max(np.abs(np.diff(yd))) / ts <= 50.0 * 1.001  # and nothing else steps (raster: 40 um/s)
    assert np.max(np.abs(rec.columns["y"] - yd)) < 1.0  # the stage followed, no violent step


def test_live_set_load_mid_scan_moves_the_adaptive_gains(daemon):
    c, sub = daemon.client(), daemon.subscriber()
    c.set_load(0.0)
    c.set_controller("mrairc")
    c.adapt("run")
    sub.wait_connected()
    reply = c.start_scan(**dict(SCAN, periods=10.0))
    sid = reply["scan_id"]
    kd, kt, seqs = [], [], []
    seq_change = None
    event = None
    t_end = time.monotonic() + 60
    while time.monotonic() < t_end and event is None:
        r = sub.recv(0.5)
        if r is None:
            continue
        topic, msg = r
        if topic == "evt" and msg.get("scan_id") == sid and msg["event"] in ("scan_finished", "scan_aborted"):
            event = msg
        elif topic == "tel":
            idx = np.nonzero(np.asarray(msg["scan"]) == sid)[0]
            kd += list(np.asarray(msg["kd"])[idx])
            kt += list(np.asarray(msg["kt"])[idx])
            seqs += list(msg["seq0"] + idx)
            seg = np.asarray(msg["seg"])[idx]
            if seq_change is None and np.any(seg == proto.SEG_RASTER):
                # live, mid-raster; the change takes effect at the daemon's sequence number after the reply (the
                # subscriber may lag behind the loop on a busy machine: the daemon's count decides)
                c.set_load(1000.0)
                seq_change = c.status()["seq"]
    assert event is not None and event["event"] == "scan_finished", event
    assert seq_change is not None and seq_change < event["seq_end"] - 3000, (seq_change, event["seq_end"])
    kd, kt, seqs = np.array(kd), np.array(kt), np.array(seqs)
    before, after = seqs < seq_change, seqs >= seq_change
    kd0, kt0 = kd[before][-1], kt[before][-1]
    moved = max(np.max(np.abs(kd[after] - kd0)) / kd0, np.max(np.abs(kt[after] - kt0)) / kt0)
    assert moved > 1e-3, (kd0, kt0, kd[-1], kt[-1])
    assert event["load_g"] == 1000.0
    c.set_load(0.0)


def test_status_stats_and_telemetry_show_the_mmst_law_and_its_load_estimate(daemon):
    c, sub = daemon.client(), daemon.subscriber()
    c.set_controller("mrairc")
    c.adapt("run")
    c.set_load(1000.0)
    rec = run_scan(c, sub, **SCAN)
    assert rec.finished
    st = c.status()
    assert st["law"] == "mmst" and st["controller"] == "mrairc" and st["adapting"] is True
    assert st["load_g"] == 1000.0 and 500.0 <= st["load_est_g"] <= 1500.0, st["load_est_g"]
    t_end, stats, block = time.monotonic() + 10, None, None
    while time.monotonic() < t_end and (stats is None or block is None):
        r = sub.recv(0.5)
        if r is not None and r[0] == "stats":
            stats = r[1]
        elif r is not None and r[0] == "tel":
            block = r[1]
    assert stats is not None and stats["law"] == "mmst" and 500.0 <= stats["load_est_g"] <= 1500.0
    assert {"kd", "kt", "adapting", "ticks", "late_p99_us", "percentiles_age_ms"} <= set(stats)
    assert block is not None and block["law"] == "mmst" and 500.0 <= block["load_est_g"] <= 1500.0
    c.set_load(0.0)


def test_status_options_and_requests_in_flight_together(daemon):
    import zmq

    c = daemon.client()
    st = c.status()
    t = st["timing"]
    assert t["percentiles_age_ms"] >= 0 and t["late_p50_us"] is not None and "stall_log" not in st
    fresh = c.request("status", fresh=True, stall_log=True)
    assert fresh["timing"]["ticks"] >= t["ticks"] and set(fresh) == set(st) | {"stall_log"}
    log = fresh["stall_log"]
    assert log["clock"] == "CLOCK_MONOTONIC ns" and log["dropped"] >= 0
    assert all(len(e) == 2 and e[0] <= e[1] <= time.perf_counter_ns() for e in log["episodes"])
    assert len(log["episodes"]) == min(256, fresh["timing"]["stalls"])
    h = c.status(histograms=True)
    assert sum(n for _edge, n in h["histograms"]["late_ns"]) >= h["timing"]["ticks"] > 0  # bins read a few ticks later
    # the reply decodes with msgpack's defaults, as docs/protocol.md's example does (no integer map keys)
    raw = c.call_raw(proto.encode_request("status", histograms=True))
    assert msgpack.unpackb(msgpack.packb(raw))["ok"]
    req = zmq.Context.instance().socket(zmq.REQ)
    req.setsockopt(zmq.LINGER, 0)
    req.connect(daemon.command_endpoint)
    try:
        req.send(msgpack.packb({"cmd": "status", "histograms": True}))
        assert req.poll(5000) and msgpack.unpackb(req.recv())["histograms"]["bin_ns"] == 1000
    finally:
        req.close(0)
    # several requests at once (DEALER: no lock-step): every one is answered, in order
    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(daemon.command_endpoint)
    try:
        for i in range(20):
            s.send_multipart([b"", proto.encode_request("status" if i % 2 else "set_load", **(
                {} if i % 2 else {"load_g": float(i)}))])
        replies = []
        while len(replies) < 20 and s.poll(5000):
            replies.append(proto.decode_message(s.recv_multipart()[-1]))
        assert len(replies) == 20 and all(r["ok"] for r in replies)
        assert [r["cmd"] for r in replies] == ["set_load", "status"] * 10
        assert replies[-1]["load_g"] == 18.0
    finally:
        s.close(0)
        ctx.term()
    c.set_load(0.0)


# ---- bad input ----------------------------------------------------------------------------------------------
def test_bad_input_gets_clear_errors_and_changes_nothing(daemon):
    c = daemon.client()
    c.set_controller("irc")  # fixed gains: the status snapshot is stable
    c.stop()
    wait_for(lambda s: s["mode"] == "hold", c, what="hold")
    before = snapshot(c)
    cases = [
        (b"\xc1\xc1garbage\xff", "not valid msgpack"),
        (b"", "empty request"),
        (msgpack.packb([1, 2, 3]), "must be a msgpack map"),
        (msgpack.packb("status"), "must be a msgpack map"),
        (msgpack.packb({"no_cmd": 1}), "no 'cmd'"),
        (msgpack.packb({"cmd": 42}), "'cmd' must be a string"),
        (proto.encode_request("launch_missiles"), "unknown command"),
        (proto.encode_request("set_load", load_g="heavy"), "must be a number"),
        (proto.encode_request("set_load", load_g=True), "must be a number"),
        (proto.encode_request("set_load", load_g=-5), "out of range"),
        (proto.encode_request("set_load", load_g=float("nan")), "must be finite"),
        (proto.encode_request("set_load"), "missing required parameter"),
        (proto.encode_request("set_setpoint", y_um=500.0), "outside the allowed range"),
        (proto.encode_request("set_controller", controller="pid"), "not one of"),
        (proto.encode_request("set_gains", kd=1e9), "outside its bounds"),  # the controller's own check
        (proto.encode_request("set_gains", kd="x", kt=300.0), "must be a number"),
        (proto.encode_request("set_gains", kt=300.0, gamma_d=float("inf")), "must be finite"),
        (proto.encode_request("set_gains"), "at least one of"),
        (proto.encode_request("adapt", mode="turbo"), "not one of"),
        (proto.encode_request("start_scan", freq_hz=-1), "out of range"),
        (proto.encode_request("start_scan", freq_hz=10, offset_um=99.9, amplitude_um=5), "outside the allowed"),
        (proto.encode_request("start_scan", freq_hz=0.001, periods=10), "more than the limit"),
        (proto.encode_request("start_scan", frequency=10), "unknown parameter"),
        (proto.encode_request("reset_fault"), "not in fault"),
        (proto.encode_request("status", pad="x" * 10000), "exceeds the limit"),  # under the socket cap
        ([proto.encode_request("status"), b"second frame"], "exactly one frame"),
    ]
    for raw, msg in cases:
        r = c.call_raw(raw)
        assert r["ok"] is False, (raw, r)
        assert msg in r["error"], (msg, r["error"])
        assert c.status()["state"] == "run"
    # kd inside the box but gains outside the stable set: rejected atomically (kt unchanged as well)
    r = c.call_raw(proto.encode_request("set_gains", kd=19000.0, kt=1900.0))
    assert r["ok"] is False and ("stable" in r["error"] or "bounds" in r["error"]), r
    after = snapshot(c)
    assert after == before
    with pytest.raises(DaemonError, match="unknown command"):
        c.request("nope")


def test_oversize_message_is_dropped_and_the_daemon_lives_on(daemon):
    from mrairc_rt.config import load_config

    c = daemon.client()
    c.set_controller("irc")
    before = snapshot(c)
    cap = load_config().zmq.max_message_bytes  # the socket's MAXMSGSIZE
    big = Client(daemon.command_endpoint, timeout=1.5)
    try:
        with pytest.raises(DaemonTimeout):
            big.call_raw(proto.encode_request("status", pad="x" * (cap + 1000)))
    finally:
        big.close()
    assert c.status()["state"] == "run"
    assert snapshot(c) == before


def test_set_load_on_the_emulated_dspace_board(make_daemon):
    # the emulated board declares the settable_load capability: set_load works there as on the SIL (it was
    # refused because the protocol checked the driver's name), and a scan runs at the new load
    d = make_daemon(config=ROOT / "configs" / "dspace-emulated.yaml")
    c, sub = d.client(), d.subscriber()
    st = c.wait_ready()
    assert st["driver"] == "dspace" and st["load_g"] == 1000.0
    assert "settable_load" in st["hal"]["capabilities"]
    r = c.set_load(200.0)
    assert r["load_g"] == 200.0
    st = c.status()
    assert st["load_g"] == 200.0 and st["hal"]["board_info"]["load_g"] == 200.0
    c.set_controller("irc")
    rec = run_scan(c, sub, **SCAN)
    assert rec.finished and rec.event["load_g"] == 200.0


def test_fault_holds_safe_output_until_reset(make_daemon):
    # noisy sensor, tight fault window: holding at 2.5 um trips the window within a few samples
    d = make_daemon("hal.sil.noise_nm_rms=500", "loop.y_fault_max_um=3.0", "controller.initial=irc")
    c = d.client()
    c.wait_ready()
    c.set_setpoint(2.5, ramp_um_s=500.0)
    st = wait_for(lambda s: s["state"] == "fault", c, what="fault")
    assert "outside" in st["fault"]["reason"] and st["mode"] == "fault"
    assert st["u_v"] == st["safe_u_v"]
    for raw, msg in ((proto.encode_request("start_scan", **dict(SCAN, offset_um=1.5, amplitude_um=1.0)), "fault"),
                     (proto.encode_request("set_setpoint", y_um=1.0), "fault")):
        r = c.call_raw(raw)
        assert r["ok"] is False and msg in r["error"] and "reset_fault" in r["error"]
    st2 = c.status()
    assert st2["state"] == "fault" and st2["u_v"] == st2["safe_u_v"] and st2["fault"] == st["fault"]
    # the output sits at the safe value: the stage comes back to rest near 0 um, then the reset works
    wait_for(lambda s: s["y_um"] < 2.0, c, what="stage back near 0")
    r = c.reset_fault()
    assert r["cleared"]["reason"] == st["fault"]["reason"]
    st3 = c.status()
    assert st3["state"] == "run" and st3["fault"] is None and st3["mode"] == "hold"
    c.shutdown()
    assert d.proc.wait(15) == 0


# ---- shutdown -------------------------------------------------------------------------------------------------
def test_sigterm_ramps_to_safe_and_exits_cleanly(make_daemon):
    d = make_daemon("controller.initial=irc")
    c, sub = d.client(), d.subscriber()
    c.wait_ready()
    c.set_setpoint(10.0, ramp_um_s=200.0)
    st = wait_for(lambda s: s["mode"] == "hold" and abs(s["y_um"] - 10.0) < 0.2, c, what="at 10 um")
    assert st["u_v"] > 5.0
    sub.wait_connected()
    d.proc.send_signal(signal.SIGTERM)
    lines = d.read_rest_of_stdout(timeout=30)
    assert d.proc.returncode == 0
    final = d.exit_line(lines)
    assert final["reason"] == "SIGTERM"
    assert final["u_v"] == final["safe_u_v"] and final["at_safe"] is True
    assert final["hal_state"] == "closed" and final["hal"]["u_applied_v"] == final["safe_u_v"]
    # the telemetry shows the ramp: monotone to the safe value, no jump
    us = []
    while True:
        r = sub.recv(1.0)
        if r is None:
            break
        if r[0] == "tel":
            seg = np.asarray(r[1]["seg"])
            us += list(np.asarray(r[1]["u"])[seg == proto.SEG_STOPPING])
    assert len(us) > 10
    us = np.array(us)
    assert us[-1] == final["safe_u_v"]
    assert np.all(np.diff(us) <= 1e-12) and np.max(np.abs(np.diff(us))) < 0.05 * st["u_v"]


# ---- tools ------------------------------------------------------------------------------------------------------
def test_scan_script_json(daemon):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "scan.py"), "--freq-hz", "10",
                          "--amplitude-um", "2", "--periods", "3", "--controller", "irc", "--load-g", "0",
                          "--json", "--command-endpoint", daemon.command_endpoint,
                          "--telemetry-endpoint", daemon.telemetry_endpoint],
                         capture_output=True, text=True, timeout=90)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert {"max_um", "rms_um", "samples", "gaps", "controller", "load_g"} <= set(d)
    assert d["controller"] == "irc" and d["load_g"] == 0.0 and d["gaps"] == 0 and d["samples"] > 0
    assert d["rms_um"] == pytest.approx(d["daemon"]["rms_um"], rel=1e-9)


def test_recorder_writes_a_readable_stream_even_when_killed(daemon, tmp_path):
    out = tmp_path / "tel.rec"
    p = subprocess.Popen([sys.executable, "-m", "mrairc_rt.clients.recorder", "--out", str(out), "--quiet",
                          "--telemetry-endpoint", daemon.telemetry_endpoint], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and (not out.exists() or out.stat().st_size < 200_000):
            time.sleep(0.1)
    finally:
        p.kill()  # SIGKILL: no chance to finish the current record
        p.wait(5)
        p.stdout.close()
        p.stderr.close()
    r = read_recording(str(out))
    info = r["info"]
    assert info["blocks"] > 10 and info["gaps"] == 0 and not info["corrupt"]
    assert np.all(np.diff(r["seq"]) == 1) and len(r["y"]) == info["samples"]
    # a clean run (SIGTERM) reports its summary as JSON
    out2 = tmp_path / "tel2.rec"
    p = subprocess.run([sys.executable, "-m", "mrairc_rt.clients.recorder", "--out", str(out2), "--quiet", "--seconds",
                        "1.0", "--telemetry-endpoint", daemon.telemetry_endpoint], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["blocks"] > 0 and summary["gaps"] == 0
    assert read_recording(str(out2))["info"]["blocks"] == summary["blocks"]


def test_shutdown_command_exits_zero(make_daemon):
    d = make_daemon()
    c = d.client()
    c.wait_ready()
    assert c.shutdown()["ok"]
    lines = d.read_rest_of_stdout(timeout=30)
    assert d.proc.returncode == 0
    final = d.exit_line(lines)
    assert final["reason"] == "shutdown command" and final["at_safe"] and final["hal_state"] == "closed"
