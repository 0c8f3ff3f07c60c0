"""hal/shm.py and the dSPACE driver's ``shm`` board: the emulator and the driver as two objects in one process over
the same mmap'd registers (a file in tmp_path), each with its own fake clock. The plant's response is checked
against a second plant stepped by hand; the watchdog's expiry, latch and acknowledgement; the refusals."""

from __future__ import annotations

import os

import pytest

from hal import shm
from hal.base import CAP_APPLIED_DRIVE, CAP_FAULT_INJECTION, CAP_WATCHDOG, WatchdogExpired
from hal.converters import ChainSpec, ConverterChain
from hal.drivers.dspace import BoardUnavailableError, DspaceDriver, ShmBoard
from mrairc_rt.plant.emulator import PiezoStage
from mrairc_rt.plant.models import EQ1

TS = 1e-4
P = 100_000  # ns: the plant period and the emulator's


class Clock:
    def __init__(self, t: int = 10**12) -> None:
        self.t = t

    def __call__(self) -> int:
        return self.t


@pytest.fixture
def board(tmp_path):
    """(emulator, driver, clock): one clock for both (the same CLOCK_MONOTONIC, as across processes)."""
    clk = Clock()
    path = tmp_path / "board"
    emu = shm.BoardEmulator(path, PiezoStage(EQ1, TS), TS, clock_ns=clk, initial_u_v=14.0)
    drv = DspaceDriver(ShmBoard(ChainSpec(), 1, 1, str(path), clock_ns=clk), ChainSpec(), ts_s=TS)
    yield emu, drv, clk
    if drv.active:
        drv.deactivate()
    drv.close()
    emu.close()


def tick(emu, drv, clk, u, n=1):
    """n loop periods: the emulator wakes, then the driver reads and writes (the daemon's order)."""
    ys = []
    for _ in range(n):
        clk.t += P
        emu.wake(clk.t)
        ys.append(drv.read())
        drv.write(u)
    return ys


def test_layout_and_board_path(tmp_path):
    assert shm.REGISTER_BYTES == 256 and shm.DRIVER_PID < shm.Y_TRUE_UM < shm.N_SLOTS
    slots = list(shm.NAMES.values()) + [shm.Y_TRUE_UM, shm.LOAD_G, shm.U_APPLIED_V]
    assert len(set(slots)) == len(slots)
    assert shm.board_path("x").name == "x" and shm.board_path(str(tmp_path / "b")) == tmp_path / "b"
    for bad in ("", "a/b"):
        with pytest.raises(ValueError):
            shm.board_path(bad)


def test_driver_sees_the_plant_through_the_codes(board):
    emu, drv, clk = board
    assert drv.capabilities == {CAP_WATCHDOG, CAP_APPLIED_DRIVE} and CAP_FAULT_INJECTION not in drv.capabilities
    assert drv.lockstep is False
    drv.configure()
    drv.activate()
    c = ConverterChain(ChainSpec())
    assert drv.applied_drive_v() == pytest.approx(c.dac_code_to_u_v(c.u_v_to_dac_code(14.0)))
    ref = PiezoStage(EQ1, TS)
    u0 = c.dac_code_to_u_v(c.u_v_to_dac_code(14.0))
    ref.settle_at(u0)
    for _ in range(emu.regs.q[shm.PLANT_PERIODS]):
        ref.step(u0)
    u = c.dac_code_to_u_v(c.u_v_to_dac_code(30.0))
    ys = tick(emu, drv, clk, 30.0, 300)
    # the emulator applies at each wake-up the code it finds: the first wake-up still had 14 V
    expect = []
    for k in range(300):
        ref.step(u0 if k == 0 else u)
        expect.append(c.adc_code_to_y_um(c.y_um_to_adc_code(ref.measure())))
    assert ys == pytest.approx(expect, abs=1e-12)
    s = emu.regs.snapshot()
    assert s["writes"] == 300 and s["dac_code"] == c.u_v_to_dac_code(30.0) and s["driver_pid"] == os.getpid()


def test_watchdog_trips_once_latches_safe_and_the_driver_reports_and_acknowledges(board):
    emu, drv, clk = board
    drv.configure()
    drv.activate()
    drv.arm_watchdog(5.0)
    tick(emu, drv, clk, 40.0, 20)
    w_ns = emu.regs.q[shm.WRITE_NS]
    for _ in range(49):  # 4.9 ms without a write: not yet
        clk.t += P
        emu.wake(clk.t)
    assert emu.regs.q[shm.WD_TRIPS] == 0
    clk.t += P + 1  # the wake-up after 5 ms: the safe code, and the record of how long the output went unfed
    emu.wake(clk.t)
    s = emu.regs.snapshot()
    assert s["wd_trips"] == 1 and s["applied_code"] == s["safe_code"] == 0 and s["wd_trip_gap_ns"] == clk.t - w_ns
    assert 5_000_000 < s["wd_trip_gap_ns"] <= 5_000_000 + P + 1
    drv.write(40.0)  # a late write does not reach the output before the expiry has been reported
    clk.t += P
    emu.wake(clk.t)
    assert emu.regs.q[shm.APPLIED_CODE] == 0
    with pytest.raises(WatchdogExpired, match=r"no write for 5 ms \(timeout 5 ms\)"):
        drv.read()
    assert emu.regs.q[shm.WD_ACK] == 1
    tick(emu, drv, clk, 40.0, 2)  # acknowledged: the output follows the DAC again
    assert emu.regs.q[shm.APPLIED_CODE] == ConverterChain(ChainSpec()).u_v_to_dac_code(40.0)
    assert emu.regs.q[shm.WD_TRIPS] == 1


