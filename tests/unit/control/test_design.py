"""Unit tests of mrairc_rt/design.py (paper Sec. III, Eqs. 1-9, 13) against independent computations.

The closed loops are rebuilt here from a state-space realisation of the Fig. 4 interconnection (not from
the polynomial formulas the module uses), the optimality of Eq. 6 is checked by a brute-force scan over
kd of the closed-loop roots, and Eq. 7 by Routh-Hurwitz on the 4th-order tracking polynomial.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from mrairc_rt.plant.models import EQ1, SecondOrderModel
from mrairc_rt.control import design
from mrairc_rt.control.design import design_irc, paper_discrepancies

# --------------------------------------------------------------------------------------------------------
# independent helpers


def _plant_ss(g: SecondOrderModel):
    """Controllable canonical realisation of G(s) = sigma2 / (s^2 + 2 xi wn s + wn^2), built by hand."""
    a = np.array([[0.0, 1.0], [-g.wn_rad_s**2, -2.0 * g.xi * g.wn_rad_s]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[g.sigma2, 0.0]])
    return a, b, c


def _damping_loop_ss(g: SecondOrderModel, d: float, kd: float):
    """Fig. 4 inner loop as a state-space system, input y_track, output y.

    States [x (plant), u (damping integrator state)]; u' = kd * (y_track + y + d*u) (positive feedback)."""
    a, b, c = _plant_ss(g)
    acl = np.block([[a, b], [kd * c, np.array([[kd * d]])]])
    bcl = np.array([[0.0], [0.0], [kd]])
    ccl = np.hstack([c, [[0.0]]])
    return acl, bcl, ccl, np.zeros((1, 1))


def _tracking_loop_ss(g: SecondOrderModel, d: float, kd: float, kt: float):
    """Fig. 4 both loops, input y_d, output y. Extra state y_track' = kt*(y_d - y)."""
    a, b, c = _plant_ss(g)
    acl = np.block([
        [a, b, np.zeros((2, 1))],
        [kd * c, np.array([[kd * d]]), np.array([[kd]])],
        [-kt * c, np.zeros((1, 1)), np.zeros((1, 1))],
    ])
    bcl = np.array([[0.0], [0.0], [0.0], [kt]])
    ccl = np.hstack([c, [[0.0, 0.0]]])
    return acl, bcl, ccl, np.zeros((1, 1))


def _tf_from_ss(sys):
    num, den = signal.ss2tf(*sys)
    num = np.atleast_1d(np.squeeze(num)) / den[0]
    # ss2tf leaves round-off (~1e-12 relative) in the structurally zero leading numerator terms
    big = np.abs(num) > 1e-9 * np.max(np.abs(num))
    num = num[np.argmax(big):]
    return num, den / den[0]


def _rel_close(actual, expected, rtol):
    actual = np.asarray(actual, float)
    expected = np.asarray(expected, float)
    assert actual.shape == expected.shape, (actual, expected)
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=0)


def _damping_of_complex_pair(den: np.ndarray) -> float:
    r = np.roots(den)
    c = r[np.abs(r.imag) > 1e-9 * np.abs(r)]
    if len(c) == 0:
        return math.nan
    return float(np.max(-c.real / np.abs(c)))


def _damping_char_poly(g: SecondOrderModel, d: float, kd: float) -> np.ndarray:
    """Eq. 13's denominator written out term by term from the paper (independent of design.py)."""
    xi, wn, s2 = g.xi, g.wn_rad_s, g.sigma2
    return np.array([1.0, 2 * xi * wn - kd * d, wn**2 - 2 * xi * wn * kd * d, -kd * (s2 + d * wn**2)])


RANDOM_MODELS = [
    SecondOrderModel(sigma2=3.0e5, xi=0.01, wn_rad_s=800.0),
    SecondOrderModel(sigma2=2.5e6, xi=0.08, wn_rad_s=2100.0),
    SecondOrderModel(sigma2=7.7e4, xi=0.003, wn_rad_s=410.0),
]


# --------------------------------------------------------------------------------------------------------
# Eq. 1 design: literal values given by the project's issue


def test_eq1_design_literal_values():
    des = design_irc(EQ1)
    assert des.d == pytest.approx(-1.4322, abs=1e-4)
    assert des.kd == pytest.approx(1074.0, abs=0.1)
    assert des.xi_max == pytest.approx(0.2071, abs=1e-4)
    _rel_close(des.m_damp_den, [1.0, 1648.2, 1.8422e6, 1.2867e9], 1e-4)
    assert des.kt == 258.0


