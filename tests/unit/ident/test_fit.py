"""Fits (mrairc_rt/ident/fit.py) against analytic responses computed here from polynomials (numpy polyval) and
scipy's ZOH discretisation: exact recovery, the higher modes' static term, the sampled-data model, the fit
percentage, confidence intervals that cover the truth, the no-peak fallback and the modal fit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from mrairc_rt.ident.fit import find_first_resonance, fit_modal, fit_percent, fit_second_order
from mrairc_rt.ident.frf import Frf

F = np.arange(1.0, 4000.0, 1.0)


def _g(f, sigma2, xi, wn):
    s = 2j * np.pi * np.asarray(f)
    return np.polyval([sigma2], s) / np.polyval([1.0, 2 * xi * wn, wn * wn], s)


def _mode(f, fm, xi, dc):
    w = 2 * np.pi * fm
    return _g(f, dc * w * w, xi, w)


def _peak(sigma2, xi, wn):
    """(Hz, dB) of the Bode peak on a dense grid."""
    f = np.linspace(1, 2000, 400001)
    m = np.abs(_g(f, sigma2, xi, wn))
    i = int(np.argmax(m))
    return f[i], 20 * np.log10(m[i])


def test_exact_response_is_recovered_exactly():
    h = _g(F, 1.198e6, 0.0425, 1293.4)
    fit = fit_second_order(Frf(F, h))
    m = fit.model
    assert (m.sigma2, m.xi, m.wn_rad_s) == pytest.approx((1.198e6, 0.0425, 1293.4), rel=1e-7)
    assert abs(fit.residual) < 1e-9 and fit.fit_percent == pytest.approx(100.0, abs=1e-5)
    lo, hi = fit.band_hz
    assert lo == 1.0 and hi == pytest.approx(3 * fit.resonance.f_peak_hz, rel=0.01)  # no next feature: 3 x peak


def test_first_mode_beside_two_higher_modes_within_the_targets():
    """Modes at 1.2 and 3 kHz (0.02 um/V each): the band stops below the anti-resonance and the static term takes
    their quasi-static gain, so the first mode's DC gain is not theirs + its own."""
    s2, xi, wn = 1.198e6, 0.0425, 1293.4
    h = _g(F, s2, xi, wn) + _mode(F, 1200.0, 0.02, 0.02) + _mode(F, 3000.0, 0.02, 0.02)
    fit = fit_second_order(Frf(F, h))
    m = fit.model
    assert fit.resonance.next_kind == "anti-resonance" and fit.band_hz[1] < fit.resonance.f_next_hz
    fp, pdb = _peak(m.sigma2, m.xi, m.wn_rad_s)
    tp, tdb = _peak(s2, xi, wn)
    assert abs(fp / tp - 1) < 0.005 and abs(pdb - tdb) < 0.5
    assert abs(m.dc_gain / (s2 / wn**2) - 1) < 0.02 and abs(m.xi / xi - 1) < 0.1
    assert fit.residual == pytest.approx(0.04, rel=0.15)
    # without the static term the higher modes distort the first mode (its DC gain -2.0 % here)
    plain = fit_second_order(Frf(F, h), residual=False).model
    assert abs(plain.dc_gain / (s2 / wn**2) - 1) > 10 * abs(m.dc_gain / (s2 / wn**2) - 1)


def test_sampled_data_through_a_zoh_and_a_delay_gives_the_continuous_model():
    ts, wn, xi, s2 = 1e-4, 2 * np.pi * 500.0, 0.0125, 0.5 * (2 * np.pi * 500.0) ** 2
    b, a, _ = signal.cont2discrete(([s2], [1.0, 2 * xi * wn, wn * wn]), ts, method="zoh")
    f = np.arange(2.0, 4000.0, 1.0)
    _, hz = signal.freqz(np.squeeze(b), a, worN=f, fs=1 / ts)
    hz = hz * np.exp(-2j * np.pi * f * ts)  # one sample of compute delay
    fit = fit_second_order(Frf(f, hz, ts_s=ts, delay_samples=1), residual=False)
    assert (fit.model.sigma2, fit.model.xi, fit.model.wn_rad_s) == pytest.approx((s2, xi, wn), rel=1e-6)
    # fitted as if continuous, the hold and the delay bias the damping (phase lag near the peak)
    cont = fit_second_order(Frf(f, hz), residual=False)
    assert abs(cont.model.xi / xi - 1) > 0.1


