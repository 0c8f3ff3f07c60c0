"""The command service, sans-I/O: handlers against a loop ticked by hand (no sockets, no daemon)."""

from __future__ import annotations

import math

import pytest

from mrairc_rt import protocol as proto
from mrairc_rt.control.trajectory import MAX_TRAJECTORY_S
from mrairc_rt.service.timing import run_steps


def _steps(g) -> tuple[int, object]:
    n = 0
    while True:
        try:
            next(g)
        except StopIteration as e:
            return n, e.value
        n += 1


def test_status_answers_at_once_from_the_percentile_cache(make_loop):
    loop = make_loop()
    t, svc = loop.timing, loop.commands
    t.reset()
    for v in range(1000, 101_000, 1000):  # 1..100 us
        t.late.add(v)
        t.compute.add(2 * v)
    # the cache was computed on empty histograms: those two are recomputed first, one step each, then the map
    # (one step) and its encoding
    n, raw = _steps(svc.handle([proto.encode_request("status")]))
    assert n == 3 and isinstance(raw, bytes)
    st = proto.decode_message(raw)
    assert st["ok"] and st["cmd"] == "status" and st["version"] == proto.PROTOCOL_VERSION
    assert st["law"] == "mmst" and "load_est_g" in st and st["controller"] == "mrairc"
    exact = t.late.summary_us()
    assert st["timing"]["late_p50_us"] == exact["p50"] and st["timing"]["late_max_us"] == 100.0
    # now the cache stands: one step, and new samples show in counts/max at once, in percentiles after a refresh
    t.late.add(500_000)
    n, raw = _steps(svc.handle([proto.encode_request("status")]))
    tm = proto.decode_message(raw)["timing"]
    assert n == 1 and tm["late_max_us"] == 500.0 and tm["late_p50_us"] == exact["p50"]
    for _ in range(len(t.hists)):  # what the loop does in spare time, one histogram per step
        t.refresh_step()
    tm = loop.call("status")["timing"]
    exact = t.late.summary_us()
    assert tm["late_p50_us"] == exact["p50"] and tm["late_p99_us"] == exact["p99"]
    assert tm["compute_p99_us"] == t.compute.summary_us()["p99"]
    full = loop.call("status", fresh=True)
    assert set(full) == set(st)  # the quick reply has every field of the full one
    st2 = loop.call("status", fresh=True, histograms=True)
    assert st2["timing"]["late_p50_us"] == exact["p50"]
    assert st2["histograms"]["late_ns"] == [[k, v] for k, v in t.late.sparse().items()]
    t.reset()
    assert loop.call("status")["timing"]["late_p50_us"] is None


def test_controller_switch_rebinds_the_tick_bumplessly(make_loop):
    loop = make_loop()
    loop.ticks(200)
    u_before = loop.cycle.u
    r = loop.call("set_controller", controller="irc")
    assert r["ok"] and r["changed"] and r["previous"] == "mrairc" and loop.cycle.ctrl.name == "irc"
    loop.ticks(1)
    assert loop.rows.cols["kd"][loop.rows.n - 1] == loop.cycle.ctrls.by_name["irc"].kd  # the tick runs IRC now
    assert abs(loop.cycle.u - u_before) < 1e-3  # gains sit in front of the integrators: no bump
    assert loop.call("set_controller", controller="irc")["changed"] is False


def test_a_slow_ramp_is_refused_not_precomputed(make_loop):
    # issue 11, defect 1: ramp_um_s 1e-3 over 10 um is a 4.4 Ms move; it is refused (the whole trajectory,
    # ramp included, must fit MAX_TRAJECTORY_S) and nothing changes
    loop = make_loop()
    for cmd, p in (("set_setpoint", {"y_um": 10.0, "ramp_um_s": 1e-3}),
                   ("start_scan", {"offset_um": 10.0, "ramp_um_s": 1e-3})):
        r = loop.call(cmd, **p)
        assert r["ok"] is False and "more than the limit" in r["error"] and "ramp_um_s" in r["error"], r
        assert loop.player.kind is None and loop.player.scan is None
    r = loop.call("set_setpoint", y_um=10.0, ramp_um_s=50.0)
    assert r["ok"] and 0 < r["duration_s"] <= MAX_TRAJECTORY_S


