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
