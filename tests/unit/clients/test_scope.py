"""`mrairc-rt scope` without a server: the optional extra stays optional (no bokeh or selenium imported by the
package or the command line; a clear exit 2 without bokeh), the flags, and one page's session on a Bokeh Document
against a fake connection (no sockets, no threads): what is streamed, what each control sends, what is shown."""

from __future__ import annotations

import argparse
import subprocess
import sys
from concurrent.futures import Future

import numpy as np
import pytest

from mrairc_rt.cli import build_parser
from mrairc_rt.clients import scope
from mrairc_rt.clients.client import DaemonError, DaemonTimeout
from mrairc_rt.clients.connection import Connection


def test_the_package_and_the_cli_import_neither_bokeh_nor_selenium():
    code = ("import sys, mrairc_rt, mrairc_rt.cli; mrairc_rt.cli.build_parser(); "
            "import mrairc_rt.clients.scope, mrairc_rt.clients.scope_harness, mrairc_rt.clients.ctl; "
            "print(sorted(m for m in ('bokeh', 'selenium', 'tornado') if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"


def test_without_bokeh_scope_says_what_to_install_and_exits_2(monkeypatch, capsys):
    real = scope.importlib.util.find_spec
    monkeypatch.setattr(scope.importlib.util, "find_spec", lambda n, *a: None if n == "bokeh" else real(n, *a))
    p = argparse.ArgumentParser()
    scope.add_arguments(p)
    assert scope.main(p.parse_args([])) == 2
    assert "pip install 'mrairc-rt[scope]'" in capsys.readouterr().err


@pytest.mark.parametrize("argv,flag", [(["--redraw-hz", "100"], "--redraw-hz"), (["--port", "70000"], "--port"),
                                       (["--window-s", "0"], "--window-s"), (["--decimate", "x"], "--decimate"),
                                       (["--telemetry-endpoint", "localhost:5556"], "--telemetry-endpoint")])
def test_bad_flags_are_usage_errors(capsys, argv, flag):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["scope", *argv])
    assert e.value.code == 2 and flag in capsys.readouterr().err


# ---- one session on a Document (needs bokeh: the dev extra has it) ----------------------------------------------
bokeh = pytest.importorskip("bokeh")
from bokeh.document import Document  # noqa: E402

from mrairc_rt.clients.scope_app import ScopeOptions, ScopeSession  # noqa: E402


class SyncExecutor:
    def __init__(self):
        self.down = False

    def submit(self, fn, *args):
        f = Future()
        try:
            f.set_result(fn(*args))
        except BaseException as e:  # noqa: BLE001
            f.set_exception(e)
        return f

    def shutdown(self, wait=True):
        self.down = True


class FakeClient:
    def __init__(self, replies):
        self.replies, self.log, self.closed = replies, [], False

    def _r(self, cmd, **p):
        self.log.append((cmd, p))
        r = self.replies.get(cmd, {"ok": True, "cmd": cmd, **p})
        if isinstance(r, BaseException):
            raise r
        return r

    def request(self, cmd, **p):
        return self._r(cmd, **p)

    def status(self, **p):
        return self._r("status")

    def start_scan(self, **p):
        return self._r("start_scan", **p)

    def set_load(self, load_g):
        return self._r("set_load", load_g=load_g)

    def set_setpoint(self, y_um):
        return self._r("set_setpoint", y_um=y_um)

    def set_controller(self, c):
        return self._r("set_controller", controller=c)

    def stop(self):
        return self._r("stop")

    def reset_fault(self):
        return self._r("reset_fault")

    def close(self):
        self.closed = True


class FakeSub:
    gaps = missing = 0

    def __init__(self):
        self.queue, self.events, self.stats, self.closed, self.polls = [], [], [], False, []

    def recv(self, timeout=1.0):
        self.polls.append(timeout)
        return self.queue.pop(0) if self.queue else None

    def close(self):
        self.closed = True


STATUS = {"ok": True, "cmd": "status", "state": "run", "mode": "hold", "controller": "mrairc", "load_g": 0.0,
          "hal": {"capabilities": ["applied_drive", "settable_load", "true_load"]}}
CONFIG = {"ok": True, "cmd": "config", "config": {"scan": {"freq_hz": 12.0, "amplitude_um": 3.0, "offset_um": 15.0,
                                                           "periods": 4.0}}}


class FakeConn(Connection):
    def __init__(self, replies=None):
        super().__init__("tcp://127.0.0.1:1", "tcp://127.0.0.1:2", 1.0)
        self.cl = FakeClient({"status": STATUS, "config": CONFIG, **(replies or {})})
        self.sb = FakeSub()

    def client(self, timeout=None):
        return self.cl

    def subscriber(self, topics=(), **kw):
        return self.sb