def test_scan_plays_per_tick_and_finishes(make_loop):
    loop = make_loop(**{"controller": {"initial": "irc"}})
    r = loop.call("start_scan", freq_hz=50.0, amplitude_um=1.0, offset_um=0.5, periods=2.0, hold_s=0.01,
                  ramp_um_s=100.0)
    assert r["ok"] and r["n_hold"] == 100 and r["n_scan"] == 400
    assert loop.call("start_scan")["error"] == "start_scan: a scan is running; send stop first"
    loop.ticks(r["samples"])
    assert loop.player.done
    sc, yd, y = loop.player.finish(loop.cycle.seq, {})
    assert sc["scan_id"] == r["scan_id"] and len(yd) == len(y) > 0 and loop.player.scan is None
    assert loop.call("status")["mode"] == "hold"


def test_stop_aborts_with_an_event_and_keeps_the_reference(make_loop):
    loop = make_loop()
    r = loop.call("start_scan", periods=5.0)
    loop.ticks(500)
    ref = loop.player.ref
    s = loop.call("stop")
    assert s["stopped"] == "scan" and s["y_d_um"] == ref
    ev = [e for e in loop.events if e["event"] == "scan_aborted"]
    assert len(ev) == 1 and ev[0]["scan_id"] == r["scan_id"] and ev[0]["reason"] == "stop command"


def test_set_load_and_fault_reset_flow(make_loop):
    loop = make_loop(loop={"y_fault_max_um": 3.0})
    assert loop.call("set_load", load_g=200.0)["load_g"] == 200.0
    loop.call("set_setpoint", y_um=2.99, ramp_um_s=500.0)
    loop.ticks(3000)  # the overshoot of the move leaves the window: fault
    st = loop.call("status")
    assert st["state"] == "fault" and "outside" in st["fault"]["reason"] and st["u_v"] == 0.0
    assert st["faults"]["count"] == 1 and st["faults"]["history"][0]["reason"] == st["fault"]["reason"]
    r = loop.call("set_setpoint", y_um=1.0)
    assert r["ok"] is False and "reset_fault" in r["error"]
    loop.ticks(5000)  # safe output: the stage comes back to rest near 0 um
    r = loop.call("reset_fault")
    assert r["ok"] and r["cleared"]["reason"] == st["fault"]["reason"]
    st = loop.call("status")
    assert st["state"] == "run" and st["fault"] is None and st["faults"]["count"] == 1
    assert [e["event"] for e in loop.events if e["event"].startswith("fault")] == ["fault", "fault_cleared"]


def test_gains_and_adaptation(make_loop):
    loop = make_loop()
    r = loop.call("set_gains", gamma_d=-1e9)
    assert r["ok"] and r["gamma_d"] == -1e9
    r = loop.call("set_gains", kd=19000.0, kt=1900.0)
    assert r["ok"] is False and ("stable" in r["error"] or "bounds" in r["error"])
    assert loop.call("adapt", mode="freeze")["adapting"] is False
    assert loop.call("adapt", mode="run")["adapting"] is True
    assert loop.call("adapt", mode="reset")["ok"]


def test_shutdown_sets_the_flag(make_loop):
    loop = make_loop()
    r = loop.call("shutdown")
    assert r["ok"] and loop.commands.shutdown_requested
    assert r["ramp_to_safe_s"] == pytest.approx(loop.cfg.loop.ramp_to_safe_s)


def test_errors_change_nothing(make_loop):
    loop = make_loop()
    before = loop.call("status")
    for raw in ([b"\xc1"], [proto.encode_request("nope")], [proto.encode_request("status"), b"x"],
                [proto.encode_request("set_load", load_g=math.inf)]):
        r = loop.commands.handle(raw)
        assert isinstance(r, dict) and r["ok"] is False
    after = loop.call("status")
    for k in ("state", "mode", "controller", "kd", "kt", "load_g", "y_d_um", "scan"):
        assert after[k] == before[k], k
    assert loop.commands.errors == 4


def test_config_returns_the_validated_configuration(make_loop):
    loop = make_loop(loop={"y_fault_max_um": 80.0})
    r = loop.call("config")
    assert r["ok"] and r["config"]["loop"]["y_fault_max_um"] == 80.0
    assert r["config"] == loop.cfg.model_dump(mode="json")
    from mrairc_rt.config import Config

    assert Config.model_validate(r["config"]) == loop.cfg  # round trip: what a recording stores is loadable