def test_a_dead_driver_leaves_the_output_safe(board):
    emu, drv, clk = board
    drv.configure()
    drv.activate()
    drv.arm_watchdog(2.0)
    tick(emu, drv, clk, 60.0, 10)
    for _ in range(5000):  # nobody writes, nobody acknowledges: 0.5 s later the output is still safe
        clk.t += P
        emu.wake(clk.t)
    assert emu.regs.q[shm.WD_TRIPS] == 1 and emu.regs.q[shm.APPLIED_CODE] == 0
    # the stage has come down from ~43 um to rest at 0 V (Eq. 1's decay rate xi wn = 55 /s: e^-27 in 0.5 s)
    assert emu.plant.y_true_um == pytest.approx(0.0, abs=1e-6)


def test_clean_stop_disarms(board):
    emu, drv, clk = board
    drv.configure()
    drv.activate()
    drv.arm_watchdog(2.0)
    tick(emu, drv, clk, 10.0, 3)
    drv.safe_state()
    drv.deactivate()
    assert emu.regs.q[shm.WD_TIMEOUT_NS] == 0
    for _ in range(100):
        clk.t += P
        emu.wake(clk.t)
    assert emu.regs.q[shm.WD_TRIPS] == 0 and emu.regs.q[shm.APPLIED_CODE] == 0


def test_stale_heartbeat_fails_the_read(board):
    emu, drv, clk = board
    drv.configure()
    drv.activate()
    tick(emu, drv, clk, 10.0, 2)
    clk.t += 600_000_000  # the emulator stopped waking (default stale_ms 500)
    with pytest.raises(BoardUnavailableError, match="no heartbeat for 600 ms"):
        drv.read()


def test_open_refuses_a_missing_stopped_or_busy_board(tmp_path):
    clk = Clock()
    missing = DspaceDriver(ShmBoard(ChainSpec(), 1, 1, str(tmp_path / "none"), clock_ns=clk), ChainSpec(), ts_s=TS)
    with pytest.raises(BoardUnavailableError, match="mrairc-rt emulator"):
        missing.configure()
    path = tmp_path / "b"
    emu = shm.BoardEmulator(path, PiezoStage(EQ1, TS), TS, clock_ns=clk)
    with pytest.raises(shm.BoardError, match="running there already"):
        # another live emulator (pid 1 is alive) on the same name
        emu.regs.q[shm.EMU_PID] = 1
        shm.BoardEmulator(path, PiezoStage(EQ1, TS), TS, clock_ns=clk)
    emu.regs.q[shm.EMU_PID] = os.getpid()
    emu.regs.q[shm.DRIVER_PID] = 1  # a live driver holds it
    busy = DspaceDriver(ShmBoard(ChainSpec(), 1, 1, str(path), clock_ns=clk), ChainSpec(), ts_s=TS)
    with pytest.raises(BoardUnavailableError, match="in use by another driver"):
        busy.configure()
    emu.regs.q[shm.DRIVER_PID] = 0
    emu.close(unlink=False)
    stopped = DspaceDriver(ShmBoard(ChainSpec(), 1, 1, str(path), clock_ns=clk), ChainSpec(), ts_s=TS)
    with pytest.raises(BoardUnavailableError, match="state stopped"):
        stopped.configure()
    (tmp_path / "junk").write_bytes(b"x" * 10)
    with pytest.raises(shm.BoardError, match="not a board"):
        shm.Registers.attach(tmp_path / "junk")


def test_emulator_catches_up_whole_periods_and_counts_late_wakes(tmp_path):
    clk = Clock()
    emu = shm.BoardEmulator(tmp_path / "b", PiezoStage(EQ1, TS), TS, clock_ns=clk)
    try:
        emu._deadline = clk.t + P
        clk.t += 35 * P // 10  # 3.5 periods: 3 plant samples, a wake-up 2.5 periods late
        emu.wake(clk.t)
        s = emu.regs.snapshot()
        assert s["plant_periods"] == 3 and s["late_wakes"] == 1 and s["emu_max_late_ns"] == 25 * P // 10
        assert emu._deadline == clk.t + P // 2  # the next deadline on the grid, in the future
    finally:
        emu.close()
    assert not (tmp_path / "b").exists()