def test_eq1_model_coefficients():
    # Eq. 1: 1.198e6 / (s^2 + 110 s + 1.673e6)
    np.testing.assert_allclose(EQ1.num, [1.198e6], rtol=1e-12)
    np.testing.assert_allclose(EQ1.den, [1.0, 110.0, 1.673e6], rtol=1e-12)


def test_eq3_eq5_by_hand():
    des = design_irc(EQ1)
    # Eq. 3 by hand: d = -2 b0 / a0
    assert des.d == pytest.approx(-2 * 1.198e6 / 1.673e6, rel=1e-12)
    # With d = -2 sigma^2/wn^2, Eq. 5 reduces to (sqrt(2) - 1)/2 for any plant
    assert des.xi_max == pytest.approx((math.sqrt(2) - 1) / 2, rel=1e-12)
    # Eq. 7 by hand
    wn2 = 1.673e6
    assert des.kt_kd_max == pytest.approx(-(1.198e6 + des.d * wn2) / des.d**2, rel=1e-12)
    assert des.kt_max == pytest.approx(des.kt_kd_max / des.kd, rel=1e-12)


# --------------------------------------------------------------------------------------------------------
# closed-loop polynomials vs an independent state-space interconnection


@pytest.mark.parametrize("g", [EQ1, *RANDOM_MODELS], ids=["eq1", "rand1", "rand2", "rand3"])
def test_damping_loop_matches_state_space_interconnection(g):
    d = design.feedthrough_d(g)
    kd = design.kd_at_xi_max(g, d)
    num, den = design.damping_loop(g, d, kd)
    num_ss, den_ss = _tf_from_ss(_damping_loop_ss(g, d, kd))
    _rel_close(den, den_ss, 1e-9)
    _rel_close(num, num_ss, 1e-9)
    # and the paper's Eq. 13 written out
    _rel_close(den, _damping_char_poly(g, d, kd), 1e-12)
    _rel_close(num, [kd * g.sigma2], 1e-12)


@pytest.mark.parametrize("g", [EQ1, *RANDOM_MODELS], ids=["eq1", "rand1", "rand2", "rand3"])
@pytest.mark.parametrize("kd_factor,kt", [(1.0, 258.0), (0.6, 90.0), (1.7, 40.0)])
def test_tracking_loop_matches_state_space_interconnection(g, kd_factor, kt):
    d = design.feedthrough_d(g)
    kd = kd_factor * design.kd_at_xi_max(g, d)
    num, den = design.tracking_loop(g, d, kd, kt)
    num_ss, den_ss = _tf_from_ss(_tracking_loop_ss(g, d, kd, kt))
    assert len(den) == 5
    _rel_close(den, den_ss, 1e-9)
    _rel_close(num, num_ss, 1e-9)
    # constant term of Eq. 9's denominator equals its numerator kt*kd*sigma^2 (DC gain 1)
    assert den[-1] == pytest.approx(kt * kd * g.sigma2, rel=1e-12)


def test_reference_models_frequency_response_matches_fig4_formula():
    """Evaluate T = C G / (1 - C (G + d)) pointwise in complex arithmetic and compare with Eq. 8/9's tf."""
    des = design_irc(EQ1)
    g, d, kd, kt = EQ1, des.d, des.kd, des.kt
    w = np.geomspace(1.0, 1e5, 300)
    s = 1j * w
    G = g.sigma2 / (s**2 + 2 * g.xi * g.wn_rad_s * s + g.wn_rad_s**2)
    Cd, Ct = kd / s, kt / s
    t_damp = Cd * G / (1 - Cd * (G + d))
    t_track = Ct * Cd * G / (1 - Cd * (G + d) + Ct * Cd * G)
    h_damp = np.polyval(des.m_damp_num, s) / np.polyval(des.m_damp_den, s)
    h_track = np.polyval(des.m_track_num, s) / np.polyval(des.m_track_den, s)
    np.testing.assert_allclose(h_damp, t_damp, rtol=1e-9)
    np.testing.assert_allclose(h_track, t_track, rtol=1e-9)


def test_reference_models_have_unit_dc_gain_and_are_stable():
    for g in (EQ1, *RANDOM_MODELS):
        des = design_irc(g, kt=0.2 * design.kt_kd_bound(g, design.feedthrough_d(g)) /
                         design.kd_at_xi_max(g, design.feedthrough_d(g)))
        assert des.m_damp_num[-1] / des.m_damp_den[-1] == pytest.approx(1.0, rel=1e-12)
        assert des.m_track_num[-1] / des.m_track_den[-1] == pytest.approx(1.0, rel=1e-12)
        assert np.all(np.roots(des.m_damp_den).real < 0)
        assert np.all(np.roots(des.m_track_den).real < 0)