# ---- roles and the control lease (authentication on) ------------------------------------------------------------
from mrairc_rt.service.auth import OBSERVER, OPERATOR, Peer  # noqa: E402
from mrairc_rt.service.lease import Lease  # noqa: E402

ALICE = Peer(OPERATOR, "operator:AAAAAAAA", "alice", "A" * 40)
BOB = Peer(OPERATOR, "operator:BBBBBBBB", "bob", "B" * 40)
OLGA = Peer(OBSERVER, "observer:OOOOOOOO", "olga", "O" * 40)


def _as(loop, peer, cmd, **params) -> dict:
    r = loop.commands.handle([proto.encode_request(cmd, **params)], peer)
    if not isinstance(r, (dict, bytes)):
        r = run_steps(r)
    return proto.decode_message(r if isinstance(r, bytes) else proto.encode_reply(r))


@pytest.fixture
def auth_loop(make_loop):
    loop = make_loop()
    now = [0.0]
    loop.commands.lease = Lease(30.0, clock=lambda: now[0], wall=lambda: 1_700_000_000.0 + now[0])
    return loop, now


def test_observer_may_read_but_not_command(auth_loop):
    loop, _ = auth_loop
    st = _as(loop, OLGA, "status")
    assert st["ok"] and st["peer"] == {"role": "observer", "user_id": "observer:OOOOOOOO", "name": "olga"}
    assert _as(loop, OLGA, "config")["ok"]
    load0 = st["load_g"]
    for cmd, params in (("set_load", {"load_g": 500}), ("start_scan", {}), ("stop", {}), ("shutdown", {}),
                        ("reset_stats", {}), ("lease", {}), ("release", {})):
        r = _as(loop, OLGA, cmd, **params)
        assert not r["ok"] and r["error"].startswith(f"{cmd}: not allowed for an observer key"), r
        assert "needs an operator key" in r["error"]
    assert not loop.commands.shutdown_requested and _as(loop, OLGA, "status")["load_g"] == load0
    assert _as(loop, OLGA, "status")["control"]["holder"] is None  # an observer never takes the lease
    assert not _as(loop, OLGA, "nope")["ok"]  # unknown commands are still "unknown", whoever asks


def test_operator_commands_take_the_lease_and_a_second_operator_is_refused(auth_loop):
    loop, now = auth_loop
    assert _as(loop, ALICE, "status")["control"]["holder"] is None  # status does not take it
    assert _as(loop, ALICE, "set_load", load_g=500)["ok"]
    ctl = _as(loop, BOB, "status")["control"]
    assert ctl["holder"] == "operator:AAAAAAAA" and ctl["name"] == "alice" and ctl["expires_in_s"] == 30.0
    now[0] = 10.0
    r = _as(loop, BOB, "set_load", load_g=0)
    assert not r["ok"] and r["error"] == ("set_load: control held by operator alice (operator:AAAAAAAA) until "
                                          "2023-11-14T22:13:50Z (in 20.0 s) or until it sends release")
    assert _as(loop, BOB, "status")["load_g"] == 500.0  # refused: nothing changed
    assert not _as(loop, BOB, "lease")["ok"] and not _as(loop, BOB, "release")["ok"]
    assert _as(loop, BOB, "config")["ok"]  # reading needs no lease
    rel = _as(loop, ALICE, "release")
    assert rel["ok"] and rel["released"] and rel["control"]["holder"] is None
    assert _as(loop, BOB, "set_load", load_g=0)["ok"]
    assert _as(loop, ALICE, "status")["control"]["holder"] == "operator:BBBBBBBB"


def test_lease_expires_and_a_scan_holds_it_to_its_end(auth_loop):
    loop, now = auth_loop
    r = _as(loop, ALICE, "start_scan", freq_hz=10.0, periods=5.0)
    assert r["ok"]
    ctl = _as(loop, ALICE, "status")["control"]
    assert ctl["expires_in_s"] == pytest.approx(30.0 + r["duration_s"], abs=1e-3)  # rounded to 1 ms
    now[0] = 29.0 + r["duration_s"]
    assert not _as(loop, BOB, "stop")["ok"]
    now[0] = 30.0 + r["duration_s"]
    assert _as(loop, BOB, "stop")["ok"]  # expired: bob takes it with his command
    st = _as(loop, BOB, "status")["control"]
    assert st["holder"] == "operator:BBBBBBBB" and st["expired"] == 1 and st["refused"] == 1