def session(replies=None, **opts):
    conn = FakeConn(replies)
    s = ScopeSession(Document(), conn, ScopeOptions(**opts), executor=SyncExecutor(), schedule=lambda cb: cb())
    return s, conn


def tel(seq0, n=100):
    t = (seq0 + np.arange(n)) * 1e-4
    b = {"seq0": seq0, "n": n, "t": t.tolist(), "load_est_g": 300.0}
    for k in ("y_d", "y", "e2", "u", "kd", "kt"):
        b[k] = np.cos(t * 60).tolist()
    return ("tel", b)


def test_the_session_takes_the_daemons_scan_defaults_and_status():
    s, conn = session()
    assert [c[0] for c in conn.cl.log] == ["config", "status"]
    assert (s.freq.value, s.amp.value, s.offset.value, s.periods.value) == (12.0, 3.0, 15.0, 4.0)
    assert "run (hold)" in s.status_div.text and s.load_row.visible is True


def test_the_load_control_is_hidden_without_the_capability():
    s, _ = session({"status": dict(STATUS, hal={"capabilities": ["applied_drive"]})})
    assert s.load_row.visible is False


def test_redraw_drains_without_waiting_and_streams_decimated_points():
    s, conn = session(window_s=1.0, factor=10)
    conn.sb.queue = [tel(i * 100) for i in range(25)]  # 2500 samples: 250 buckets, 500 points per trace
    s.redraw()
    assert set(conn.sb.polls) == {0}  # never a blocking receive
    assert len(s.trace.data["t"]) == 500 and len(s.load_src.data["t"]) == 25
    conn.sb.queue = [tel(2500 + i * 100) for i in range(300)]  # 30000 more: the window keeps 1 s = 2000 points
    s.redraw()
    assert len(s.trace.data["t"]) == s.opts.rollover == 2000
    assert s.trace.data["t"][-1] == pytest.approx(32499e-4)  # 325 blocks: the newest bucket ends at sample 32499


def test_redraw_takes_at_most_max_drain_messages():
    s, conn = session(max_drain=3)
    conn.sb.queue = [tel(i * 100) for i in range(5)]
    s.redraw()
    assert len(conn.sb.queue) == 2


def test_scan_from_the_page_sends_the_form_and_shows_the_result():
    start = {"ok": True, "cmd": "start_scan", "scan_id": 9, "duration_s": 1.2, "params": {"freq_hz": 20.0}}
    s, conn = session({"start_scan": start})
    s.freq.value, s.periods.value = 20.0, 2.0
    s.on_scan()
    assert conn.cl.log[-1] == ("start_scan", {"freq_hz": 20.0, "amplitude_um": 3.0, "offset_um": 15.0,
                                              "periods": 2.0})
    assert "ok" in s.reply_div.text and "scan #9 running" in s.result_div.text
    conn.sb.queue = [("evt", {"event": "scan_finished", "scan_id": 9, "metrics": {"max_um": 0.0523, "rms_um": 0.0211},
                              "params": {"freq_hz": 20.0}})]
    s.redraw()
    assert "MAX = 0.05230 um, RMS = 0.02110 um" in s.result_div.text and "started here" in s.result_div.text
    assert "scan_finished #9" in s.events_div.text


@pytest.mark.parametrize("reply,badge", [(DaemonError("set_load: load_g=2000.0 out of range"), "refused"),
                                         (DaemonTimeout("no reply from tcp://127.0.0.1:1 within 1 s"), "no reply")])
def test_refusals_and_timeouts_are_shown(reply, badge):
    s, conn = session({"set_load": reply})
    s.load_in.value = 2000.0
    s.on_load()
    assert badge in s.reply_div.text and str(reply) in s.reply_div.text


def test_each_control_sends_its_command():
    s, conn = session()
    s.setpoint.value = 20.0
    s.on_setpoint()
    s.load_in.value = 500.0
    s.on_load()
    assert conn.cl.log[-2:] == [("set_setpoint", {"y_um": 20.0}), ("set_load", {"load_g": 500.0})]
    s.setpoint.value = None
    n = len(conn.cl.log)
    s.on_setpoint()
    assert len(conn.cl.log) == n and "not sent" in s.reply_div.text


def test_an_unreachable_daemon_is_shown_and_close_releases_everything():
    s, conn = session({"status": DaemonTimeout("no reply from tcp://127.0.0.1:1 within 1 s", "status")})
    assert "unreachable" in s.status_div.text
    s.close()
    assert conn.sb.closed and conn.cl.closed and s.executor.down
    s.close()  # idempotent
