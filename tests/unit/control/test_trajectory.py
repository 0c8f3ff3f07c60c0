"""control.trajectory: plans, the per-sample values, and their agreement with references.raster (one raster)."""

import math

import numpy as np
import pytest

from mrairc_rt.control.references import raster
from mrairc_rt.control.trajectory import (Trajectory, TrajPlan, metric_tail, plan_move, plan_scan, ramp_samples,
                                          scan_samples)


def _scan(y0, p, ts):
    return plan_scan(y0, p["offset_um"], p["freq_hz"], p["amplitude_um"], p["periods"], p["hold_s"],
                     p["ramp_um_s"], ts)


def test_triangle_unit_shape():
    # 1 Hz, sampled every 1/8 period, about 0 with a peak of 1: the unit triangle at phases 0, 1/8, ..., 1
    tr = Trajectory(TrajPlan(0.125, 0.0, 0.0, 0, n_scan=9, freq_hz=1.0, amplitude_um=2.0))
    np.testing.assert_allclose(tr.values(), [0, 0.5, 1, 0.5, 0, -0.5, -1, -0.5, 0], atol=1e-12)


def test_scan_values_equal_references_raster():
    ts = 1e-4
    for freq, periods, hold in ((10.0, 5.0, 0.2), (3.0, 2.5, 0.0), (47.0, 3.0, 0.05)):
        p = {"freq_hz": freq, "amplitude_um": 2.0, "offset_um": 10.0, "periods": periods, "hold_s": hold,
             "ramp_um_s": 50.0}
        plan = _scan(4.0, p, ts)
        traj = Trajectory(plan).values()
        assert len(traj) == plan.n
        ref = raster(ts, freq, 2.0, 10.0, periods, hold)
        np.testing.assert_array_equal(np.array(traj[plan.n_ramp:]), ref)
        ramp = np.array(traj[:plan.n_ramp])
        assert ramp[-1] == pytest.approx(10.0) and np.all(np.diff(ramp) >= 0)
        # peak velocity of the approach is the ramp rate (raised cosine), never a step
        assert np.max(np.diff(np.concatenate([[4.0], ramp]))) / ts <= 50.0 * 1.001
        assert plan.n_scan == scan_samples(periods, freq, ts) == round(periods / freq / ts)


def test_move_plan_and_zero_move():
    assert ramp_samples(0.0, 50.0, 1e-4) == 0
    plan = plan_move(2.0, 2.0, 50.0, 1e-4)
    assert plan.n == 0 and Trajectory(plan).values() == []
    plan = plan_move(0.0, 10.0, 50.0, 1e-4)
    assert plan.n == math.ceil(0.5 * math.pi * 10 / 50 / 1e-4)
    traj = Trajectory(plan).values()
    assert traj[-1] == pytest.approx(10.0) and traj[0] > 0.0


def test_metric_tail_covers_the_metric_window():
    p = {"freq_hz": 10.0, "amplitude_um": 2.0, "offset_um": 10.0, "periods": 500.0, "hold_s": 0.2,
         "ramp_um_s": 50.0}
    plan = _scan(10.0, p, 1e-4)
    m = metric_tail(plan)
    assert 2000 + 200 < m < plan.n_scan  # 2 periods + max delay, bounded for long scans
    p["periods"] = 5.0
    plan = _scan(10.0, p, 1e-4)
    assert 2000 + 200 <= metric_tail(plan) <= plan.n_hold + plan.n_scan
