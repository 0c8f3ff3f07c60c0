"""`mrairc-rt ctl` against the real daemon (SIL, lockstep): each subcommand once, what the daemon then reports, and
the exit codes for a refusal (3), an unreachable daemon (4) and a malformed endpoint (2). Subprocess timeouts are
liveness bounds (a hang fails the test), never timing assertions."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mrairc_rt.clients.connection import free_tcp_port as free_port

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]
LIVENESS_S = 60.0


def mrairc_ctl() -> list[str]:
    """The installed console script (imports only the client side: a fraction of `mrairc-rt`'s start-up)."""
    exe = Path(sys.executable).parent / "mrairc-ctl"
    found = str(exe) if exe.exists() else shutil.which("mrairc-ctl")
    assert found, "console script mrairc-ctl is not installed (pip install -e .)"
    return [found]


MRAIRC_RT_CTL = [sys.executable, "-m", "mrairc_rt", "ctl"]


def ctl(d, *args: str, prog: list[str] | None = None) -> subprocess.CompletedProcess:
    eps = ["--command-endpoint", d.command_endpoint, "--telemetry-endpoint", d.telemetry_endpoint]
    return subprocess.run([*(prog or mrairc_ctl()), *eps, *args], capture_output=True, text=True,
                          timeout=LIVENESS_S, cwd=str(ROOT), stdin=subprocess.DEVNULL)


def ok_json(p: subprocess.CompletedProcess):
    assert p.returncode == 0, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    return json.loads(p.stdout)


def test_status_table_and_json(daemon):
    p = ctl(daemon, "status", prog=MRAIRC_RT_CTL)  # the same program as a subcommand of mrairc-rt
    assert p.returncode == 0, p.stderr
    rows = {ln.split(None, 1)[0]: ln.split(None, 1)[1] for ln in p.stdout.splitlines() if " " in ln}
    assert rows["state"].startswith("run") and rows["rate"] == "10000 Hz"
    st = ok_json(ctl(daemon, "status", "--json", "--fresh"))
    assert st["pid"] == daemon.ready["pid"] and st["driver"] == "sil" and "timing" in st


def test_load_controller_gains_adapt_change_what_the_daemon_reports(daemon):
    c = daemon.client()
    assert ok_json(ctl(daemon, "load", "500", "--json"))["load_g"] == 500.0
    assert c.status()["load_g"] == 500.0
    r = ok_json(ctl(daemon, "controller", "irc", "--json"))
    assert r["controller"] == "irc" and c.status()["controller"] == "irc"
    r = ok_json(ctl(daemon, "gains", "--kd", "1000", "--json"))
    assert r["kd"] == 1000.0 and c.status()["kd"] == 1000.0
    shown = ok_json(ctl(daemon, "gains", "--json"))
    assert shown["kd"] == 1000.0 and shown["controller"] == "irc"
    ok_json(ctl(daemon, "controller", "mrairc", "--json"))
    r = ok_json(ctl(daemon, "adapt", "freeze", "--json"))
    assert r["active"] is True and c.status()["adapting"] is False
    ok_json(ctl(daemon, "adapt", "run", "--json"))
    assert c.status()["adapting"] is True
    ok_json(ctl(daemon, "load", "0", "--json"))


def test_scan_waits_for_scan_finished_and_prints_the_daemons_metrics(daemon):
    p = ctl(daemon, "scan", "--periods", "2", "--hold-s", "0.05")
    assert p.returncode == 0, p.stderr
    assert "started" in p.stdout and "scan_finished #" in p.stdout and "RMS" in p.stdout
    d = ok_json(ctl(daemon, "scan", "--periods", "2", "--hold-s", "0.05", "--json"))
    last = daemon.client().status()["last_scan"]
    assert d["finished"] and d["event"]["scan_id"] == d["reply"]["scan_id"] == last["scan_id"]
    assert d["event"]["metrics"]["rms_um"] == last["metrics"]["rms_um"]


def test_setpoint_then_stop_and_reset_stats(daemon):
    r = ok_json(ctl(daemon, "setpoint", "12", "--ramp-um-s", "5", "--json"))  # a slow move: still running at stop
    assert r["samples"] > 0
    s = ok_json(ctl(daemon, "stop", "--json"))
    assert s["stopped"] == "move" or daemon.client().status()["y_d_um"] == pytest.approx(12.0)
    r = ok_json(ctl(daemon, "reset-stats", "--json"))
    assert r["ok"]


def test_config_reports_the_daemons_configuration(daemon):
    assert ok_json(ctl(daemon, "config", "loop.rate_hz", "--json")) == 10000.0
    p = ctl(daemon, "config", "zmq")
    block = daemon.client().status()["telemetry"]["block"]
    assert p.returncode == 0 and ["zmq.telemetry_block", str(block)] in [ln.split() for ln in p.stdout.splitlines()]
    p = ctl(daemon, "config", "loop.nope")
    assert p.returncode == 2 and "'nope'" in p.stderr


def test_refusals_are_exit_3_with_the_daemons_message(daemon):
    p = ctl(daemon, "reset-fault")  # not in fault
    assert p.returncode == 3 and "refused" in p.stderr and "reset_fault" in p.stderr
    p = ctl(daemon, "load", "2000", "--json", prog=MRAIRC_RT_CTL)
    assert p.returncode == 3 and "out of range" in p.stderr
    assert json.loads(p.stdout)["ok"] is False


def test_events_tails_the_event_topic(daemon):
    argv = [*mrairc_ctl(), "events", "--count", "1", "--seconds", "40", "--json",
            "--command-endpoint", daemon.command_endpoint, "--telemetry-endpoint", daemon.telemetry_endpoint]
    tail = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=str(ROOT),
                            stdin=subprocess.DEVNULL)
    try:
        c = daemon.client()
        sid = None
        t_end = time.monotonic() + 30
        while tail.poll() is None and time.monotonic() < t_end:  # a scan every second until the tail has one
            if sid is None or (c.status().get("last_scan") or {}).get("scan_id") == sid:
                sid = c.start_scan(periods=1, hold_s=0.0)["scan_id"]
            time.sleep(0.5)
        out, err = tail.communicate(timeout=LIVENESS_S)
    finally:
        if tail.poll() is None:
            tail.kill()
            tail.wait(5)
    assert tail.returncode == 0, err
    ev = json.loads(out.splitlines()[0])
    assert ev["event"] in ("scan_finished", "scan_aborted") and "received_unix_s" in ev


