"""Excitation generators (mrairc_rt/ident/excitation.py) against independent computations: the log sweep's
instantaneous frequency from its zero crossings, the multisine's spectrum by FFT."""

from __future__ import annotations


import numpy as np
import pytest

from mrairc_rt.ident.excitation import LogSweep, Multisine, schroeder_phases

TS = 1e-4


def test_log_sweep_frequency_follows_the_exponential_law():
    f1, f2, T = 10.0, 1000.0, 2.0
    s = LogSweep(TS, f1, f2, T, 0.5, fade_s=0.01)
    x = s.signal()
    assert len(x) == 20000 and np.max(np.abs(x)) <= 0.5 + 1e-12
    # zero crossings: half periods; the local frequency at the midpoint of two crossings
    z = np.flatnonzero(np.signbit(x[1:]) != np.signbit(x[:-1]))
    tz = (z + x[z] / (x[z] - x[z + 1])) * TS  # linear interpolation between the samples
    mid = 0.5 * (tz[2:] + tz[:-2])
    f_meas = 1.0 / (tz[2:] - tz[:-2])
    f_law = f1 * (f2 / f1) ** (mid / T)
    sel = (mid > 0.05) & (mid < T - 0.05)
    assert np.max(np.abs(f_meas[sel] / f_law[sel] - 1)) < 0.02
    # the fades: zero at the first sample, full amplitude in the middle
    assert x[0] == 0.0
    assert np.max(np.abs(x[5000:15000])) == pytest.approx(0.5, rel=1e-3)


def test_next_is_rt_path_floats_and_zero_after_the_end():
    for e in (LogSweep(TS, 5, 100, 0.1, 1.0), Multisine(TS, 5, 100, 0.05, 2, 1.0)):
        vals = [e.next() for _ in range(e.n_samples + 5)]
        assert all(type(v) is float for v in vals)
        assert vals[-5:] == [0.0] * 5


def test_schroeder_phases_are_the_textbook_formula_for_consecutive_lines():
    k = np.arange(1, 21)
    np.testing.assert_allclose(schroeder_phases(k), -np.pi * k * (k - 1) / 20, atol=1e-12)


@pytest.mark.parametrize("lines", ["linear", "log"])
def test_multisine_spectrum_is_flat_on_its_lines_and_zero_elsewhere(lines):
    m = Multisine(TS, 20.0, 2000.0, 0.5, 3, 2.0, lines=lines, lines_per_decade=50)
    x = m.signal()
    N = m.period_samples
    assert N == 5000 and len(x) == 3 * N
    period = x[N:2 * N]  # the second period (the fade is inside the first)
    np.testing.assert_allclose(x[2 * N:], period, atol=1e-12)  # periodic
    X = np.abs(np.fft.rfft(period))
    on = np.zeros(len(X), bool)
    on[list(m.bins)] = True
    assert np.all((np.arange(len(X))[on] * 2.0 >= 20.0) & (np.arange(len(X))[on] * 2.0 <= 2000.0))
    assert np.ptp(X[on]) / np.mean(X[on]) < 1e-9  # flat amplitude
    assert np.max(X[~on]) < 1e-9 * np.mean(X[on])
    assert np.max(np.abs(period)) == pytest.approx(2.0, rel=1e-12)
    assert m.crest_factor == pytest.approx(2.0 / np.sqrt(np.mean(period**2)), rel=1e-12)
    if lines == "linear":
        assert len(m.bins) == 991 and m.crest_factor < 1.6


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        LogSweep(TS, 10, 6000, 1.0, 1.0)
    with pytest.raises(ValueError, match="amplitude"):
        Multisine(TS, 10, 100, 1.0, 2, 0.0)
    with pytest.raises(ValueError, match="periods"):
        Multisine(TS, 10, 100, 1.0, 1, 1.0)
