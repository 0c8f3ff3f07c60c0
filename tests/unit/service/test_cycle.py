"""The cycle's faults against a hand-ticked loop: every fault writes the safe value in the tick it is found,
aborts the trajectory, is recorded and emitted; the stopping ramp; the deadline clock's skip-ahead."""

from __future__ import annotations

import math

import pytest

from mrairc_rt.protocol.telemetry import SEG_FAULT, SEG_STOPPING
from mrairc_rt.service.clock import DeadlineClock
from mrairc_rt.service.cycle import FAULT, RUN


def _last(loop, col):
    return loop.rows.cols[col][loop.rows.n - 1]


def _fault_events(loop):
    return [e for e in loop.events if e["event"] == "fault"]


def test_exception_in_read_faults_with_the_safe_value_in_the_same_tick(make_loop):
    loop = make_loop()
    loop.call("start_scan", periods=3.0)
    loop.ticks(100)
    y_last, u_last = loop.cycle.y, loop.cycle.u

    def broken():
        raise OSError("ADC timeout")

    loop.cycle._read = broken
    loop.cycle.bind()
    loop.ticks(1)
    assert loop.cycle.state == FAULT and _last(loop, "seg") == SEG_FAULT and _last(loop, "u") == 0.0
    assert loop.hal.u_applied_v == 0.0  # hal.safe_state(): at once, not at the next write
    ev = _fault_events(loop)
    assert len(ev) == 1 and "ADC timeout" in ev[0]["reason"] and ev[0]["u_v"] == u_last
    assert loop.cycle.log.active["reason"] == ev[0]["reason"] and math.isnan(ev[0]["y_um"])
    assert sorted(e["event"] for e in loop.events) == ["fault", "scan_aborted"]
    assert ev[0]["y_d_um"] == loop.player.ref and loop.player.scan is None and y_last > 0


def test_clipped_sensor_faults_after_clip_s(make_loop):
    # the reading sits on the 100 um rail while the reference is elsewhere (a scan beyond the reach of the drive
    # would do the same): issue 11 defect 4
    loop = make_loop()
    loop.ticks(10)
    loop.hal.plant.x1 = 150.0  # the stage far beyond the sensor's range: the ADC clips at 100 um
    loop.hal.plant.x2 = 0.0
    n = loop.cycle.faults.clip_n
    for _ in range(n):
        loop.ticks(1)
        loop.hal.plant.x1 = 150.0
    assert loop.cycle.state == RUN
    loop.ticks(2)
    assert loop.cycle.state == FAULT and "clipped" in loop.cycle.log.active["reason"]
    assert _last(loop, "u") == 0.0


def test_stuck_sensor_faults_when_the_drive_moves(make_loop):
    loop = make_loop(**{"controller": {"initial": "irc"}})
    loop.call("set_setpoint", y_um=20.0, ramp_um_s=200.0)
    loop.ticks(100)
    frozen = loop.cycle.y
    loop.cycle._read = lambda: frozen  # the sensor stops updating; the controller keeps driving
    loop.cycle.bind()
    for _ in range(5000):
        loop.ticks(1)
        if loop.cycle.state == FAULT:
            break
    assert loop.cycle.state == FAULT and "stuck" in loop.cycle.log.active["reason"]


def test_divergence_faults(make_loop):
    loop = make_loop(loop={"faults": {"max_error_um": 0.5, "error_s": 0.001}})
    loop.call("set_setpoint", y_um=60.0, ramp_um_s=10000.0)  # the stage cannot follow: the error grows
    for _ in range(3000):
        loop.ticks(1)
        if loop.cycle.state == FAULT:
            break
    assert loop.cycle.state == FAULT and "diverged" in loop.cycle.log.active["reason"]


def test_stopping_ramp_is_monotone_and_ends_at_safe(make_loop):
    loop = make_loop(**{"controller": {"initial": "irc"}})
    loop.call("set_setpoint", y_um=10.0, ramp_um_s=500.0)
    loop.ticks(3000)
    u0 = loop.cycle.u
    loop.cycle.begin_stop("test")
    us = []
    while not loop.cycle.stop_done:
        loop.ticks(1)
        assert _last(loop, "seg") == SEG_STOPPING
        us.append(loop.cycle.u)
    assert us[-1] == 0.0 and all(b <= a for a, b in zip([u0] + us, us))
    assert len(us) == loop.cycle.ramp_n
    assert loop.events[-1]["event"] == "stopping"


class FakeClock:
    """Each reading advances 1 us (the spin makes progress); sleep advances by the time asked."""

    def __init__(self):
        self.t = 0

    def __call__(self):
        self.t += 1000
        return self.t

    def sleep(self, s):
        self.t += int(s * 1e9)


def test_deadline_clock_skips_ahead_after_an_overrun():
    fc = FakeClock()
    c = DeadlineClock(100_000, 50_000, clk=fc, sleep=fc.sleep)
    c.start(0)
    t0 = c.wait()
    assert 100_000 <= t0 <= 101_000 and c.deadline == 100_000 and c.next_ns == 200_000
    assert c.overrun(150_000) == 0
    c.wait()
    assert c.deadline == 200_000
    assert c.overrun(520_000) == 3  # 300, 400, 500 us were missed: the next deadline is 600 us, no burst
    assert c.next_ns == 600_000
    c.wait()
    assert c.deadline == 600_000


# ---- the measurement not following the drive (issue 11: a disconnected drive) ------------------------------------

