"""MMST building blocks against independent computations: the gain schedule's interpolation (scipy), the load
bank's estimate on open-loop data of a known load, unbiased under sensor noise, its immunity to a DC offset,
and no decision without excitation."""

import math

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from mrairc_rt.control.laws.mmst import GainSchedule, Mmst, build_bank as _build_bank
from mrairc_rt.wiring import build, sil_stage
from mrairc_rt.config import load_config

CFG = load_config()


def build_bank(cfg):
    return _build_bank(cfg.controller.mmst, cfg.stage.model_for, cfg.ts_s)


def test_schedule_interpolation_matches_scipy_bilinear_in_load_and_log_frequency():
    rng = np.random.default_rng(0)
    loads = (0.0, 100.0, 300.0, 700.0)
    freqs = (2.0, 5.0, 20.0)
    kd = rng.uniform(500, 5000, (4, 3))
    kt = rng.uniform(100, 300, (4, 3))
    sch = GainSchedule(loads, freqs, tuple(map(tuple, kd)), tuple(map(tuple, kt)))
    ikd = RegularGridInterpolator((loads, np.log(freqs)), kd)
    ikt = RegularGridInterpolator((loads, np.log(freqs)), kt)
    for load, f in [(0.0, 2.0), (50.0, 3.0), (299.0, 19.0), (650.0, 5.0), (700.0, 20.0)]:
        a, b = sch.lookup(load, f)
        assert a == pytest.approx(float(ikd([load, math.log(f)])[0]), rel=1e-12)
        assert b == pytest.approx(float(ikt([load, math.log(f)])[0]), rel=1e-12)
    # outside the table: clamped to its edge
    assert sch.lookup(5000.0, 100.0) == pytest.approx((kd[-1, -1], kt[-1, -1]))


def test_schedule_rejects_bad_tables():
    with pytest.raises(ValueError):
        GainSchedule((0.0, 100.0), (10.0,), ((1.0,),), ((1.0,), (2.0,)))
    with pytest.raises(ValueError):
        GainSchedule((100.0, 0.0), (10.0,), ((1.0,), (1.0,)), ((1.0,), (2.0,)))
    with pytest.raises(ValueError):
        GainSchedule((0.0, 100.0), (10.0,), ((1.0,), (math.nan,)), ((1.0,), (2.0,)))


def _open_loop(load_g: float, offset_um: float = 0.0, n: int = 8000, excite: bool = True, step_v: float = 2.0):
    """Drive the SIL stage (not the bank's code) with a square-ish excitation; return (y, u applied)."""
    ts = CFG.ts_s
    st = sil_stage(ts, load_g, models=CFG.stage.explicit_models(), initial_u_v=20.0)
    st.configure()
    st.activate()
    ys, us = [], []
    for k in range(n):
        u = 20.0 + (step_v if (k // 500) % 2 else -step_v) * excite
        y = st.read() + offset_um
        ys.append(y)
        us.append(st._u_pending_v)  # what the plant will see over the next sample (delay 1)
        st.write(u)
    return ys, us


@pytest.mark.parametrize("load_g,tol_g", [(0.0, 0.5), (200.0, 0.5), (400.0, 0.5), (1000.0, 0.5), (1500.0, 0.5),
                                          (25.0, 10.0), (75.0, 10.0), (333.0, 10.0), (650.0, 10.0), (950.0, 10.0),
                                          (1050.0, 10.0), (1250.0, 10.0)])
def test_bank_identifies_the_load_from_open_loop_data(load_g, tol_g):
    # exact at the bank's loads (a model's own output is fitted with w = 0 or 1), close between them: the
    # least-squares blend of two neighbouring models' responses is not exactly the response of the load between
    # them (here 75 g reads 80.6, 950 g 944.5)
    bank = build_bank(CFG)
    ys, us = _open_loop(load_g)
    bank.settle(20.0, ys[0])
    for y, u in zip(ys, us):
        bank.step(y, u)
    assert bank.estimate(0.0) == pytest.approx(load_g, abs=tol_g)


@pytest.mark.parametrize("load_g", [200.0, 650.0])
def test_bank_estimate_is_unbiased_under_sensor_noise(load_g):
    # a small excitation (+-20 mV: +-14 nm of output) under 3 nm RMS of white sensor noise: noise raises every
    # J alike but cancels in e_a - e_b, so the least-squares weight stays centred on the noise-free estimate
    ys, us = _open_loop(load_g, step_v=0.02)

    def est(noise_seed):
        y = np.asarray(ys)
        if noise_seed is not None:
            y = y + np.random.default_rng(noise_seed).normal(0.0, 0.003, len(ys))
        bank = build_bank(CFG)
        bank.settle(20.0, float(y[0]))
        for yi, u in zip(y.tolist(), us):
            bank.step(yi, u)
        return bank.estimate(0.0)

    clean = est(None)
    noisy = [est(s) for s in range(5)]
    assert all(abs(e - clean) < 12.0 for e in noisy)
    assert abs(np.mean(noisy) - clean) < 5.0


def test_bank_estimate_leaves_the_edge_of_the_old_pair_under_noise():
    # the estimate sits at 100 g (a bank load, edge of the pairs 50-100 and 100-150); the stage is at 110 g.
    # Under noise every pair's residual carries the same floor, so a hysteresis between neighbouring pairs
    # would keep it at 100 g (it did, with this +-2 nm excitation under 3 nm of noise); the walk to the
    # neighbouring pair does not
    ys, us = _open_loop(110.0, step_v=0.003)
    y = np.asarray(ys) + np.random.default_rng(1).normal(0.0, 0.003, len(ys))
    bank = build_bank(CFG)
    bank.settle(20.0, float(y[0]))
    for yi, u in zip(y.tolist(), us):
        bank.step(yi, u)
    from_below, from_above, fresh = bank.estimate(100.0), bank.estimate(150.0), bank.estimate(0.0)
    assert abs(from_below - 110.0) < 8.0 and abs(from_above - 110.0) < 8.0
    assert from_below == pytest.approx(fresh) and from_above == pytest.approx(fresh)


def test_bank_ignores_a_dc_offset_of_the_measurement():
    bank = build_bank(CFG)
    ys, us = _open_loop(750.0, offset_um=0.8)  # e.g. an unmodelled mode's static gain, creep
    bank.settle(20.0, ys[0])
    for y, u in zip(ys, us):
        bank.step(y, u)
    assert bank.estimate(0.0) == pytest.approx(750.0, abs=10.0)


def test_bank_makes_no_decision_without_excitation():
    bank = build_bank(CFG)
    ys, us = _open_loop(1000.0, excite=False)
    bank.settle(20.0, ys[0])
    for y, u in zip(ys, us):
        bank.step(y, u)
    assert bank.estimate(300.0) is None


def test_mmst_scan_frequency_is_validated():
    c = build(CFG)
    from mrairc_rt.wiring import make_adaptive

    m = make_adaptive(CFG, c)
    assert isinstance(m, Mmst)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            m.set_scan_freq(bad)
