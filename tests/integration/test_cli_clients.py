"""The command-line clients against the real daemon (SIL, lockstep) and against dead or malformed endpoints: the
installed console scripts, `record`'s meta record and warnings, `export` of a live recording, and no hang
anywhere. Subprocess timeouts here are liveness bounds (a hang fails the test), never timing assertions."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mrairc_rt.clients.recorder import read_recording
from mrairc_rt.clients.connection import free_tcp_port as free_port

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]
LIVENESS_S = 60.0


def console_script(name: str) -> str:
    """An installed console script: next to this interpreter (the venv), else on PATH."""
    p = Path(sys.executable).parent / name
    found = str(p) if p.exists() else shutil.which(name)
    assert found, f"console script {name} is not installed (pip install -e .)"
    return found


def run(argv: list[str], cwd: Path = ROOT, timeout: float = LIVENESS_S) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=str(cwd), stdin=subprocess.DEVNULL)


def mrairc_rt(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return run([sys.executable, "-m", "mrairc_rt", *args], cwd=cwd)


def test_record_stores_the_daemons_status_and_exports_with_it(daemon, tmp_path):
    rec = tmp_path / "live.rec"
    p = mrairc_rt("record", "--out", str(rec), "--seconds", "1.5", "--quiet", "--telemetry-endpoint",
                  daemon.telemetry_endpoint, "--command-endpoint", daemon.command_endpoint)
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["status_stored"] and summary["blocks"] > 0 and summary["gaps"] == 0
    r = read_recording(str(rec))
    meta = r["meta"]
    st = daemon.client().status()
    assert meta["status"]["pid"] == st["pid"] == daemon.ready["pid"]
    assert meta["status"]["rate_hz"] == st["rate_hz"] and meta["status"]["driver"] == st["driver"]
    assert meta["command_endpoint"] == daemon.command_endpoint and meta["telemetry_endpoint"] == daemon.telemetry_endpoint
    assert meta["recorder"]["args"]["seconds"] == 1.5 and meta["topics"] == ["tel", "evt", "stats"]
    assert np.all(np.diff(r["seq"]) == 1) and r["info"]["blocks"] == summary["blocks"]

    h5py = pytest.importorskip("h5py")
    p = mrairc_rt("export", str(rec), "--to", "h5", "--json")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["samples"] == r["info"]["samples"] and s["meta"]
    with h5py.File(rec.with_suffix(".h5"), "r") as f:
        d = f["entry/instrument/daemon"]
        assert d.attrs["pid"] == st["pid"] and d.attrs["rate_hz"] == st["rate_hz"]
        np.testing.assert_array_equal(f["entry/telemetry/seq"][...], r["seq"])
        np.testing.assert_array_equal(f["entry/telemetry/y"][...], r["y"])


def test_record_on_a_dead_port_warns_and_exits_1(tmp_path):
    rec = tmp_path / "dead.rec"
    ep = f"tcp://127.0.0.1:{free_port()}"
    p = mrairc_rt("record", "--out", str(rec), "--seconds", "2", "--warn-after-s", "0.5", "--telemetry-endpoint", ep)
    assert p.returncode == 1, (p.stdout, p.stderr)
    assert "nothing received" in p.stderr and ep in p.stderr and "no message received" in p.stderr
    r = read_recording(str(rec))
    assert r["info"]["records"] == 1 and r["meta"]["status"] is None and r["info"]["samples"] == 0


def test_record_status_from_a_dead_command_port_is_a_warning_not_a_failure(daemon, tmp_path):
    rec = tmp_path / "r.rec"
    dead = f"tcp://127.0.0.1:{free_port()}"
    p = mrairc_rt("record", "--out", str(rec), "--seconds", "1", "--quiet", "--status-timeout", "0.5",
                  "--telemetry-endpoint", daemon.telemetry_endpoint, "--command-endpoint", dead)
    assert p.returncode == 0, p.stderr
    assert "no status from" in p.stderr and dead in p.stderr
    meta = read_recording(str(rec))["meta"]
    assert meta["status"] is None and "within 0.5 s" in meta["status_error"]


@pytest.mark.parametrize("prog", ["mrairc-scan", "mrairc-load-step"])
def test_timeout_against_a_dead_port_is_the_timeout_asked(prog, tmp_path):
    ep = f"tcp://127.0.0.1:{free_port()}"
    extra = ["--no-plot"] if prog == "mrairc-load-step" else []
    p = run([console_script(prog), "--timeout", "1", "--command-endpoint", ep, *extra], cwd=tmp_path)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert f"no reply from {ep} within 1 s" in p.stderr  # was: 10 s of waiting, then "within 0.976 s"
    assert "within 0." not in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("argv", [[sys.executable, str(ROOT / "scripts" / "scan.py")],
                                  [sys.executable, str(ROOT / "scripts" / "load_step.py")]])
def test_malformed_endpoint_is_a_usage_error_not_a_hang(argv):
    p = run(argv + ["--command-endpoint", "localhost:5711"])
    assert p.returncode == 2 and "--command-endpoint" in p.stderr and "tcp://localhost:5711" in p.stderr


def test_client_close_never_blocks_with_a_request_in_flight():
    # a request sent to a port nobody listens on stays queued in the REQ socket: close() must still return
    code = f"""