def test_explicit_lease_and_a_failed_command_leave_the_lease_alone(auth_loop):
    loop, now = auth_loop
    assert not _as(loop, ALICE, "set_load", load_g=5000)["ok"]  # refused by validation: no lease taken
    assert _as(loop, ALICE, "status")["control"]["holder"] is None
    r = _as(loop, ALICE, "lease")
    assert r["ok"] and r["control"]["holder"] == "operator:AAAAAAAA" and r["control"]["expires_in_s"] == 30.0
    now[0] = 20.0
    assert _as(loop, ALICE, "lease")["control"]["expires_in_s"] == 30.0  # renewed
    assert not _as(loop, BOB, "lease")["ok"]


def test_without_authentication_there_are_no_roles_and_no_lease(make_loop):
    loop = make_loop()
    assert loop.call("set_load", load_g=100)["ok"]
    st = loop.call("status")
    assert st["control"] is None and st["peer"] is None
    r = loop.call("lease")
    assert r["ok"] and r["control"] is None and "authentication is off" in r["note"]
    assert loop.call("release")["ok"]


def test_inject_fault_replies_emits_and_is_checked(make_loop):
    loop = make_loop()
    loop.ticks(10)
    r = loop.call("inject_fault", kind="stuck", duration_s=0.01, value=12.5)
    assert r["ok"] and r["seq"] == loop.cycle.seq and r["injection"]["kind"] == "stuck"
    assert r["injection"]["value"] == 12.5 and r["injection"]["duration_s"] == pytest.approx(0.01)
    ev = [e for e in loop.events if e["event"] == "fault_injected"]
    assert len(ev) == 1 and ev[0]["kind"] == "stuck" and ev[0]["seq"] == r["seq"]
    loop.ticks(1)
    assert loop.cycle.y == 12.5
    assert loop.call("status")["hal"]["injection"]["kind"] == "stuck"
    for params, msg in (({"kind": "bogus", "duration_s": 1.0}, "is not one of"),
                        ({"kind": "nan"}, "missing required parameter 'duration_s'"),
                        ({"kind": "nan", "duration_s": 0.0}, "out of range"),
                        ({"kind": "nan", "duration_s": 601.0}, "out of range"),
                        ({"kind": "nan", "duration_s": 1.0, "value": 1.0}, "takes no value"),
                        ({"kind": "clip", "duration_s": 1.0, "value": 50.0}, "inside the sensor range")):
        r = loop.call("inject_fault", **params)
        assert r["ok"] is False and msg in r["error"], (params, r)
    assert len([e for e in loop.events if e["event"] == "fault_injected"]) == 1  # refusals change nothing


def test_inject_fault_is_allowed_in_fault_and_recovery_waits_for_its_end(make_loop):
    loop = make_loop()
    loop.ticks(10)
    loop.call("inject_fault", kind="nan", duration_s=0.02)
    loop.ticks(10)
    assert loop.cycle.state_name == "fault"
    r = loop.call("reset_fault")
    assert r["ok"] is False and "still outside" in r["error"]
    assert loop.call("inject_fault", kind="nan", duration_s=0.001)["ok"]  # in fault: allowed (replaces it)
    loop.ticks(20)
    assert loop.call("reset_fault")["ok"] and loop.cycle.state_name == "run"


def test_inject_fault_refused_on_a_driver_without_the_capability(make_loop):
    from hal.base import CAP_FAULT_INJECTION

    loop = make_loop(hal={"driver": "dspace"})
    r = loop.call("inject_fault", kind="nan", duration_s=1.0)
    assert r["ok"] is False and "'nan' cannot be injected on driver 'dspace'" in r["error"]
    loop.hal.capabilities = loop.hal.capabilities - {CAP_FAULT_INJECTION}  # as a board without injection has it
    r = loop.call("inject_fault", kind="stuck", duration_s=1.0)
    assert r["ok"] is False and "driver 'dspace' (board 'emulated') cannot inject faults" in r["error"]
    assert "'fault_injection' capability" in r["error"]
