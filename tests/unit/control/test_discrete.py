"""Unit tests of mrairc_rt/discrete.py against independent computations.

The implemented loop documented at the top of discrete.py is re-simulated here by hand, with the plant
realised by scipy.signal.cont2discrete (ZOH) on a hand-written state-space model, and compared with the
(b, a) tuples the module builds.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from mrairc_rt.plant.models import EQ1, SecondOrderModel
from mrairc_rt.control.design import design_irc
from mrairc_rt.control.discrete import (Tf, c2d, closed_loop_poles, discretise, is_stable, plant_z)

TS = 1e-4
DES = design_irc(EQ1)
OTHER = SecondOrderModel(sigma2=4.0e5, xi=0.02, wn_rad_s=900.0)


# --------------------------------------------------------------------------------------------------------
# independent helpers


def _zoh_ss(g: SecondOrderModel, ts: float):
    a = np.array([[0.0, 1.0], [-g.wn_rad_s**2, -2.0 * g.xi * g.wn_rad_s]])
    b = np.array([[0.0], [g.sigma2]])
    c = np.array([[1.0, 0.0]])
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, np.zeros((1, 1))), ts, method="zoh")
    return ad, bd[:, 0], cd[0]


def _simulate_loop(g, d, kd, kt, ts, y_d=None, y_track_ext=None, delay=1):
    """The loop of discrete.py's docstring, sample by sample (no saturation):

        e2[k] = y_d[k] - y[k];  yt[k] = yt[k-1] + ts*kt*e2[k];  v[k] = yt[k] + y[k] + d*u[k-1];
        u[k] = u[k-1] + ts*kd*v[k];  plant: x[k+1] = Ad x[k] + Bd * u[k-delay]  (y[k] = C x[k]).

    With ``y_track_ext`` the tracking loop is open and yt[k] = y_track_ext[k]. Returns y, yt, v, u, e2."""
    ad, bd, cd = _zoh_ss(g, ts)
    n = len(y_d) if y_d is not None else len(y_track_ext)
    x = np.zeros(2)
    hist = [0.0] * (delay + 1)  # hist[-1] = u[k-1], ...
    u_prev = 0.0
    yt_prev = 0.0
    out = {k: np.zeros(n) for k in ("y", "yt", "v", "u", "e2")}
    for k in range(n):
        y = float(cd @ x)
        if y_track_ext is None:
            e2 = y_d[k] - y
            yt = yt_prev + ts * kt * e2
        else:
            e2 = 0.0
            yt = y_track_ext[k]
        v = yt + y + d * u_prev
        u = u_prev + ts * kd * v
        # plant input over [k, k+1]: the command computed `delay` ticks ago
        hist.append(u)
        u_applied = hist[-1 - delay]
        hist.pop(0)
        x = ad @ x + bd * u_applied
        for name, val in (("y", y), ("yt", yt), ("v", v), ("u", u), ("e2", e2)):
            out[name][k] = val
        u_prev, yt_prev = u, yt
    return out


def _loop_state_matrix(g, d, kd, kt, ts):
    """Closed-loop state matrix of the loop above (delay 1), state [x[k]; u[k-1]; yt[k-1]]."""
    ad, bd, cd = _zoh_ss(g, ts)
    m = np.zeros((4, 4))
    m[:2, :2] = ad
    m[:2, 2] = bd
    # yt[k] = yt[k-1] - ts kt C x[k]  (+ ts kt y_d)
    yt_row = np.concatenate([-ts * kt * cd, [0.0, 1.0]])
    # u[k] = (1 + ts kd d) u[k-1] + ts kd (yt[k] + C x[k])
    u_row = np.concatenate([ts * kd * cd, [1.0 + ts * kd * d, 0.0]]) + ts * kd * yt_row
    m[2] = u_row
    m[3] = yt_row
    return m


def _rng_signal(n, seed):
    r = np.random.default_rng(seed)
    # a band-limited random signal: white noise through a one-pole low-pass, plus a few steps
    w = signal.lfilter([0.05], [1.0, -0.95], r.standard_normal(n))
    steps = np.repeat(r.uniform(-1, 1, n // 200 + 1), 200)[:n]
    return w + steps


# --------------------------------------------------------------------------------------------------------
# c2d / plant_z


@pytest.mark.parametrize("g", [EQ1, OTHER], ids=["eq1", "other"])
@pytest.mark.parametrize("delay", [0, 1, 2])
def test_plant_z_step_equals_sampled_continuous_step(g, delay):
    n = 300
    p = plant_z(g, TS, delay)
    assert p.a[0] == 1.0
    y_z = signal.lfilter(p.b, p.a, np.ones(n))
    t = np.arange(n) * TS
    _, y_c = signal.step((g.num, g.den), T=t)
    # ZOH is exact for a step: y_z[k] = y_c((k - delay) * ts), 0 before the delay
    expected = np.concatenate([np.zeros(delay), y_c[:n - delay]])
    np.testing.assert_allclose(y_z, expected, rtol=0, atol=1e-9 * np.max(np.abs(y_c)))
    assert p.dc_gain == pytest.approx(g.dc_gain, rel=1e-9)


def test_plant_z_matches_hand_simulated_zoh_state_space():
    n = 400
    u = _rng_signal(n, 3)
    p = plant_z(EQ1, TS, 1)
    ad, bd, cd = _zoh_ss(EQ1, TS)
    x = np.zeros(2)
    y = np.zeros(n)
    u_prev = 0.0
    for k in range(n):
        y[k] = cd @ x
        x = ad @ x + bd * u_prev  # one-sample compute delay: u[k] acts over [k+1, k+2]
        u_prev = u[k]
    np.testing.assert_allclose(signal.lfilter(p.b, p.a, u), y, rtol=0, atol=1e-10)


def test_c2d_tustin_frequency_warping():
    """Tustin: H(e^{jwT}) = Hc(j (2/T) tan(wT/2)) exactly."""
    tf = c2d(DES.m_damp_num, DES.m_damp_den, TS, "tustin")
    w = np.linspace(10.0, 0.9 * np.pi / TS, 200)
    z = np.exp(1j * w * TS)
    hz = np.polyval(tf.b[::-1], 1 / z) / np.polyval(tf.a[::-1], 1 / z)
    s = 1j * (2 / TS) * np.tan(w * TS / 2)
    hc = np.polyval(DES.m_damp_num, s) / np.polyval(DES.m_damp_den, s)
    np.testing.assert_allclose(hz, hc, rtol=1e-7, atol=1e-10)


def test_tf_dc_gain_and_order():
    t = Tf((0.0, 0.5, 0.25), (1.0, -0.5, 0.0))
    assert t.dc_gain == pytest.approx(0.75 / 0.5)
    assert t.order() == 2


# --------------------------------------------------------------------------------------------------------
# the "loop" reference models are the implemented loop, exactly


@pytest.mark.parametrize("g,kd,kt", [(EQ1, DES.kd, DES.kt), (OTHER, 700.0, 120.0)], ids=["eq1", "other"])
def test_loop_reference_models_equal_hand_simulated_loop(g, kd, kt):
    des = design_irc(g, kt=kt, kd=kd)
    dd = discretise(des, TS, 1, "loop")
    assert dd.m_damp.a[0] == 1.0 and dd.m_track.a[0] == 1.0
    n = 3000
    y_d = _rng_signal(n, 11)
    sim = _simulate_loop(g, des.d, kd, kt, TS, y_d=y_d)
    scale = max(1.0, np.max(np.abs(sim["y"])))
    # y / y_d
    np.testing.assert_allclose(signal.lfilter(dd.m_track.b, dd.m_track.a, y_d), sim["y"], rtol=0,
                               atol=1e-9 * scale)
    # y / y_track inside the closed tracking loop
    np.testing.assert_allclose(signal.lfilter(dd.m_damp.b, dd.m_damp.a, sim["yt"]), sim["y"], rtol=0,
                               atol=1e-9 * scale)


def test_loop_damping_model_equals_open_tracking_loop():
    dd = discretise(DES, TS, 1, "loop")
    n = 2000
    yt = _rng_signal(n, 5)
    sim = _simulate_loop(EQ1, DES.d, DES.kd, DES.kt, TS, y_track_ext=yt)
    np.testing.assert_allclose(signal.lfilter(dd.m_damp.b, dd.m_damp.a, yt), sim["y"], rtol=0, atol=1e-9)


@pytest.mark.parametrize("delay", [0, 2])
def test_loop_models_other_delays(delay):
    dd = discretise(DES, TS, delay, "loop")
    n = 2000
    y_d = _rng_signal(n, 8)
    sim = _simulate_loop(EQ1, DES.d, DES.kd, DES.kt, TS, y_d=y_d, delay=delay)
    np.testing.assert_allclose(signal.lfilter(dd.m_track.b, dd.m_track.a, y_d), sim["y"], rtol=0, atol=1e-9)


def test_sensitivity_filters_match_finite_differences():
    """discrete.py claims dy/dkd = (1/kd) T_damp[v] (inner loop, y_track given) and dy/dkt = (1/kt) T_track[e2];
    F_d = M_damp/kd0, F_t0 = M_track/(kt0 kd0) (times kd at run time). Check by finite differences."""
    dd = discretise(DES, TS, 1, "loop")
    n = 1500
    yt = _rng_signal(n, 21)
    h = 1e-4 * DES.kd
    a = _simulate_loop(EQ1, DES.d, DES.kd - h, DES.kt, TS, y_track_ext=yt)
    b = _simulate_loop(EQ1, DES.d, DES.kd + h, DES.kt, TS, y_track_ext=yt)
    c = _simulate_loop(EQ1, DES.d, DES.kd, DES.kt, TS, y_track_ext=yt)
    fd = (b["y"] - a["y"]) / (2 * h)
    s_d = signal.lfilter(dd.f_damp.b, dd.f_damp.a, c["v"])
    np.testing.assert_allclose(s_d, fd, rtol=0, atol=1e-6 * np.max(np.abs(fd)))

    y_d = _rng_signal(n, 22)
    h = 1e-4 * DES.kt
    a = _simulate_loop(EQ1, DES.d, DES.kd, DES.kt - h, TS, y_d=y_d)
    b = _simulate_loop(EQ1, DES.d, DES.kd, DES.kt + h, TS, y_d=y_d)
    c = _simulate_loop(EQ1, DES.d, DES.kd, DES.kt, TS, y_d=y_d)
    ft = (b["y"] - a["y"]) / (2 * h)
    s_t = DES.kd * signal.lfilter(dd.f_track0.b, dd.f_track0.a, c["e2"])
    np.testing.assert_allclose(s_t, ft, rtol=0, atol=1e-6 * np.max(np.abs(ft)))


# --------------------------------------------------------------------------------------------------------
# discrete vs continuous reference models


def _cont_step_fine(num, den, n, sub):
    t = np.arange(n * sub) * (TS / sub)
    _, y = signal.step((num, den), T=t)
    return y


@pytest.mark.parametrize("which", ["damp", "track"])
def test_zoh_reference_models_are_exact_at_the_samples(which):
    dd = discretise(DES, TS, 1, "zoh")
    num, den = ((DES.m_damp_num, DES.m_damp_den) if which == "damp" else (DES.m_track_num, DES.m_track_den))
    tf = dd.m_damp if which == "damp" else dd.m_track
    n = 600
    y_z = signal.lfilter(tf.b, tf.a, np.ones(n))
    _, y_c = signal.step((num, den), T=np.arange(n) * TS)
    # ZOH discretisation of Eqs. 8/9 reproduces their step response at the samples (no delay at all)
    np.testing.assert_allclose(y_z, y_c, rtol=0, atol=1e-9)


@pytest.mark.parametrize("which", ["damp", "track"])
def test_loop_reference_models_close_to_continuous(which):
    """The "loop" models include the one-sample compute delay, the ZOH and the Euler integrators, so they
    are NOT Eqs. 8/9 sampled. Honest tolerance: their step response may differ from the continuous one by
    no more than a 0.1 ms (1-sample) pure delay of the continuous response would (max |y(t) - y(t - 0.1 ms)|,
    ~0.056 for M_damp, ~0.029 for M_track; a 0.2 ms delay would give 0.113 and 0.058); observed: 0.022 and
    0.017 (unit step)."""
    dd = discretise(DES, TS, 1, "loop")
    num, den = ((DES.m_damp_num, DES.m_damp_den) if which == "damp" else (DES.m_track_num, DES.m_track_den))
    tf = dd.m_damp if which == "damp" else dd.m_track
    n = 1000
    y_z = signal.lfilter(tf.b, tf.a, np.ones(n))
    y_c = _cont_step_fine(num, den, n, 1)
    delayed_1 = np.concatenate([np.zeros(1), y_c[:-1]])
    tol = np.max(np.abs(y_c - delayed_1))
    assert 0.02 < tol < 0.07  # sanity of the yardstick itself
    err = np.max(np.abs(y_z - y_c))
    assert err < tol
    # best match over fractional shifts in [0, 0.2 ms] (half-sample grid) is within 3 % of the final value
    sub = 2
    y_f = _cont_step_fine(num, den, n, sub)
    errs = []
    for h in range(0, 2 * sub + 1):
        idx = sub * np.arange(n) - h
        shifted = np.where(idx < 0, 0.0, y_f[np.maximum(idx, 0)])
        errs.append(np.max(np.abs(y_z - shifted)))
    assert min(errs) < 0.03
    # both settle to 1 after 60 ms
    assert y_z[-1] == pytest.approx(1.0, abs=1e-3)


# --------------------------------------------------------------------------------------------------------
# DC gains, stability


@pytest.mark.parametrize("method", ["loop", "zoh", "tustin"])
def test_reference_models_unit_dc_gain(method):
    dd = discretise(DES, TS, 1, method)
    for tf in (dd.m_damp, dd.m_track):
        assert sum(tf.b) / sum(tf.a) == pytest.approx(1.0, abs=1e-8)
        assert tf.a[0] == 1.0
        assert np.all(np.abs(np.roots(tf.a)) < 1.0)
    # the sensitivity filters are the models scaled by 1/kd0 and 1/(kt0 kd0)
    np.testing.assert_allclose(np.array(dd.f_damp.b) * DES.kd, dd.m_damp.b, rtol=1e-12)
    np.testing.assert_allclose(np.array(dd.f_track0.b) * DES.kd * DES.kt, dd.m_track.b, rtol=1e-12)
    assert dd.f_damp.a == dd.m_damp.a and dd.f_track0.a == dd.m_track.a
    assert (dd.kd0, dd.kt0, dd.d, dd.ts_s, dd.delay_samples) == (DES.kd, DES.kt, DES.d, TS, 1)


def test_m_track_a0_override():
    dd = discretise(DES, TS, 1, "zoh", m_track_a0=3.847e11)
    num = [3.847e11]
    den = list(DES.m_track_den[:-1]) + [3.847e11]
    _, y_c = signal.step((num, den), T=np.arange(300) * TS)
    np.testing.assert_allclose(signal.lfilter(dd.m_track.b, dd.m_track.a, np.ones(300)), y_c, atol=1e-9)
    with pytest.raises(ValueError):
        discretise(DES, TS, 1, "loop", m_track_a0=3.847e11)


def test_discretise_bad_arguments():
    with pytest.raises(ValueError):
        discretise(DES, 0.0)
    with pytest.raises(ValueError):
        discretise(DES, TS, 1, "euler")


@pytest.mark.parametrize("g,kd,kt", [(EQ1, DES.kd, DES.kt), (EQ1, 2000.0, 50.0), (OTHER, 700.0, 120.0)])
def test_closed_loop_poles_equal_eigenvalues_of_hand_built_loop(g, kd, kt):
    d = DES.d if g is EQ1 else -2 * OTHER.dc_gain
    poles = closed_loop_poles(g, d, kd, kt, TS, 1)
    eig = np.linalg.eigvals(_loop_state_matrix(g, d, kd, kt, TS))
    key = lambda z: (round(z.real, 6), round(z.imag, 6))  # noqa: E731
    np.testing.assert_allclose(sorted(poles, key=key), sorted(eig, key=key), atol=1e-8)


def test_designed_gains_stable_and_huge_kt_unstable():
    assert is_stable(EQ1, DES.d, DES.kd, DES.kt, TS, 1)
    rho = np.max(np.abs(np.linalg.eigvals(_loop_state_matrix(EQ1, DES.d, DES.kd, DES.kt, TS))))
    assert rho < 1.0
    assert is_stable(EQ1, DES.d, DES.kd, DES.kt, TS, 1, margin=0.9 * (1 - rho))
    assert not is_stable(EQ1, DES.d, DES.kd, DES.kt, TS, 1, margin=1.1 * (1 - rho))
    assert not is_stable(EQ1, DES.d, DES.kd, 1e5, TS, 1)
    assert np.max(np.abs(np.linalg.eigvals(_loop_state_matrix(EQ1, DES.d, DES.kd, 1e5, TS)))) > 1.0


def test_stability_boundary_in_kt_matches_hand_built_loop():
    def rho(kt):
        return np.max(np.abs(np.linalg.eigvals(_loop_state_matrix(EQ1, DES.d, DES.kd, kt, TS))))

    lo, hi = 10.0, 1e5
    for _ in range(100):
        m = np.sqrt(lo * hi)
        lo, hi = (m, hi) if rho(m) < 1 else (lo, m)
    assert is_stable(EQ1, DES.d, DES.kd, lo * 0.999, TS, 1)
    assert not is_stable(EQ1, DES.d, DES.kd, lo * 1.001, TS, 1)
    # the continuous, delay-free Eq. 7 (xi -> 0) is only a rough guide here: same order of magnitude
    assert 0.2 < lo * DES.kd / DES.kt_kd_max < 5.0