# --------------------------------------------------------------------------------------------------------
# Eq. 5 / Eq. 6: kd maximises the damping of the complex pole pair


def _scan_best_kd(g, d, kd_lo, kd_hi, n=20001):
    kds = np.linspace(kd_lo, kd_hi, n)
    z = np.array([_damping_of_complex_pair(_damping_char_poly(g, d, k)) for k in kds])
    i = int(np.nanargmax(z))
    # refine: parabola through the three samples around the maximum
    h = kds[1] - kds[0]
    zm, z0, zp = z[i - 1], z[i], z[i + 1]
    off = 0.5 * (zm - zp) / (zm - 2 * z0 + zp) * h
    k_best = kds[i] + off
    return k_best, _damping_of_complex_pair(_damping_char_poly(g, d, k_best))


def test_eq6_exact_for_undamped_plant():
    """The analytic approach (Namavar et al.) is exact for xi_n = 0: the scan must reproduce Eqs. 5, 6."""
    g = SecondOrderModel(EQ1.sigma2, 0.0, EQ1.wn_rad_s)
    d = design.feedthrough_d(g)
    k_best, z_best = _scan_best_kd(g, d, 300.0, 3000.0)
    assert k_best == pytest.approx(design.kd_at_xi_max(g, d), rel=1e-3)
    assert z_best == pytest.approx(design.xi_max(g, d), rel=1e-6)


def test_eq6_approximately_optimal_for_eq1():
    """Eq. 1 has xi_n = 0.0425, which Eqs. 5-6 ignore. The brute-force optimum is kd ~ 1122 (Eq. 6 gives
    1074, 4.4 % below) and the best damping ratio of the complex pair is ~ 0.268, clearly ABOVE Eq. 5's
    0.2071 (the plant's own damping adds; Eq. 5 is the xi_n = 0 value, a lower bound here). So: the kd
    tolerance is 6 %, the max damping is only checked to be >= xi_max and within +35 %, and the damping
    reached at Eq. 6's kd is within 1 % of the true maximum (the optimum is flat)."""
    g = EQ1
    d = design.feedthrough_d(g)
    kd6 = design.kd_at_xi_max(g, d)
    k_best, z_best = _scan_best_kd(g, d, 300.0, 3000.0)
    assert abs(k_best / kd6 - 1.0) < 0.06
    assert design.xi_max(g, d) <= z_best < 1.35 * design.xi_max(g, d)
    z_at_eq6 = _damping_of_complex_pair(_damping_char_poly(g, d, kd6))
    assert z_at_eq6 == pytest.approx(z_best, rel=0.01)
    assert z_at_eq6 > design.xi_max(g, d)


@pytest.mark.parametrize("xi", [1e-3, 5e-3])
def test_eq6_close_for_lightly_damped_plants(xi):
    g = SecondOrderModel(EQ1.sigma2, xi, EQ1.wn_rad_s)
    d = design.feedthrough_d(g)
    k_best, z_best = _scan_best_kd(g, d, 300.0, 3000.0)
    # the bias grows ~ linearly with xi_n (4.4 % at 0.0425): < 1 % for xi_n <= 0.005
    assert k_best == pytest.approx(design.kd_at_xi_max(g, d), rel=0.01)
    assert z_best == pytest.approx(design.xi_max(g, d), rel=0.05)


def test_eq5_eq6_undefined_raise():
    g = EQ1
    with pytest.raises(ValueError):
        design.xi_max(g, -0.1 * g.dc_gain)  # |d| < dc gain: wn^2 + sigma2/d < 0
    with pytest.raises(ValueError):
        design.kd_at_xi_max(g, -0.1 * g.dc_gain)


# --------------------------------------------------------------------------------------------------------
# Eq. 7: Routh-Hurwitz stability bound on kt*kd for a lightly damped plant


def _routh_hurwitz_stable_quartic(p) -> bool:
    a4, a3, a2, a1, a0 = (float(x) for x in p)
    a3, a2, a1, a0 = a3 / a4, a2 / a4, a1 / a4, a0 / a4
    return a3 > 0 and a2 > 0 and a1 > 0 and a0 > 0 and a3 * a2 > a1 and a3 * a2 * a1 > a1**2 + a3**2 * a0