def test_unreachable_daemon_is_exit_4_for_commands_and_events():
    dead = f"tcp://127.0.0.1:{free_port()}"
    for sub in (["status", "--timeout", "0.5"], ["events", "--timeout", "0.5", "--seconds", "1"],
                ["scan", "--timeout", "0.5"]):
        p = subprocess.run([*mrairc_ctl(), "--command-endpoint", dead, *sub],
                           capture_output=True, text=True, timeout=LIVENESS_S, cwd=str(ROOT), stdin=subprocess.DEVNULL)
        assert p.returncode == 4, (sub, p.stdout, p.stderr)
        assert dead in p.stderr and "Traceback" not in p.stderr


def test_malformed_endpoint_is_a_usage_error():
    p = subprocess.run([*MRAIRC_RT_CTL, "status", "--command-endpoint", "localhost:5555"],
                       capture_output=True, text=True, timeout=LIVENESS_S, cwd=str(ROOT), stdin=subprocess.DEVNULL)
    assert p.returncode == 2 and "tcp://localhost:5555" in p.stderr


def test_fault_reset_fault_and_shutdown_through_the_console_script(make_daemon):
    # noisy sensor, tight fault window (as in test_daemon): holding at 2.5 um trips the window within a few samples
    d = make_daemon("hal.sil.noise_nm_rms=500", "loop.y_fault_max_um=3.0", "controller.initial=irc")
    def run(*args):
        return subprocess.run([*mrairc_ctl(), *args, "--command-endpoint", d.command_endpoint], capture_output=True, text=True,
                              timeout=LIVENESS_S, stdin=subprocess.DEVNULL)

    assert run("setpoint", "2.5", "--ramp-um-s", "500").returncode == 0
    c = d.client()
    t_end = time.monotonic() + 30
    while time.monotonic() < t_end and not (c.status()["state"] == "fault" and c.status()["y_um"] < 2.0):
        time.sleep(0.1)  # in fault, the safe output brings the stage back near 0 um
    p = run("status")
    rows = dict(ln.split(None, 1) for ln in p.stdout.splitlines() if " " in ln)
    assert p.returncode == 0 and rows["state"] == "fault (fault)" and "outside" in rows["fault"]
    p = run("setpoint", "1")
    assert p.returncode == 3 and "reset_fault" in p.stderr
    r = json.loads(run("reset-fault", "--json").stdout)
    assert r["ok"] and "outside" in r["cleared"]["reason"]
    assert c.status()["state"] == "run"
    p = run("shutdown", "--json")
    assert p.returncode == 0 and json.loads(p.stdout)["ok"], p.stderr
    assert d.proc.wait(15) == 0
    assert d.exit_line(d.read_rest_of_stdout())["reason"] == "shutdown command"
