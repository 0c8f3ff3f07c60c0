"""The output watchdog outlives the daemon (issue 11, defect 7): the board emulator runs in a process of its own
(``mrairc-rt emulator``, registers in shared memory), the daemon drives it through the dSPACE driver's ``shm``
board and arms its watchdog at activation; SIGKILL the daemon mid-scan and the emulator's output register goes to
the safe code on its own.

What is asserted: the output went safe, and the emulator's own record of how long the output went unfed (from the
daemon's last DAC write to the wake-up that applied the safe code) is within the watchdog's timeout plus one
emulator period plus that wake-up's recorded lateness. No wall clock is read on the test's side for an assertion;
the time from the kill to the output going safe (CLOCK_MONOTONIC in both processes) is measured and reported.
``MRAIRC_WATCHDOG_RUNS=N`` repeats the kill N times on the same board; ``MRAIRC_WATCHDOG_OUT=FILE`` writes the
figures as JSON (docs/faults.md); ``MRAIRC_EMULATOR_FIFO=PRIO`` runs the emulator SCHED_FIFO at PRIO on the last
CPU (the daemon of ``make_daemon`` is on CPU 0)."""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hal import shm
from hal.converters import ChainSpec, ConverterChain

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "dspace-shm.yaml"
WATCHDOG_MS = 50.0  # configs/dspace-shm.yaml


def _json_line(proc, timeout: float, what: str) -> dict:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    t_end = time.monotonic() + timeout
    try:
        while time.monotonic() < t_end:
            if proc.poll() is not None:
                raise RuntimeError(f"{what} exited with {proc.returncode}: {proc.stderr.read()}")
            if sel.select(0.2):
                line = proc.stdout.readline()
                if line.strip().startswith("{"):
                    return json.loads(line)
        raise RuntimeError(f"{what}: no JSON line within {timeout} s")
    finally:
        sel.close()


@pytest.fixture
def emulator():
    """The board emulator as a child process on a board name of its own; yields (proc, ready, registers)."""
    name = f"mrairc-test-{os.getpid()}-{time.monotonic_ns()}"
    extra = []
    if os.environ.get("MRAIRC_EMULATOR_FIFO"):
        extra = ["--fifo-priority", os.environ["MRAIRC_EMULATOR_FIFO"], "--cpu", str(max(os.sched_getaffinity(0)))]
    proc = subprocess.Popen([sys.executable, "-m", "mrairc_rt", "emulator", "--config", str(CONFIG),
                             "--shm-name", name, *extra], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=str(ROOT))
    regs = None
    try:
        ready = _json_line(proc, 60.0, "the emulator")
        regs = shm.Registers.attach(ready["path"])
        yield proc, ready, regs, name
    finally:
        if regs is not None:
            regs.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        for f in (proc.stdout, proc.stderr):
            f.close()
        try:
            shm.board_path(name).unlink()
        except FileNotFoundError:
            pass


def _kill_mid_scan(make_daemon, regs, name) -> dict:
    q = regs.q
    d = make_daemon(f"hal.dspace.shm_name={name}", config=CONFIG)
    c = d.client(5.0)
    st = c.status()
    assert st["driver"] == "dspace" and st["hal"]["board_info"]["watchdog"]["armed"] is True
    assert q[shm.WD_TIMEOUT_NS] == int(WATCHDOG_MS * 1e6) and q[shm.DRIVER_PID] == d.proc.pid
    for attempt in range(3):  # a VM freeze longer than the timeout trips the watchdog (it is doing its job): again
        trips0 = q[shm.WD_TRIPS]
        if c.status()["state"] == "fault":
            c.reset_fault()
        c.start_scan(freq_hz=10.0, amplitude_um=2.0, offset_um=10.0, periods=100.0, hold_s=0.05)
        t_end = time.monotonic() + 30
        while c.status()["mode"] != "scan":
            assert time.monotonic() < t_end, "the scan did not start"
            time.sleep(0.05)
        time.sleep(0.3)
        st = c.status()
        if q[shm.WD_TRIPS] == trips0 and st["mode"] == "scan":
            break
        c.stop()
    else:
        raise AssertionError("the watchdog tripped before every kill (VM freezes?)")
    before = regs.snapshot()
    assert before["applied_code"] != before["safe_code"] and before["writes"] > 0  # mid-scan: ~14 V on the output
    t_kill = time.monotonic_ns()
    os.kill(d.proc.pid, signal.SIGKILL)
    d.proc.wait(10)
    t_end = time.monotonic() + 10
    while q[shm.WD_TRIPS] == trips0:
        assert time.monotonic() < t_end, "the output never went safe"
        time.sleep(0.001)
    after = regs.snapshot()
    assert after["applied_code"] == after["safe_code"] == ConverterChain(ChainSpec()).u_v_to_dac_code(0.0)
    assert after["wd_trips"] == trips0 + 1
    # the emulator's own record: the output went unfed for at most the timeout plus one of its periods (plus the
    # lateness it recorded for the wake-up that tripped)
    period = after["emu_period_ns"]
    assert WATCHDOG_MS * 1e6 < after["wd_trip_gap_ns"] <= WATCHDOG_MS * 1e6 + period + after["wd_trip_late_ns"]
    time.sleep(0.2)
    assert q[shm.APPLIED_CODE] == after["safe_code"] and q[shm.WD_TRIPS] == trips0 + 1  # and stays safe
    return {"kill_to_safe_ms": (after["wd_trip_ns"] - t_kill) * 1e-6, "unfed_ms": after["wd_trip_gap_ns"] * 1e-6,
            "last_write_to_kill_ms": (t_kill - after["write_ns"]) * 1e-6,
            "trip_wake_late_ms": after["wd_trip_late_ns"] * 1e-6,
            "u_before_v": before["u_applied_v"], "emulator_period_ms": period * 1e-6}


def test_sigkill_mid_scan_the_emulated_output_goes_safe_within_the_watchdog(emulator, make_daemon):
    proc, ready, regs, name = emulator
    assert ready["path"] == str(shm.board_path(name)) and regs.q[shm.EMU_STATE] == shm.RUNNING
    runs = [_kill_mid_scan(make_daemon, regs, name) for _ in range(int(os.environ.get("MRAIRC_WATCHDOG_RUNS", "1")))]
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=20)
    ex = [json.loads(ln) for ln in out.splitlines() if ln.startswith("{")][-1]
    assert proc.returncode == 0 and ex["event"] == "exit" and ex["wd_trips"] == len(runs)
    assert not shm.board_path(name).exists()
    path = os.environ.get("MRAIRC_WATCHDOG_OUT")
    if path:
        with open(path, "w") as f:
            json.dump({"watchdog_ms": WATCHDOG_MS, "runs": runs, "emulator_ready": ready, "emulator_exit": ex}, f,
                      indent=1)