def test_fit_percent_is_the_normalised_error():
    h = np.array([1.0 + 1j, 2.0, 3.0 - 1j, 0.5j])
    g = h + np.array([0.1, -0.1j, 0.05, 0.0])
    expect = 100 * (1 - math.sqrt(0.01 + 0.01 + 0.0025) / np.sqrt(np.sum(np.abs(h - h.mean()) ** 2)))
    assert fit_percent(h, g) == pytest.approx(expect, rel=1e-12)


def test_confidence_intervals_cover_the_truth():
    """1 % complex Gaussian relative noise, 20 seeds: the 95 % intervals hold the true parameters ~95 % of the
    time (binomial: at least 16 of 20 with probability 0.98)."""
    s2, xi, wn = 8.0e5, 0.06, 1100.0
    h0 = _g(F, s2, xi, wn)
    hits = {"sigma2": 0, "xi": 0, "wn_rad_s": 0}
    for seed in range(20):
        rng = np.random.default_rng(seed)
        h = h0 * (1 + 0.01 * (rng.standard_normal(F.size) + 1j * rng.standard_normal(F.size)) / math.sqrt(2))
        fit = fit_second_order(Frf(F, h), residual=False)
        for k, true in (("sigma2", s2), ("xi", xi), ("wn_rad_s", wn)):
            lo, hi = fit.ci95[k]
            hits[k] += lo <= true <= hi
    assert all(v >= 16 for v in hits.values()), hits


def test_no_peak_falls_back_to_the_phase_crossing():
    s2, xi, wn = 4.0e5, 0.9, 700.0  # overdamped enough to have no resonant peak
    fit = fit_second_order(Frf(F, _g(F, s2, xi, wn)))
    assert fit.resonance.by == "phase"
    assert fit.resonance.f_peak_hz == pytest.approx(wn / (2 * np.pi), abs=1.0)
    assert (fit.model.xi, fit.model.wn_rad_s) == pytest.approx((xi, wn), rel=1e-5)


def test_low_coherence_bins_are_left_out():
    h = _g(F, 1.198e6, 0.0425, 1293.4)
    bad = (F > 190) & (F < 200)
    h_bad = h.copy()
    h_bad[bad] *= 3.0  # garbage where the coherence says so
    coh = np.where(bad, 0.3, 1.0)
    frf = Frf(F, h_bad, coh, coh >= 0.9, n_avg=5)
    fit = fit_second_order(frf)
    assert fit.model.wn_rad_s == pytest.approx(1293.4, rel=1e-6)


def test_band_override_and_its_check():
    h = _g(F, 1.198e6, 0.0425, 1293.4)
    assert fit_second_order(Frf(F, h), band_hz=(50.0, 300.0)).band_hz == (50.0, 300.0)
    with pytest.raises(ValueError, match="does not contain"):
        fit_second_order(Frf(F, h), band_hz=(300.0, 900.0))


def test_modal_fit_recovers_every_mode():
    s2, xi, wn = 0.5 * (2 * np.pi * 500) ** 2, 0.0125, 2 * np.pi * 500
    h = _g(F, s2, xi, wn) + _mode(F, 1400.0, 0.01, 0.03) + _mode(F, 3100.0, 0.015, -0.01)
    mf = fit_modal(Frf(F, h))
    assert len(mf.modes) == 2
    (f1, x1, g1), (f2, x2, g2) = mf.modes
    assert (f1, x1, g1) == pytest.approx((1400.0, 0.01, 0.03), rel=1e-4)
    assert (f2, x2, g2) == pytest.approx((3100.0, 0.015, -0.01), rel=1e-4)
    assert (mf.first.xi, mf.first.wn_rad_s) == pytest.approx((xi, wn), rel=1e-6)
    assert mf.fit_percent > 99.99


def test_first_resonance_is_the_lowest_peak_not_the_highest():
    h = _g(F, 0.7 * (2 * np.pi * 150) ** 2, 0.2, 2 * np.pi * 150) + _mode(F, 900.0, 0.005, 0.05)
    r = find_first_resonance(Frf(F, h))
    assert r.f_peak_hz == pytest.approx(150 * math.sqrt(1 - 2 * 0.04), abs=1.0)
    assert r.next_kind in ("anti-resonance", "mode") and r.f_next_hz < 900.0