def _critical_kt(g, d, kd, stable) -> float:
    lo, hi = 1e-6, 1e7
    assert stable(lo) and not stable(hi)
    for _ in range(200):
        m = math.sqrt(lo * hi)
        if stable(m):
            lo = m
        else:
            hi = m
    return lo


@pytest.mark.parametrize("kd_factor", [0.5, 1.0, 2.0])
def test_eq7_bound_matches_routh_hurwitz_lightly_damped(kd_factor):
    g = SecondOrderModel(EQ1.sigma2, 0.001, EQ1.wn_rad_s)
    d = design.feedthrough_d(g)
    kd = kd_factor * design.kd_at_xi_max(g, d)
    # the 4th-order denominator written out independently: s * Eq.13-den + kt*kd*sigma2
    def poly(kt):
        p = np.concatenate([_damping_char_poly(g, d, kd), [0.0]])
        p[-1] += kt * kd * g.sigma2
        return p

    kt_rh = _critical_kt(g, d, kd, lambda kt: _routh_hurwitz_stable_quartic(poly(kt)))
    kt_roots = _critical_kt(g, d, kd, lambda kt: bool(np.all(np.roots(poly(kt)).real < 0)))
    assert kt_rh == pytest.approx(kt_roots, rel=1e-6)
    # Eq. 7 is the xi -> 0 limit; at xi = 0.001 the exact boundary is < 1 % above it
    assert kt_rh * kd == pytest.approx(design.kt_kd_bound(g, d), rel=0.02)
    # also the design's own tracking polynomial agrees with ours
    _rel_close(design.tracking_loop(g, d, kd, 100.0)[1], poly(100.0), 1e-12)


def test_eq7_exact_for_undamped_plant():
    g = SecondOrderModel(EQ1.sigma2, 0.0, EQ1.wn_rad_s)
    d = design.feedthrough_d(g)
    kd = design.kd_at_xi_max(g, d)
    def poly(kt):
        p = np.concatenate([_damping_char_poly(g, d, kd), [0.0]])
        p[-1] += kt * kd * g.sigma2
        return p
    kt_rh = _critical_kt(g, d, kd, lambda kt: _routh_hurwitz_stable_quartic(poly(kt)))
    assert kt_rh * kd == pytest.approx(design.kt_kd_bound(g, d), rel=1e-9)


# --------------------------------------------------------------------------------------------------------
# paper discrepancies


def _by_what(items, prefix):
    hits = [x for x in items if x["what"].startswith(prefix)]
    assert len(hits) == 1, [x["what"] for x in items]
    return hits[0]


def test_paper_discrepancies_kd_and_mtrack_constant():
    des = design_irc(EQ1)
    items = paper_discrepancies(des)
    kd = _by_what(items, "kd")
    assert kd["paper"] == 1098.0
    assert kd["equations"] == pytest.approx(1074.0, abs=0.1)
    assert kd["rel_diff"] == pytest.approx(1098.0 / 1074.0255 - 1.0, abs=1e-5)
    assert kd["rel_diff"] == pytest.approx(0.022, abs=0.001)

    mt = _by_what(items, "M_track constant")
    assert mt["paper"] == pytest.approx(3.847e11, rel=1e-12)
    # kt implied by 3.847e11 = kt * kd * sigma^2 with kd = 1074.03, sigma^2 = 1.198e6
    kt_implied = 3.847e11 / (1074.0255 * 1.198e6)
    assert kt_implied == pytest.approx(299.0, abs=0.1)
    assert "299.0" in mt["note"]
    assert mt["equations"] == pytest.approx(258.0 * 1074.0255 * 1.198e6, rel=1e-6)
    assert mt["rel_diff"] == pytest.approx(kt_implied / 258.0 - 1.0, rel=1e-5)


def test_paper_discrepancies_mdamp_agree_and_1098_does_not():
    des = design_irc(EQ1)
    items = paper_discrepancies(des)
    for name, printed in (("s^2", 1648.0), ("s^1", 1.842e6), ("s^0", 1.286e9)):
        it = _by_what(items, f"M_damp denominator {name}")
        assert it["paper"] == printed
        assert abs(it["rel_diff"]) < 1e-3
        assert it["note"] == "agrees to the printed precision"
    # independent: with kd = 1098 the s^2 coefficient would be 110 + 1098*1.4322 = 1682.6, not 1648
    assert 110.0 - 1098.0 * des.d == pytest.approx(1682.6, abs=0.1)
    assert "1683" in _by_what(items, "kd")["note"]
    dd = _by_what(items, "d (Eq. 17)")
    assert dd["rel_diff"] == pytest.approx(-1.43 / (-2 * 1.198e6 / 1.673e6) - 1.0, rel=1e-9)


