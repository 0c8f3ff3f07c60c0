"""Structural unit tests of mrairc_rt/controllers.py (the adaptation law's tuning is NOT tested here).

The references are independent: scipy.signal.lfilter for the filters and for the closed loop (the "loop"
reference model of discrete.py is the exact implemented loop, so the controller closed around the
hal.drivers.sil.SilStage nominal plant must reproduce lfilter(M_track) of y_d)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from mrairc_rt.plant.models import EQ1, SecondOrderModel
from mrairc_rt.plant.family import LoadRule
from hal.drivers.sil import SilStage
from mrairc_rt.control.irc import Iir, Irc, Limits
from mrairc_rt.control.laws.mit import Mrairc, MraircParams
from mrairc_rt.wiring import sil_stage
from mrairc_rt.control.design import design_irc
from mrairc_rt.control.discrete import Tf, discretise
from mrairc_rt.control.references import raster

TS = 1e-4
DES = design_irc(EQ1)
DD = discretise(DES, TS, 1, "loop")
U0 = 14.0  # operating point: drive in volts, well inside the 0-100 V chain
Y0 = EQ1.dc_gain * U0  # ~10 um


def _stage(model: SecondOrderModel = EQ1, u0: float = U0) -> SilStage:
    hal = sil_stage(TS, 0.0, models={0.0: model}, compute_delay_samples=1, initial_u_v=u0, timing="lockstep")
    hal.configure()
    hal.activate()
    return hal


def _run(ctrl, hal, y_d, switch=None):
    """read -> update -> write, one tick per sample. ``switch`` maps a tick index to a controller that
    takes over (``new.take_over(current)``) just before that tick's update."""
    switch = switch or {}
    n = len(y_d)
    out = {k: np.zeros(n) for k in ("y", "u", "kd", "kt", "sat")}
    for k in range(n):
        if k in switch:
            new = switch[k]
            new.take_over(ctrl)
            ctrl = new
        y = hal.read()
        u = ctrl.update(y, float(y_d[k]))
        hal.write(u)
        out["y"][k], out["u"][k], out["kd"][k], out["kt"][k] = y, u, ctrl.kd, ctrl.kt
        out["sat"][k] = ctrl.saturated
    return out


def _scan(freq=20.0, pp=2.0, periods=2.0, hold=0.02):
    return raster(TS, freq, pp, Y0, periods, hold)


# --------------------------------------------------------------------------------------------------------
# Iir


