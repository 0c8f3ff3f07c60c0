"""The load family (mrairc_rt/plant/family.py): the paper's rule as a two-anchor instance, and the physical
interpolation (effective mass, log-linear damping) checked against hand formulas of a spring-mass stage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrairc_rt.plant.family import LoadFamily, LoadRule, perturbed_family
from mrairc_rt.plant.models import SecondOrderModel


def _dense_peak(m: SecondOrderModel, f_hi: float = 2000.0) -> tuple[float, float]:
    f = np.linspace(1.0, f_hi, 800_001)
    s = 2j * np.pi * f
    mag = np.abs(m.sigma2 / (s * s + 2 * m.xi * m.wn_rad_s * s + m.wn_rad_s**2))
    i = int(np.argmax(mag))
    return f[i], 20 * np.log10(mag[i])


@pytest.mark.parametrize("load", [0.0, 130.0, 500.0, 1000.0, 1250.0])
def test_paper_rule_is_the_mass_law_and_the_linear_db_line(load):
    r = LoadRule()
    m0 = (98.4 / 205.0) ** 2 * 1000.0 / (1 - (98.4 / 205.0) ** 2)  # 1000 g lowers 205 Hz to 98.4 Hz
    f_expect = 205.0 * math.sqrt(m0 / (m0 + load))
    db_expect = 18.5 + (-1.73 - 18.5) * min(load, 1000.0) / 1000.0  # held beyond 1000 g
    f, db = _dense_peak(r.model(load))
    assert f == pytest.approx(f_expect, abs=0.01)
    assert db == pytest.approx(db_expect, abs=1e-4)
    assert r.model(load).dc_gain == pytest.approx(1.198e6 / 1.673e6, rel=1e-12)


def _spring_mass(k: float, mass_g: float, xi: float, act: float = 1.0) -> SecondOrderModel:
    wn = math.sqrt(k / mass_g)
    return SecondOrderModel(sigma2=act / mass_g, xi=xi, wn_rad_s=wn)  # DC gain act/k


def test_mass_law_is_exact_for_a_load_on_the_moving_mass():
    k, M = 3.0e9, 400.0  # wn = sqrt(k / (M + m)) with m in g
    anchors = [(g, _spring_mass(k, M + g, 0.02 * (1 + g / 200))) for g in (0.0, 300.0, 1000.0)]
    fam = LoadFamily(anchors)
    for g in (50.0, 150.0, 650.0, 1400.0):  # inside segments and extrapolated beyond the last anchor
        assert fam(g).wn_rad_s == pytest.approx(math.sqrt(k / (M + g)), rel=1e-12)
    # DC gain act/k is load-independent here
    assert fam(650.0).dc_gain == pytest.approx(1.0 / k * (1.0 / 1.0), rel=1e-12)


def test_loglinear_damping_and_hold_beyond_the_anchors():
    a = SecondOrderModel(1e6, 0.01, 2000.0)
    b = SecondOrderModel(1e6 * 0.36 * 0.9, 0.16, 1200.0)  # at 800 g
    fam = LoadFamily([(200.0, a), (800.0, b)])
    # midway: xi the geometric mean, DC gain the mean
    assert fam(500.0).xi == pytest.approx(math.sqrt(0.01 * 0.16), rel=1e-12)
    assert fam(500.0).dc_gain == pytest.approx(0.5 * (a.dc_gain + b.dc_gain), rel=1e-12)
    # outside: held damping and DC gain; the frequency keeps the segment's mass law (1/f^2 linear)
    for g, end in ((0.0, a), (1500.0, b)):
        m = fam(g)
        assert m.xi == pytest.approx(end.xi, rel=1e-12) and m.dc_gain == pytest.approx(end.dc_gain, rel=1e-12)
        t = (g - 200.0) / 600.0
        inv = (1 - t) / a.wn_rad_s**2 + t / b.wn_rad_s**2
        assert m.wn_rad_s == pytest.approx(inv ** -0.5, rel=1e-12)
    assert LoadFamily([(200.0, a), (800.0, b)], damping="linear")(500.0).xi == pytest.approx(0.085)


def test_anchor_models_are_returned_exactly():
    ms = [SecondOrderModel(1e7, 0.012, 3141.6), SecondOrderModel(4e6, 0.05, 2200.0),
          SecondOrderModel(1.5e6, 0.2, 1500.0)]
    for kw in ({}, {"frequency": "linear"}, {"damping": "linear"}, {"frequency_of": "peak", "damping": "peak_db"}):
        fam = LoadFamily(list(zip((0.0, 400.0, 1000.0), ms)), **kw)
        for g, m in zip((0.0, 400.0, 1000.0), ms):
            got = fam(g)
            assert (got.sigma2, got.xi, got.wn_rad_s) == pytest.approx((m.sigma2, m.xi, m.wn_rad_s), rel=1e-10)


def test_one_anchor_is_a_constant_family_and_bad_families_are_refused():
    m = SecondOrderModel(1e6, 0.05, 1000.0)
    assert LoadFamily([(0.0, m)])(1500.0) == m
    with pytest.raises(ValueError, match="distinct"):
        LoadFamily([(0.0, m), (0.0, m)])
    with pytest.raises(ValueError, match="frequency"):
        LoadFamily([(0.0, m)], frequency="cubic")
    lin = LoadFamily([(0.0, SecondOrderModel(1e6, 0.05, 1000.0)), (100.0, SecondOrderModel(1e5, 0.05, 300.0))],
                     frequency="linear")
    with pytest.raises(ValueError, match="<= 0"):
        lin.check_envelope()  # the straight line in f crosses zero before 1500 g
    with pytest.raises(ValueError, match="load_g"):
        lin(1600.0)


def test_perturbed_family_moves_wn_xi_and_the_dc_gain():
    r = LoadRule()
    p = perturbed_family(r.model, resonance_pct=5.0, damping_pct=-30.0, gain_pct=10.0)
    for g in (0.0, 400.0, 1000.0):
        a, b = r.model(g), p(g)
        assert b.wn_rad_s == pytest.approx(1.05 * a.wn_rad_s, rel=1e-12)
        assert b.xi == pytest.approx(0.7 * a.xi, rel=1e-12)
        assert b.dc_gain == pytest.approx(1.1 * a.dc_gain, rel=1e-12)
    fam = r.family
    assert perturbed_family(fam) is fam
    with pytest.raises(ValueError):
        perturbed_family(r.model, damping_pct=-100.0)


def test_a_frequency_rising_with_load_is_held_outside_the_anchors():
    a = SecondOrderModel(1e6, 0.05, 1000.0)
    b = SecondOrderModel(2e6, 0.5, 1400.0)  # a heavier, strongly damped anchor with a HIGHER natural frequency
    fam = LoadFamily([(0.0, a), (1000.0, b)])
    assert fam(1500.0).wn_rad_s == pytest.approx(1400.0, rel=1e-12)
    assert fam(500.0).wn_rad_s == pytest.approx((0.5 / 1000.0**2 + 0.5 / 1400.0**2) ** -0.5, rel=1e-12)
    fam.check_envelope()
