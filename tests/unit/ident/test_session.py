"""The identification session (mrairc_rt/ident/session.py): phases and their lengths, ramps, the stroke guard,
clamping, closed loop, and the same result driven tick by tick (as the daemon would) and by run_session."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrairc_rt.ident.excitation import LogSweep, Multisine
from mrairc_rt.ident.session import IdentSession, run_session
from mrairc_rt.wiring import sil_stage

TS = 1e-4


def _session(**kw):
    exc = kw.pop("exc", None) or Multisine(TS, 10, 1000, 0.1, 3, 1.0)
    args = dict(u_min_v=0.0, u_max_v=100.0, ramp_s=0.01, settle_s=0.02, tail_s=0.005)
    args.update(kw)
    return IdentSession(exc, TS, 40.0, **args), exc


def test_phases_lengths_and_ramps():
    s, exc = _session()
    s.start(0.0, 10.0, u_return_v=5.0)
    us, phases = [], []
    while not s.done:
        phases.append(s.phase_name)
        us.append(s.step(0.0))
    n = {p: phases.count(p) for p in set(phases)}
    assert n == {"ramp_in": 100, "settle": 200, "excite": exc.n_samples, "tail": 50, "ramp_out": 100}
    assert len(us) == s.n_total and s.progress == 1.0
    assert us[0] == pytest.approx(10.0 + 30.0 * (0.5 - 0.5 * math.cos(math.pi / 100)), rel=1e-12)
    assert us[99] == 40.0 and all(u == 40.0 for u in us[100:300])
    r = exc.signal()
    np.testing.assert_allclose(np.array(us[300:300 + exc.n_samples]) - 40.0, r, atol=1e-12)
    assert us[-1] == 5.0 and s.step(0.0) == 5.0  # done: holds the return drive
    rec = s.recording(1)
    assert len(rec.u) == exc.n_samples + 50 and rec.stage_time_s == pytest.approx(s.n_total * TS)
    np.testing.assert_allclose(rec.r[:exc.n_samples], r, atol=0)
    assert all(type(s.step(0.0)) is float for _ in range(3))


def test_stroke_guard_aborts_and_ramps_back():
    s, exc = _session(y_min_um=1.0, y_max_um=50.0)
    s.start(20.0, 0.0)
    k = 0
    while s.phase_name != "excite":
        s.step(20.0)
        k += 1
    for _ in range(10):
        s.step(20.0)
    s.step(60.0)  # outside the guard
    assert s.aborted == "stroke" and s.phase_name == "ramp_out"
    while not s.done:
        u = s.step(60.0)
    assert u == 0.0 and len(s.recording().u) == 10


def test_drive_is_clamped_and_counted():
    s, _ = _session(exc=LogSweep(TS, 10, 100, 0.05, 30.0, fade_s=0.005), u_max_v=60.0)
    s.start(0.0, 40.0)
    us = []
    while not s.done:
        us.append(s.step(0.0))
    assert max(us) == 60.0 and s.clamped > 0


class _Ctrl:
    """A controller stub: u = 40 + 0.1 (y_d - y), records its calls."""

    def __init__(self):
        self.calls = 0
        self.reset_at = None

    def reset(self, y, u, y_d):
        self.reset_at = (y, u, y_d)

    def update(self, y, y_d):
        self.calls += 1
        return 40.0 + 0.1 * (y_d - y)


def test_closed_loop_adds_the_excitation_to_the_controller():
    c = _Ctrl()
    s, exc = _session(controller=c, y_set_um=25.0)
    s.start(0.0, 0.0)
    us = []
    while not s.done:
        us.append(s.step(20.0))
    assert c.reset_at == (20.0, 40.0, 25.0)
    assert c.calls == 200 + exc.n_samples + 50  # settle, excite, tail
    np.testing.assert_allclose(np.array(us[300:300 + exc.n_samples]) - 40.5, exc.signal(), atol=1e-12)
    assert s.recording().closed_loop


def test_tick_by_tick_equals_run_session_on_the_sil():
    """The daemon runs read -> step -> write per tick; run_session does the same: identical recordings."""
    def make():
        st = sil_stage(TS, 0.0, noise_nm_rms=3.0, seed=4, quantize=True)
        st.configure()
        st.activate()
        return st

    s1, _ = _session(exc=Multisine(TS, 10, 1000, 0.05, 2, 1.0))
    hal = make()
    run_session(hal, s1, 0.0)
    s2, _ = _session(exc=Multisine(TS, 10, 1000, 0.05, 2, 1.0))
    hal = make()
    y = hal.read()
    s2.start(y, 0.0)
    while True:
        hal.write(s2.step(y))
        if s2.done:
            break
        y = hal.read()
    a, b = s1.recording(), s2.recording()
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.y, b.y)
    assert a.stage_time_s == b.stage_time_s


def test_start_needs_finite_values_and_u0_in_range():
    with pytest.raises(ValueError, match="drive range"):
        IdentSession(Multisine(TS, 10, 100, 0.05, 2, 1.0), TS, 120.0, u_min_v=0.0, u_max_v=100.0)
    s, _ = _session()
    with pytest.raises(ValueError):
        s.start(math.nan, 0.0)