def _random_stable_tf(rng, n_a, n_b):
    r = rng.uniform(0.2, 0.95, n_a // 2)
    th = rng.uniform(0.1, 3.0, n_a // 2)
    poles = list(r * np.exp(1j * th)) + list(r * np.exp(-1j * th))
    if n_a % 2:
        poles.append(rng.uniform(-0.9, 0.9))
    a = np.real(np.poly(poles))
    b = rng.standard_normal(n_b + 1)
    return b, a


@pytest.mark.parametrize("seed,n_a,n_b", [(0, 4, 4), (1, 3, 1), (2, 2, 5), (3, 5, 0), (4, 1, 1)])
def test_iir_step_matches_lfilter(seed, n_a, n_b):
    rng = np.random.default_rng(seed)
    b, a = _random_stable_tf(rng, n_a, n_b)
    f = Iir(Tf(tuple(b), tuple(a)))
    x = rng.standard_normal(500)
    y = np.array([f.step(float(v)) for v in x])
    np.testing.assert_allclose(y, signal.lfilter(b, a, x), rtol=0, atol=1e-10)
    assert f.y == y[-1]


def test_iir_pure_gain_and_a0_check():
    f = Iir(Tf((2.5,), (1.0,)))
    assert [f.step(v) for v in (1.0, -2.0, 4.0)] == [2.5, -5.0, 10.0]
    with pytest.raises(ValueError):
        Iir(Tf((1.0, 0.5), (2.0, 0.1)))


@pytest.mark.parametrize("seed", range(4))
def test_iir_reset_steady_constant_output(seed):
    rng = np.random.default_rng(seed)
    b, a = _random_stable_tf(rng, 4, 3)
    f = Iir(Tf(tuple(b), tuple(a)))
    x = float(rng.uniform(-5, 5))
    # independent DC gain: lfilter of a long constant input, settled
    dc = signal.lfilter(b, a, np.ones(20000))[-1]
    f.reset_steady(x)
    assert f.y == pytest.approx(dc * x, rel=1e-9)
    ys = np.array([f.step(x) for _ in range(200)])
    np.testing.assert_allclose(ys, dc * x, rtol=1e-9, atol=1e-12)


def test_iir_reset_steady_on_the_reference_models():
    for tf in (DD.m_damp, DD.m_track, DD.f_damp, DD.f_track0):
        f = Iir(tf)
        f.reset_steady(3.0)
        dc = signal.lfilter(tf.b, tf.a, np.ones(60000))[-1]
        ys = [f.step(3.0) for _ in range(100)]
        np.testing.assert_allclose(ys, 3.0 * dc, rtol=1e-7)


# --------------------------------------------------------------------------------------------------------
# Irc closed around the SIL stage == the "loop" reference model


def test_irc_on_nominal_plant_equals_m_track():
    hal = _stage()
    ctrl = Irc(DD)
    ctrl.reset(Y0, U0, Y0)
    y_d = _scan()
    log = _run(ctrl, hal, y_d)
    expected = Y0 + signal.lfilter(DD.m_track.b, DD.m_track.a, y_d - Y0)
    np.testing.assert_allclose(log["y"], expected, rtol=0, atol=1e-9)
    assert not log["sat"].any()
    # the monitoring models inside the controller agree as well
    assert abs(ctrl.eps2) < 1e-9


def test_irc_damping_loop_equals_m_damp():
    """y / y_track: the controller's own y_track sequence through lfilter(M_damp) gives the measured y."""
    hal = _stage()
    ctrl = Irc(DD)
    ctrl.reset(Y0, U0, Y0)
    y_d = _scan(freq=50.0)
    yts, ys = [], []
    for r in y_d:
        y = hal.read()
        hal.write(ctrl.update(y, float(r)))
        ys.append(y)
        yts.append(ctrl.y_track)
    # in deviation from the operating point: y_track0 = -(y0 + d u0)
    yt0 = -(Y0 + DES.d * U0)
    expected = Y0 + signal.lfilter(DD.m_damp.b, DD.m_damp.a, np.array(yts) - yt0)
    np.testing.assert_allclose(ys, expected, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------------------------------------
# reset, take_over


@pytest.mark.parametrize("cls", [Irc, Mrairc])
def test_reset_is_bumpless(cls):
    hal = _stage()
    ctrl = cls(DD)
    ctrl.reset(Y0, U0, Y0)
    log = _run(ctrl, hal, np.full(1000, Y0))
    # currently exactly U0; 1e-12 V admits only round-off of the plant's ZOH equilibrium (|v| ~ 1e-14), while
    # a mis-initialised integrator would move u by volts (see the control case below)
    assert np.max(np.abs(log["u"] - U0)) <= 1e-12
    assert np.max(np.abs(log["y"] - Y0)) <= 1e-12
    assert log["kd"][-1] == DES.kd and log["kt"][-1] == DES.kt
    # control: the same run without the reset to the operating point does bump
    hal = _stage()
    bad = cls(DD)  # constructed at reset(0, 0)
    log_bad = _run(bad, hal, np.full(50, Y0))
    assert np.max(np.abs(log_bad["u"] - U0)) > 1.0


def test_take_over_irc_mrairc_and_back_without_jump():
    y_d = _scan(freq=20.0, periods=3.0, hold=0.01)
    k1, k2 = 400, 1100
    irc, mr = Irc(DD), Mrairc(DD)
    irc.reset(Y0, U0, Y0)
    log = _run(irc, _stage(), y_d, switch={k1: mr, k2: irc})
    du = np.abs(np.diff(log["u"]))
    typical = np.max(du[k1 - 60:k1 - 1])
    assert du[k1 - 1] <= 1.5 * typical  # u[k1] - u[k1-1]
    typical = np.max(du[k2 - 60:k2 - 1])
    assert du[k2 - 1] <= 1.5 * typical
    # on the nominal plant with the exact reference models the switch changes nothing at all
    ref = Irc(DD)
    ref.reset(Y0, U0, Y0)
    log_ref = _run(ref, _stage(), y_d)
    np.testing.assert_allclose(log["u"], log_ref["u"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(log["y"], log_ref["y"], rtol=0, atol=1e-9)


def test_take_over_on_perturbed_plant_without_jump():
    """On the 1000 g plant MRAIRC really adapts; switching in and out must still be continuous in u."""
    m1000 = LoadRule().model(1000.0)
    y_d = _scan(freq=20.0, periods=3.0, hold=0.01)
    k1, k2 = 500, 1300
    irc, mr = Irc(DD), Mrairc(DD)
    irc.reset(Y0, U0, Y0)
    log = _run(irc, _stage(m1000), y_d, switch={k1: mr, k2: irc})
    du = np.abs(np.diff(log["u"]))
    for k in (k1, k2):
        assert du[k - 1] <= 1.5 * np.max(du[k - 60:k - 1]) + 1e-12
    assert log["kd"][k1 - 1] == DES.kd  # Irc before the switch
    assert log["kd"][k2 - 1] != DES.kd  # MRAIRC adapted on the perturbed plant
    assert log["kd"][k2] == DES.kd  # Irc keeps its own fixed gains after taking back


# --------------------------------------------------------------------------------------------------------
# MRAIRC on the nominal plant: the design gains are an equilibrium


@pytest.mark.parametrize("law", ["normalized", "paper"])
def test_mrairc_nominal_plant_keeps_design_gains(law):
    ctrl = Mrairc(DD, MraircParams(law=law))
    ctrl.reset(Y0, U0, Y0)
    log = _run(ctrl, _stage(), _scan(freq=20.0, periods=2.0, hold=0.02))
    np.testing.assert_allclose(log["kd"], DES.kd, rtol=1e-6)
    np.testing.assert_allclose(log["kt"], DES.kt, rtol=1e-6)
    assert abs(ctrl.eps1) < 1e-9 and abs(ctrl.eps2) < 1e-9


# --------------------------------------------------------------------------------------------------------
# gains, freezing, saturation


@pytest.mark.parametrize("kwargs,field", [
    (dict(kd=50.0), "kd"), (dict(kd=1e6), "kd"), (dict(kd=math.nan), "kd"),
    (dict(kt=1.0), "kt"), (dict(kt=1e5), "kt"), (dict(kt=math.inf), "kt"),
])
def test_set_gains_out_of_bounds_names_field(kwargs, field):
    ctrl = Mrairc(DD)
    with pytest.raises(ValueError, match=rf"^{field}="):
        ctrl.set_gains(**kwargs)
    assert (ctrl.kd, ctrl.kt) == (DES.kd, DES.kt)  # unchanged


def test_set_gains_product_bound_and_valid_change():
    ctrl = Mrairc(DD, limits=Limits(kt_kd_max=5e5))
    with pytest.raises(ValueError, match=r"kt\*kd"):
        ctrl.set_gains(kd=2000.0, kt=300.0)
    ctrl.set_gains(kd=1500.0, kt=300.0)
    assert (ctrl.kd, ctrl.kt) == (1500.0, 300.0)
    ctrl.set_gains(kt=100.0)
    assert (ctrl.kd, ctrl.kt) == (1500.0, 100.0)
    ctrl.reset_gains()
    assert (ctrl.kd, ctrl.kt) == (DES.kd, DES.kt)


def test_mraircparams_validation():
    with pytest.raises(ValueError, match="law"):
        MraircParams(law="mit")
    with pytest.raises(ValueError, match="gamma_d"):
        MraircParams(gamma_d=math.nan)
    with pytest.raises(ValueError, match="rho_t"):
        MraircParams(rho_t=0.0)


def test_adapting_false_freezes_gains():
    m1000 = LoadRule().model(1000.0)
    y_d = _scan(freq=20.0, periods=1.0, hold=0.01)
    frozen = Mrairc(DD)
    frozen.reset(Y0, U0, Y0)
    frozen.adapting = False
    log = _run(frozen, _stage(m1000), y_d)
    assert np.all(log["kd"] == DES.kd) and np.all(log["kt"] == DES.kt)
    # control: the same run adapting does move the gains (the plant is off-nominal)
    live = Mrairc(DD)
    live.reset(Y0, U0, Y0)
    log = _run(live, _stage(m1000), y_d)
    assert np.max(np.abs(log["kd"] / DES.kd - 1)) > 1e-3


@pytest.mark.parametrize("cls", [Irc, Mrairc])
@pytest.mark.parametrize("direction", [+1, -1])
def test_saturation_limits_output(cls, direction):
    u_max = U0 + 1.0
    u_min = U0 - 0.5
    ctrl = cls(DD, limits=Limits(u_min_v=u_min, u_max_v=u_max))
    ctrl.reset(Y0, U0, Y0)
    # a 5 um step: needs ~ 7 V more (or less) drive, far beyond the limits
    y_d = np.concatenate([np.full(50, Y0), np.full(1500, Y0 + direction * 5.0)])
    log = _run(ctrl, _stage(), y_d)
    assert np.max(log["u"]) <= u_max and np.min(log["u"]) >= u_min
    assert (np.max(log["u"]) == u_max) if direction > 0 else (np.min(log["u"]) == u_min)  # limit reached
    assert log["sat"].any()
    if cls is Mrairc:
        # freeze_when_saturated: no gain change on a saturated tick
        sat = log["sat"].astype(bool)
        kd, kt = log["kd"], log["kt"]
        idx = np.nonzero(sat[1:])[0] + 1
        assert len(idx) > 0
        np.testing.assert_array_equal(kd[idx], kd[idx - 1])
        np.testing.assert_array_equal(kt[idx], kt[idx - 1])


@pytest.mark.parametrize("direction", [+1, -1])
def test_saturation_recovers_after_reference_reversal(direction):
    u_max, u_min = U0 + 1.0, U0 - 1.0
    ctrl = Irc(DD, limits=Limits(u_min_v=u_min, u_max_v=u_max))
    ctrl.reset(Y0, U0, Y0)
    # saturate, then ask for a value reachable inside the limits (0.3 um on the other side of Y0)
    target = Y0 - direction * 0.3
    assert u_min < target / EQ1.dc_gain < u_max
    y_d = np.concatenate([np.full(50, Y0), np.full(1500, Y0 + direction * 5.0), np.full(3000, target)])
    log = _run(ctrl, _stage(), y_d)
    assert log["sat"][1000]  # it did saturate
    assert abs(log["y"][-1] - target) < 0.01
    assert not log["sat"][-1]
