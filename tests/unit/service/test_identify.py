"""The live identify command on a hand-ticked loop (no sockets): the helper's jobs run in-process; the fit equals
the offline identification of the same stage within the issue's tolerances; stop aborts and the controllers
resume bumplessly."""

from __future__ import annotations

import msgpack
import pytest

from mrairc_rt.ident.identify import identify_sweeps
from mrairc_rt.plant.models import measure_peak
from mrairc_rt.service import metrics_helper
from mrairc_rt.service.commands import Deferred
from mrairc_rt.service.identify import IdentJobs


class InlineHelper:
    """The helper process's job runner, in this process: a submitted job's reply is ready at the next poll."""

    alive = True

    def __init__(self):
        self.replies = []
        self.jobs = []

    def submit(self, meta, *frames):
        self.jobs.append(meta["job"])
        raw = msgpack.packb(metrics_helper.run_job([msgpack.packb(meta), *frames]),
                           default=metrics_helper._json_default)
        self.replies.append(metrics_helper.decode_reply(raw))
        return True

    def poll(self):
        out, self.replies = self.replies, []
        return out


def _with_ident(loop):
    helper = InlineHelper()
    ident = IdentJobs(loop.cycle, helper, loop.events.append, loop.cfg.model_dump(mode="json"), loop.cfg)
    loop.commands.ident = ident
    return helper, ident


def _run(loop, helper, ident, d: Deferred, max_ticks=200_000):
    for _ in range(max_ticks):
        loop.ticks(1)
        ident.step()
        for rep in helper.poll():
            ident.on_reply(rep)
        r = d.poll()
        if r is not None:
            return r
    raise AssertionError("no reply")


def test_live_identify_equals_the_offline_fit(make_loop):
    cfg_over = {"hal": {"sil": {"load_g": 400.0}}, "controller": {"initial": "irc"},
                "ident": {"fit": {"max_modes": 1}}}  # the first mode (the modal fit is the same code either way)
    loop = make_loop(**cfg_over)
    helper, ident = _with_ident(loop)
    loop.ticks(2000)
    y_before = loop.cycle.y
    d = loop.commands.handle([msgpack.packb({"cmd": "identify"})])
    assert isinstance(d, Deferred)
    assert loop.call("status")["identify"]["state"] == "planning"
    r = loop.call("start_scan")
    assert r["ok"] is False and "identification is running" in r["error"]
    reply = _run(loop, helper, ident, d)
    assert reply["ok"], reply
    assert helper.jobs == ["ident_prepare", "ident_fit"]
    live = reply["result"]
    assert reply["load_g"] == 400.0  # from the SIL's true_load capability
    # the same identification offline, through the HAL, on the same stage
    off = identify_sweeps(loop.cfg, [400.0])[0].as_dict()
    truth = loop.cfg.stage.model_for(400.0)
    tf, tdb = measure_peak(truth)
    for fit in (live, off):
        assert abs(fit["peak_hz"] / tf - 1) < 0.005 and abs(fit["peak_db"] - tdb) < 0.5
        assert abs(fit["dc_gain"] / truth.dc_gain - 1) < 0.02 and abs(fit["xi"] / truth.xi - 1) < 0.10
    assert abs(live["peak_hz"] / off["peak_hz"] - 1) < 0.005 and abs(live["xi"] / off["xi"] - 1) < 0.10
    kinds = [e["event"] for e in loop.events]
    assert kinds[0] == "identify_started" and "identify_progress" in kinds and kinds[-1] == "identify_finished"
    st = loop.call("status")
    assert st["identify"]["state"] == "idle" and st["last_identify"]["result"]["xi"] == live["xi"]
    assert st["controller"] == "irc" and st["mode"] == "hold"
    loop.ticks(3000)  # the controller resumed bumplessly: holding where the session ended, near the start
    assert abs(loop.cycle.y - y_before) < 1.0


def test_stop_aborts_the_identification(make_loop):
    loop = make_loop(controller={"initial": "irc"})
    helper, ident = _with_ident(loop)
    d = loop.commands.handle([msgpack.packb({"cmd": "identify", "load_g": 0.0})])
    for _ in range(3000):
        loop.ticks(1)
        ident.step()
        for rep in helper.poll():
            ident.on_reply(rep)
    assert ident.state == "running"
    assert loop.call("stop")["stopped"] == "identify"
    reply = _run(loop, helper, ident, d)
    assert reply["ok"] is False and "aborted" in reply["error"]
    assert [e for e in loop.events if e["event"] == "identify_aborted"]
    assert loop.cycle.ctrl.name == "irc" and loop.cycle.state_name == "run"


def test_identify_refused_while_moving_or_twice(make_loop):
    loop = make_loop(controller={"initial": "irc"})
    helper, ident = _with_ident(loop)
    loop.call("set_setpoint", y_um=20.0, ramp_um_s=10.0)
    r = loop.call("identify")
    assert r["ok"] is False and "move" in r["error"]
    loop.call("stop")
    d = loop.commands.handle([msgpack.packb({"cmd": "identify"})])
    assert isinstance(d, Deferred)
    r = loop.call("identify")
    assert r["ok"] is False and "identification is running" in r["error"]


def test_a_bad_plan_from_the_helper_fails_cleanly(make_loop):
    loop = make_loop(controller={"initial": "irc"})
    helper, ident = _with_ident(loop)
    d = loop.commands.handle([msgpack.packb({"cmd": "identify"})])
    helper.replies = [{"job": "ident_prepare", "id": ident.job_id, "spec": {"excitation": {"kind": "nope"}}}]
    reply = _run(loop, helper, ident, d)
    assert reply["ok"] is False and "bad plan" in reply["error"]
    assert loop.cycle.ctrl.name == "irc"


@pytest.mark.parametrize("bad", [b"\xc1", msgpack.packb([1, 2]), msgpack.packb("x" * 10)])
def test_undecodable_replies_are_errors_not_crashes(bad):
    with pytest.raises(ValueError):
        metrics_helper.decode_reply(bad)