from mrairc_rt.clients.client import Client, DaemonTimeout, TelemetrySubscriber
c = Client("tcp://127.0.0.1:{free_port()}", timeout=0.3)
try:
    c.status()
except DaemonTimeout as e:
    print("timeout:", e)
s = c._socket()
s.send(b"queued")  # never delivered
c.close()
t = TelemetrySubscriber("tcp://127.0.0.1:{free_port()}")
t.close()
print("closed")
"""
    p = run([sys.executable, "-c", code])
    assert p.returncode == 0, p.stderr
    assert "within 0.3 s" in p.stdout and p.stdout.strip().endswith("closed")


def test_console_scan_runs_a_scan(daemon, tmp_path):
    p = run([console_script("mrairc-scan"), "--periods", "3", "--controller", "irc", "--load-g", "0", "--json",
             "--command-endpoint", daemon.command_endpoint, "--telemetry-endpoint", daemon.telemetry_endpoint],
            cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["finished"] and d["gaps"] == 0 and d["rms_um"] == pytest.approx(d["daemon"]["rms_um"], rel=1e-9)


def test_load_step_figure_goes_to_the_current_directory_not_the_checkout(daemon, tmp_path):
    pytest.importorskip("matplotlib")
    tracked = ROOT / "docs" / "figures" / "load_step.png"
    before = hashlib.sha256(tracked.read_bytes()).hexdigest() if tracked.exists() else None
    p = run([console_script("mrairc-load-step"), "--controllers", "irc", "--periods", "12", "--step-at-s", "0.5",
             "--json", "--command-endpoint", daemon.command_endpoint, "--telemetry-endpoint", daemon.telemetry_endpoint],
            cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["out"] == "load_step.png" and (tmp_path / "load_step.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    after = hashlib.sha256(tracked.read_bytes()).hexdigest() if tracked.exists() else None
    assert before == after


def test_ctrl_c_in_the_scan_client_stops_the_scan_without_a_traceback(daemon):
    # issue 12, rough edge 16: Ctrl-C in the demo's scan client ended in a KeyboardInterrupt traceback and left the
    # scan running on the daemon
    import signal
    import time

    from mrairc_rt.clients.client import Client

    p = subprocess.Popen([sys.executable, "-m", "mrairc_rt.clients.scan", "--periods", "200", "--freq-hz", "10",
                          "--command-endpoint", daemon.command_endpoint, "--telemetry-endpoint",
                          daemon.telemetry_endpoint], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with Client(daemon.command_endpoint, 5.0) as c:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and c.status()["scan"] is None:
            time.sleep(0.1)
        assert c.status()["scan"] is not None
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
        assert p.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
        assert c.status()["scan"] is None
