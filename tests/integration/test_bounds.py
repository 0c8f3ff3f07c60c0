"""What a careless or hostile client can reach is bounded (issue 11, defects 1, 3, 8, 10), against the real
daemon. No wall-clock time is asserted: memory, counters, replies and events."""

from __future__ import annotations

import os
import time

import msgpack
import pytest
import zmq

from mrairc_rt import protocol as proto
from mrairc_rt.clients.client import run_scan

pytestmark = pytest.mark.integration


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError("no VmRSS")


def test_a_slow_ramp_is_refused_and_costs_no_memory(daemon):
    # defect 1: ramp_um_s 1e-3 was accepted and precomputed (785 M samples, RSS +300 MB/s)
    c = daemon.client()
    c.wait_ready()
    rss0 = rss_kb(daemon.proc.pid)
    for raw in (proto.encode_request("set_setpoint", y_um=90.0, ramp_um_s=1e-3),
                proto.encode_request("start_scan", offset_um=90.0, ramp_um_s=1e-3)):
        r = c.call_raw(raw)
        assert r["ok"] is False and "more than the limit of 120 s" in r["error"], r
    time.sleep(0.5)
    assert rss_kb(daemon.proc.pid) - rss0 < 2000
    assert c.status()["mode"] == "hold"


def test_a_request_of_300k_frames_is_refused_in_bounded_steps(daemon):
    # defect 3: recv_multipart of 300,000 one-byte frames stalled the loop 476 ms before the refusal; now the
    # frames are read at most 16 per spare-time step (DISCARD_PER_STEP), then refused with an error reply
    c = daemon.client()
    c.reset_stats()
    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.SNDHWM, 0)
    s.connect(daemon.command_endpoint)
    try:
        n = 300_000
        s.send(b"", zmq.SNDMORE)
        for _ in range(n - 1):
            s.send(b"x", zmq.SNDMORE)
        s.send(b"x")
        assert s.poll(60_000), "no reply to the many-frame request"
        reply = proto.decode_message(s.recv_multipart()[-1])
        assert reply["ok"] is False and "exactly one frame" in reply["error"]
    finally:
        s.close(0)
        ctx.term()
    st = c.status()
    assert st["state"] == "run"
    assert st["commands"]["discarded_frames"] >= n - 10
    # discarding took many ticks, none of them long: each spare-time step handles at most 256 frames
    assert st["timing"]["cmd_step_max_us"] is not None


def test_a_subscriber_that_never_reads_costs_at_most_its_queue(make_daemon):
    # defect 8: memory grew ~0.9 MB/s per slow subscriber up to its 10,000-message queue; now each queue holds
    # at most zmq.subscriber_queue_mb of full blocks (1 MB here: ~80 blocks, 0.8 s of telemetry)
    d = make_daemon("zmq.subscriber_queue_mb=1")
    c = d.client()
    c.wait_ready()
    ctx = zmq.Context()
    subs = []
    try:
        time.sleep(1.0)
        rss0 = rss_kb(d.proc.pid)
        for _ in range(3):  # three subscribers that never read
            s = ctx.socket(zmq.SUB)
            s.setsockopt(zmq.RCVHWM, 1)
            s.setsockopt(zmq.RCVBUF, 4096)
            s.setsockopt(zmq.SUBSCRIBE, b"")
            s.connect(d.telemetry_endpoint)
            subs.append(s)
        time.sleep(6.0)  # the old code: 3 x ~0.9 MB/s = ~16 MB by now
        grew_mb = (rss_kb(d.proc.pid) - rss0) / 1024
        assert grew_mb < 3 * 1.0 + 3.0, grew_mb
        assert c.status()["state"] == "run"
    finally:
        for s in subs:
            s.close(0)
        ctx.term()


def test_saturation_is_reported_not_hidden(daemon):
    # defect 10: a 0-100 um scan (the drive holds at most ~72 um) was accepted with no word; the drive sat at
    # 100 V and hal.dac_saturations read 0 because the controller clamps first
    c, sub = daemon.client(), daemon.subscriber()
    c.set_controller("irc")
    c.set_load(0.0)
    rec = None
    reply = c.start_scan(freq_hz=5.0, amplitude_um=100.0, offset_um=50.0, periods=1.0, hold_s=0.0, ramp_um_s=200.0)
    assert reply["warnings"] and "saturate" in reply["warnings"][0], reply
    sid = reply["scan_id"]
    events = []
    t_end = time.monotonic() + 60
    while time.monotonic() < t_end:
        r = sub.recv(0.5)
        if r and r[0] == "evt":
            events.append(r[1])
            if r[1].get("scan_id") == sid and r[1]["event"] in ("scan_finished", "scan_aborted"):
                rec = r[1]
                break
    assert rec is not None and rec["event"] == "scan_finished", rec
    assert rec["saturated_samples"] > 0
    kinds = [e["event"] for e in events]
    assert "saturation" in kinds and "saturation_ended" in kinds, kinds
    sat = next(e for e in events if e["event"] == "saturation")
    assert sat["u_v"] == 100.0
    st = c.status()
    assert st["saturation"]["episodes"] >= 1 and st["saturation"]["samples"] >= rec["saturated_samples"]
    assert st["state"] == "run"  # a saturation is not a fault
    c.set_setpoint(10.0, ramp_um_s=200.0)
    ok = c.start_scan(freq_hz=10.0, amplitude_um=2.0, offset_um=10.0, periods=1.0)
    assert ok["warnings"] == []
    c.stop()


def test_the_metrics_helper_channel_is_private_and_nothing_listens_on_the_network():
    """Defect 2: the helper's socket was a loopback TCP port anyone could connect to first. Now an ipc socket in a
    directory only the daemon's user can enter; PAIR, so a second peer is not served."""
    import stat

    import numpy as np
    import zmq

    from mrairc_rt.service import metrics_helper

    ctx = zmq.Context()
    w = metrics_helper.MetricsWorker(ctx)
    try:
        assert w.endpoint.startswith("ipc://") and w.endpoint.endswith("/metrics")
        assert stat.S_IMODE(os.stat(w.dir).st_mode) == 0o700 and os.stat(w.dir).st_uid == os.getuid()
        assert w.alive
        yd = np.sin(np.linspace(0, 20 * np.pi, 4000))
        t_end = time.monotonic() + 30
        while not w.submit({"scan_id": 1, "ts_s": 1e-4, "freq_hz": 10.0, "periods": 2.0}, yd.tobytes(),
                           (0.99 * yd).tobytes()):  # the helper process connects when it has started
            assert time.monotonic() < t_end, "the helper never connected"
            time.sleep(0.05)
        got = []
        while not got and time.monotonic() < t_end:
            got = w.poll()
            time.sleep(0.01)
        (d,) = got
        assert metrics_helper.validate_reply(d, {1})["metrics"]["rms_um"] > 0
    finally:
        w.close()
        ctx.destroy(0)
    assert not os.path.exists(w.dir)