def test_not_following_trips_when_the_filtered_residual_leaves_the_band():
    from mrairc_rt.service.faults import NOT_FOLLOWING, OK, FaultMonitor

    g, band, tau = 0.7, 10.0, 1000
    m = FaultMonitor(-5, 105, 0, 100, stuck_samples=1 << 40, follow_gain_um_v=g, follow_um=band, follow_samples=tau)
    m.reset(7.0, 10.0)  # the reference: y - g u = 0 at the start
    for k in range(5000):  # a measurement that follows (any offset it had at the start is taken out)
        u = 50.0 + 40.0 * math.sin(k * 1e-3)
        assert m.check_pre(g * u + 1e-3 * (k % 7), 0.0, u) == OK
    m.reset(7.0, 10.0)
    # the drive jumps by 30 V and the measurement stays: a residual step of -21 um through the first-order filter
    # f_n = r (1 - (1 - 1/tau)^n): it leaves the 10 um band at the first n with |f_n| > 10
    r = -g * 30.0
    n_expected = math.floor(math.log(1 - band / -r) / math.log(1 - 1 / tau)) + 1
    codes = [m.check_pre(7.0 + 1e-9 * (k % 2), 0.0, 40.0) for k in range(n_expected)]
    assert codes[:-1] == [OK] * (n_expected - 1) and codes[-1] == NOT_FOLLOWING
    assert "does not follow the drive" in m.describe(NOT_FOLLOWING, 7.0, 0.0, 40.0, 0.0, 1.0, 1.0)
    assert m.cause(NOT_FOLLOWING, 7.0) == "not_following"


def test_not_following_without_a_first_measurement_takes_the_first_reading_as_reference():
    from mrairc_rt.service.faults import OK, FaultMonitor

    m = FaultMonitor(-5, 105, 0, 100, follow_gain_um_v=0.7, follow_um=1.0, follow_samples=10)
    m.reset(math.nan, 0.0)  # e.g. the simulation's start
    assert all(m.check_pre(50.0 + 1e-6 * k, 0.0, 3.0) == OK for k in range(1000))


def test_a_disconnected_drive_during_a_scan_faults(make_loop):
    loop = make_loop()
    loop.call("start_scan", periods=20.0, hold_s=0.05)
    loop.ticks(2000)
    assert loop.cycle.state == RUN
    r = loop.call("inject_fault", kind="disconnect", duration_s=2.0, value=0.0)
    assert r["ok"] and r["injection"]["kind"] == "disconnect"
    for n in range(1, 20001):
        loop.ticks(1)
        if loop.cycle.state == FAULT:
            break
    ev = _fault_events(loop)
    assert loop.cycle.state == FAULT and len(ev) == 1 and ev[0]["cause"] == "not_following"
    assert _last(loop, "u") == 0.0 and loop.hal.u_applied_v == 0.0
    assert n < 2000  # well within the injection's 2 s


def test_fault_records_and_events_carry_the_cause(make_loop):
    from hal.base import WatchdogExpired

    loop = make_loop()
    loop.ticks(10)
    loop.call("inject_fault", kind="nan", duration_s=0.01)
    loop.ticks(1)
    ev = _fault_events(loop)
    assert ev[-1]["cause"] == "non_finite_measurement" and loop.cycle.log.active["cause"] == ev[-1]["cause"]
    loop.ticks(200)
    assert loop.call("reset_fault")["ok"]
    cleared = [e for e in loop.events if e["event"] == "fault_cleared"]
    assert cleared[-1]["cause"] == "non_finite_measurement"

    def expired():
        raise WatchdogExpired("test")

    loop.cycle._read = expired
    loop.cycle.bind()
    loop.ticks(1)
    assert _fault_events(loop)[-1]["cause"] == "watchdog"
    assert [h["cause"] for h in loop.call("status")["faults"]["history"]] == ["non_finite_measurement", "watchdog"]


def test_noisy_trips_on_jumps_the_stage_cannot_make_and_not_on_fast_motion():
    from mrairc_rt.service.faults import NOISY, OK, FaultMonitor

    m = FaultMonitor(-5, 105, -1e9, 1e9, stuck_samples=1 << 40, noise_um=3.0, noise_samples=50)
    m.reset(10.0, 0.0)
    # a 10 mm/s ramp (the fastest setpoint move): 1 um per sample
    assert all(m.check_pre(10.0 + 1.0 * k, 0.0, 0.0) == OK for k in range(1, 90))
    m.reset(10.0, 0.0)
    # alternating +-2 um around 50 um: |dy| = 4 um per sample; the filter f_n = 4 (1 - (1 - 1/50)^n) passes 3 um at
    # the first n with f_n > 3
    n_expected = math.floor(math.log(1 - 3.0 / 4.0) / math.log(1 - 1 / 50)) + 1
    m.y_last = 52.0
    codes = [m.check_pre(50.0 + (2.0 if k % 2 else -2.0), 0.0, 0.0) for k in range(n_expected)]
    assert codes[:-1] == [OK] * (n_expected - 1) and codes[-1] == NOISY
    assert m.cause(NOISY, 1.0) == "noisy" and "implausible sensor noise" in m.describe(NOISY, 1, 0, 0, 0, 1, 1)


def test_a_read_that_keeps_failing_in_fault_is_one_fault_and_the_safe_value_is_still_written(make_loop):
    loop = make_loop()
    loop.call("start_scan", periods=3.0)
    loop.ticks(100)
    loop.call("inject_fault", kind="dropout", duration_s=0.1)
    writes = []
    w = loop.cycle._write

    def spy(u):
        writes.append(u)
        w(u)

    loop.cycle._write = spy
    loop.cycle.bind()
    loop.ticks(1000)
    assert len(_fault_events(loop)) == 1 and loop.cycle.log.count == 1
    assert [e["event"] for e in loop.events].count("scan_aborted") == 1
    assert loop.cycle.log.errors_in_fault == 999 and writes == [0.0] * 999  # every tick after the first
    assert loop.call("status")["faults"]["errors_in_fault"] == 999