# --------------------------------------------------------------------------------------------------------
# SecondOrderModel validation and design_irc argument checks


@pytest.mark.parametrize("kwargs", [
    dict(sigma2=0.0, xi=0.1, wn_rad_s=100.0),
    dict(sigma2=-1.0, xi=0.1, wn_rad_s=100.0),
    dict(sigma2=math.inf, xi=0.1, wn_rad_s=100.0),
    dict(sigma2=math.nan, xi=0.1, wn_rad_s=100.0),
    dict(sigma2=1.0, xi=-0.01, wn_rad_s=100.0),
    dict(sigma2=1.0, xi=math.nan, wn_rad_s=100.0),
    dict(sigma2=1.0, xi=0.1, wn_rad_s=0.0),
    dict(sigma2=1.0, xi=0.1, wn_rad_s=-5.0),
    dict(sigma2=1.0, xi=0.1, wn_rad_s=math.inf),
])
def test_second_order_model_rejects_bad_parameters(kwargs):
    bad = [k for k, v in kwargs.items() if not (math.isfinite(v) and (v > 0 or (k == "xi" and v >= 0)))]
    with pytest.raises(ValueError, match=bad[0]):
        SecondOrderModel(**kwargs)


@pytest.mark.parametrize("b0,a1,a0", [(0.0, 1.0, 1.0), (1.0, -1.0, 1.0), (1.0, 1.0, 0.0), (-2.0, 3.0, 4.0)])
def test_from_coefficients_rejects_bad(b0, a1, a0):
    with pytest.raises(ValueError):
        SecondOrderModel.from_coefficients(b0, a1, a0)


@pytest.mark.parametrize("b0,a1,a0", [(1.198e6, 110.0, 1.673e6), (3.3e5, 0.0, 4.4e5), (12.5, 7.0, 99.0)])
def test_from_coefficients_round_trip(b0, a1, a0):
    m = SecondOrderModel.from_coefficients(b0, a1, a0)
    np.testing.assert_allclose(m.den, [1.0, a1, a0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(m.num, [b0], rtol=1e-12)
    assert m.wn_rad_s == pytest.approx(math.sqrt(a0), rel=1e-14)
    assert m.xi == pytest.approx(a1 / (2 * math.sqrt(a0)), rel=1e-14, abs=0)
    assert m.dc_gain == pytest.approx(b0 / a0, rel=1e-14)
    m2 = SecondOrderModel.from_coefficients(m.sigma2, m.den[1], m.den[2])
    assert (m2.sigma2, m2.xi) == pytest.approx((m.sigma2, m.xi), rel=1e-14)
    assert m2.wn_rad_s == pytest.approx(m.wn_rad_s, rel=1e-14)


def test_design_irc_argument_checks():
    with pytest.raises(ValueError):
        design_irc(EQ1, d=0.5)
    with pytest.raises(ValueError):
        design_irc(EQ1, kt=0.0)
    with pytest.raises(ValueError):
        design_irc(EQ1, kt=math.nan)
    with pytest.raises(ValueError):
        design_irc(EQ1, kd=-3.0)
    des = design_irc(EQ1, kt=100.0, kd=900.0, d=-1.5)
    assert (des.kt, des.kd, des.d) == (100.0, 900.0, -1.5)
    # explicit gains flow into the reference models: Eq. 13 coefficients by hand
    _rel_close(des.m_damp_den, [1.0, 110.0 + 900.0 * 1.5, 1.673e6 + 110.0 * 900.0 * 1.5,
                                -900.0 * (1.198e6 - 1.5 * 1.673e6)], 1e-12)


def test_as_dict_is_consistent():
    des = design_irc(EQ1)
    dct = des.as_dict()
    assert dct["kd"] == des.kd and dct["kt"] == des.kt and dct["d"] == des.d
    np.testing.assert_allclose(dct["m_damp"]["den"], des.m_damp_den)
    np.testing.assert_allclose(dct["m_track"]["num"], [258.0 * des.kd * 1.198e6], rtol=1e-12)
    assert dct["kt_max"] == pytest.approx(-(1.198e6 - 2 * 1.198e6) / des.d**2 / des.kd, rel=1e-12)
