"""Frequency-response estimates (mrairc_rt/ident/frf.py) on known discrete systems (scipy's lfilter/freqz as the
independent reference): leakage-free multisine H1, the Welch sweep estimate, coherence marking, and the
closed-loop estimator with the reference as instrument."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from mrairc_rt.ident.excitation import LogSweep, Multisine
from mrairc_rt.ident.frf import estimate, welch_h1
from mrairc_rt.ident.session import Recording

TS = 1e-4
# a lightly damped resonance at 300 Hz (xi 0.03), DC gain 0.6, discretised by ZOH (scipy)
WN = 2 * np.pi * 300.0
BZ, AZ, _ = signal.cont2discrete(([0.6 * WN**2], [1.0, 2 * 0.03 * WN, WN**2]), TS, method="zoh")
BZ = np.squeeze(BZ)


def _rec(u, y, exc, r=None, closed=False):
    return Recording(u=u, y=y, r=np.zeros_like(u) if r is None else r, ts_s=TS, excitation=exc.describe(),
                     closed_loop=closed, u0_v=0.0, delay_samples=0)


def _truth(f):
    return signal.freqz(BZ, AZ, worN=f, fs=1 / TS)[1]


def test_multisine_h1_is_exact_on_its_lines():
    m = Multisine(TS, 10.0, 2000.0, 0.2, 4, 1.0)
    u = m.signal()
    y = signal.lfilter(BZ, AZ, u)
    frf = estimate(_rec(u, y, m))
    assert frf.n_avg == 3 and len(frf.f_hz) == len(m.bins)
    np.testing.assert_allclose(frf.f_hz, np.array(m.bins) * 5.0)
    # the first period is discarded, the rest is periodic steady state up to the 300 Hz mode's decay (e^-57/s)
    err = np.abs(frf.h / _truth(frf.f_hz) - 1)
    assert np.max(err) < 1e-4
    assert np.all(frf.coherence > 0.999999) and frf.valid.all()


def test_noise_lowers_the_coherence_and_marks_bins_invalid():
    m = Multisine(TS, 10.0, 4000.0, 0.2, 6, 1.0)
    u = m.signal()
    rng = np.random.default_rng(1)
    y = signal.lfilter(BZ, AZ, u) + 2e-3 * rng.standard_normal(len(u))
    frf = estimate(_rec(u, y, m), coherence_min=0.9)
    lo = frf.f_hz < 500
    hi = frf.f_hz > 3000  # |G| ~ 0.006 there: per-line SNR ~ 1
    assert frf.valid[lo].all() and not frf.valid[hi].all()
    assert np.median(frf.coherence[hi]) < 0.9 < np.min(frf.coherence[lo])
    # the errors are what the noise predicts: per line, E|dH/H|^2 = sigma^2 N / (|G X|^2 n) for a DFT X of one
    # period (N samples) and n averaged periods
    N = m.period_samples
    X = np.fft.rfft(u[N:2 * N])[np.round(frf.f_hz / 5.0).astype(int)]
    g = _truth(frf.f_hz)
    pred2 = 2e-3**2 * N / (np.abs(g * X) ** 2 * frf.n_avg)
    ratio = np.mean(np.abs(frf.h / g - 1) ** 2 / pred2)
    assert 0.8 < ratio < 1.25


def test_welch_sweep_estimate_matches_the_system():
    """Hann segments of 1 s over a 4 s sweep: 0.1 % typical, 1 % away from the resonance; near it the windowed
    sweep's non-stationarity costs a few % (the multisine is exact there, hence the default)."""
    s = LogSweep(TS, 5.0, 3000.0, 4.0, 1.0)
    u = np.concatenate([s.signal(), np.zeros(2000)])
    y = signal.lfilter(BZ, AZ, u)
    frf = estimate(_rec(u, y, s), segment_s=1.0)
    sel = (frf.f_hz > 20) & (frf.f_hz < 2000)
    err = np.abs(frf.h[sel] / _truth(frf.f_hz[sel]) - 1)
    far = np.abs(frf.f_hz[sel] - 300.0) > 30.0
    assert np.median(err) < 1e-3 and np.max(err[far]) < 0.015 and np.max(err) < 0.04


def test_closed_loop_the_reference_as_instrument_is_unbiased_where_h1_is_not():
    """y = G u + v (sensor noise), u = r - k y: the noise fed back into u biases H1(u, y) toward -1/k where v is
    strong against the excitation; S_ry / S_ru stays G (its error is variance only)."""
    rng = np.random.default_rng(3)
    m = Multisine(TS, 10.0, 600.0, 0.05, 100, 0.05)  # 30 weak lines, 5 s
    r = m.signal()
    n = len(r)
    v = 0.05 * rng.standard_normal(n)
    k = 0.5
    b, a = BZ, AZ  # the plant in direct form: x[i] from u up to i-1 (strictly proper ZOH model)
    u, x = np.zeros(n), np.zeros(n)
    for i in range(n):
        acc = 0.0
        for j in range(1, len(b)):
            if i >= j:
                acc += b[j] * u[i - j] - a[j] * x[i - j]
        x[i] = acc
        u[i] = r[i] - k * (acc + v[i])
    y = x + v
    iv = estimate(_rec(u, y, m, r, closed=True), coherence_min=0.0)
    g = _truth(iv.f_hz)
    N = m.period_samples
    f, h1, _, _ = welch_h1(u[N:], y[N:], TS, N, 0, "boxcar")
    h1 = h1[np.isin(np.round(f / 20.0), np.round(iv.f_hz / 20.0))]
    e_iv, e_h1 = np.median(np.abs(iv.h / g - 1)), np.median(np.abs(h1 / g - 1))
    assert e_iv < 0.1 and e_h1 > 3 * e_iv


def test_too_short_a_recording_is_an_error():
    m = Multisine(TS, 10.0, 1000.0, 0.2, 2, 1.0)
    u = m.signal()[:1500]
    with pytest.raises(ValueError, match="periods"):
        estimate(_rec(u, u, m))
