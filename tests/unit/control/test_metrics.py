"""Unit tests of mrairc_rt/metrics.py (Eqs. 21-22) and mrairc_rt/references.py against brute force /
hand-written references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrairc_rt.control import references
from mrairc_rt.control.metrics import delay_compensated, delay_compensated_batch, scan_metrics, scan_window

# --------------------------------------------------------------------------------------------------------
# Eq. 21-22 brute force, pure Python


def _brute(y_d, y, window, k_max):
    """argmin_k max_t |y_d[t-k] - y[t]| over the last `window` samples, k = 0..min(k_max, n - window);
    ties go to the smallest k. Returns (k*, MAX, RMS)."""
    y_d = [float(v) for v in y_d]
    y = [float(v) for v in y]
    n = len(y)
    k_max = min(k_max, n - window)
    best_k, best = None, math.inf
    for k in range(k_max + 1):
        worst = 0.0
        for t in range(n - window, n):
            e = abs(y_d[t - k] - y[t])
            if e > worst:
                worst = e
        if worst < best:
            best, best_k = worst, k
    sq = 0.0
    for t in range(n - window, n):
        sq += (y_d[t - best_k] - y[t]) ** 2
    return best_k, best, math.sqrt(sq / window)


@pytest.mark.parametrize("seed", range(6))
def test_delay_compensated_matches_brute_force_random(seed):
    r = np.random.default_rng(seed)
    n = int(r.integers(80, 200))
    window = int(r.integers(10, n // 2))
    k_max = int(r.integers(0, n))
    y_d = np.cumsum(r.standard_normal(n))
    y = np.roll(y_d, int(r.integers(0, 20))) + 0.3 * r.standard_normal(n)
    m = delay_compensated(y_d, y, window, k_max)
    k, mx, rms = _brute(y_d, y, window, k_max)
    assert m.k_star == k
    assert m.max_um == pytest.approx(mx, rel=1e-12, abs=1e-15)
    assert m.rms_um == pytest.approx(rms, rel=1e-12, abs=1e-15)
    assert m.k_max == min(k_max, n - window)


def test_delay_compensated_delayed_triangle():
    ts = 1e-4
    n = 6000
    t = np.arange(n) * ts
    y_d = 5.0 + 2.0 * (2.0 / np.pi) * np.arcsin(np.sin(2 * np.pi * 10.0 * t))  # 10 Hz triangle, hand-made
    noise = 1e-3
    r = np.random.default_rng(42)
    y = np.concatenate([np.full(37, y_d[0]), y_d[:-37]]) + r.uniform(-noise, noise, n)
    m = delay_compensated(y_d, y, window=2000, k_max=200)
    assert m.k_star == 37
    assert not m.at_bound
    assert m.max_um <= noise
    assert m.max_um > 0.5 * noise  # MAX ~ the noise level, not 0
    # RMS of a uniform(-a, a) is a/sqrt(3)
    assert m.rms_um == pytest.approx(noise / math.sqrt(3), rel=0.1)
    # the undelayed error would be much larger (slope 80 um/s * 3.7 ms ~ 0.3 um)
    m0 = delay_compensated(y_d, y, window=2000, k_max=0)
    assert m0.k_star == 0 and m0.max_um > 0.2


def test_rms_and_max_formulas_direct_numpy():
    r = np.random.default_rng(7)
    y_d = r.standard_normal(500)
    y = r.standard_normal(500)
    window = 123
    m = delay_compensated(y_d, y, window, k_max=0)
    e = y_d[-window:] - y[-window:]
    assert m.max_um == pytest.approx(np.max(np.abs(e)), rel=1e-14)
    assert m.rms_um == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-14)
    assert m.k_star == 0 and not m.at_bound  # k_max = 0 is never "at bound"
    d = m.as_dict()
    assert d["max_um"] == m.max_um and d["k_star_at_bound"] is False


def test_k_star_at_bound_is_flagged():
    n = 1000
    y_d = np.sin(np.arange(n) * 0.01)
    y = np.concatenate([np.zeros(50), y_d[:-50]])  # true delay 50
    m = delay_compensated(y_d, y, window=300, k_max=20)
    assert m.k_star == 20 and m.at_bound
    m2 = delay_compensated(y_d, y, window=300, k_max=80)
    assert m2.k_star == 50 and not m2.at_bound
    assert m2.max_um == pytest.approx(0.0, abs=1e-15)


def test_k_max_clipped_to_n_minus_window():
    n = 100
    r = np.random.default_rng(1)
    y_d = r.standard_normal(n)
    y = r.standard_normal(n)
    m = delay_compensated(y_d, y, window=90, k_max=1000)
    assert m.k_max == 10
    k, mx, rms = _brute(y_d, y, 90, 10)
    assert (m.k_star, m.max_um) == (k, pytest.approx(mx))
    m = delay_compensated(y_d, y, window=n, k_max=5)
    assert m.k_max == 0 and m.k_star == 0


@pytest.mark.parametrize("seed", range(8))
def test_batch_matches_brute_force_row_by_row(seed):
    # random walks, and a coarsely rounded sine where several delays tie exactly (the first k must win)
    r = np.random.default_rng(100 + seed)
    n = int(r.integers(60, 400))
    window = int(r.integers(5, n // 2))
    k_max = int(r.integers(0, n))
    y_d = np.cumsum(r.standard_normal(n)) if seed % 2 else np.round(np.sin(np.arange(n) / 9.0), 1)
    y = np.stack([np.roll(y_d, int(r.integers(0, 25))) + (seed % 3) * 0.1 * r.standard_normal(n) for _ in range(4)])
    m = delay_compensated_batch(y_d, y, window, k_max, stride=int(r.integers(1, 30)), top=int(r.integers(1, 50)))
    assert m.k_max == min(k_max, n - window)
    for i in range(len(y)):
        k, mx, rms = _brute(y_d, y[i], window, k_max)
        assert m.k_star[i] == k
        assert m.max_um[i] == pytest.approx(mx, rel=1e-12, abs=1e-15)
        assert m.rms_um[i] == pytest.approx(rms, rel=1e-12, abs=1e-15)
    assert np.array_equal(m.at_bound, (m.k_star == m.k_max) & (m.k_max > 0))


def test_batch_on_a_delayed_raster_equals_the_scalar_function():
    ts, f = 1e-4, 2.0
    y_d = references.raster(ts, f, 2.0, 10.0, periods=5, hold_s=0.2)
    window, k_max = scan_window(ts, f)
    assert (window, k_max) == (10000, 200)
    r = np.random.default_rng(3)
    y = np.stack([np.concatenate([np.full(d, 10.0), y_d[:-d]]) + r.uniform(-1e-3, 1e-3, len(y_d))
                  for d in (3, 40, 77, 150)])
    m = delay_compensated_batch(y_d, y, window, k_max)
    for i in range(len(y)):
        s = delay_compensated(y_d, y[i], window, k_max)
        assert (m.k_star[i], m.max_um[i], m.rms_um[i]) == (s.k_star, s.max_um, pytest.approx(s.rms_um, rel=1e-14))


def test_batch_bad_arguments():
    with pytest.raises(ValueError):
        delay_compensated_batch(np.zeros(100), np.zeros((2, 99)), 10, 3)
    with pytest.raises(ValueError):
        delay_compensated_batch(np.zeros(100), np.zeros((2, 100)), 0, 3)
    with pytest.raises(ValueError):
        delay_compensated_batch(np.zeros(100), np.zeros((2, 100)), 10, -1)


@pytest.mark.parametrize("kwargs", [dict(window=0, k_max=3), dict(window=101, k_max=3)])
def test_delay_compensated_bad_window(kwargs):
    with pytest.raises(ValueError):
        delay_compensated(np.zeros(100), np.zeros(100), **kwargs)


def test_delay_compensated_bad_lengths_and_k_max():
    with pytest.raises(ValueError):
        delay_compensated(np.zeros(100), np.zeros(99), 10, 3)
    with pytest.raises(ValueError):
        delay_compensated(np.zeros(100), np.zeros(100), 10, -1)


def test_scan_metrics_window_and_bound():
    ts, f = 1e-4, 10.0
    y_d = references.raster(ts, f, 2.0, 10.0, periods=5, hold_s=0.0)
    y = np.concatenate([np.full(12, 10.0), y_d[:-12]])
    m = scan_metrics(y_d, y, ts, f, periods=2.0, max_delay_s=0.02)
    # window = 2 periods = 2000 samples; bound = min(0.02 s = 200 samples, quarter period = 250)
    assert m.k_max == 200
    assert m.k_star == 12
    assert m.max_um == pytest.approx(0.0, abs=1e-12)
    m = scan_metrics(y_d, y, ts, 100.0 / 3.0, periods=2.0, max_delay_s=0.02)
    assert m.k_max == 75  # quarter of a 300-sample period


# --------------------------------------------------------------------------------------------------------
# references


def _hand_triangle(n, ts, f, pp, offset):
    """Starts at offset going up, top at T/4, bottom at 3T/4, back at T: piecewise linear by hand."""
    out = []
    period = 1.0 / f
    for k in range(n):
        tau = (k * ts) % period / period
        if tau < 0.25:
            v = 4 * tau
        elif tau < 0.75:
            v = 1 - 4 * (tau - 0.25)
        else:
            v = -1 + 4 * (tau - 0.75)
        out.append(offset + 0.5 * pp * v)
    return np.array(out)


@pytest.mark.parametrize("f,pp,offset,periods,hold", [(10.0, 2.0, 10.0, 5.0, 0.2), (50.0, 7.0, 0.0, 3.0, 0.0),
                                                      (1.0, 1.0, 42.0, 2.0, 0.05)])
def test_raster_against_hand_triangle(f, pp, offset, periods, hold):
    ts = 1e-4
    y = references.raster(ts, f, pp, offset, periods, hold)
    n_hold = int(round(hold / ts))
    n_scan = int(round(periods / f / ts))
    assert len(y) == n_hold + n_scan
    # hold segment: length and value
    np.testing.assert_array_equal(y[:n_hold], np.full(n_hold, offset))
    scan = y[n_hold:]
    np.testing.assert_allclose(scan, _hand_triangle(n_scan, ts, f, pp, offset), atol=1e-9)
    # starts at the offset, going up
    assert scan[0] == pytest.approx(offset, abs=1e-12)
    assert scan[1] > scan[0]
    # peak-to-peak and offset
    assert np.max(scan) - np.min(scan) == pytest.approx(pp, rel=1e-9)
    assert 0.5 * (np.max(scan) + np.min(scan)) == pytest.approx(offset, abs=1e-9)
    # period: the scan repeats exactly after 1/f
    p = int(round(1 / f / ts))
    np.testing.assert_allclose(scan[p:], scan[:-p], atol=1e-9)
    assert not np.allclose(scan[p // 2:], scan[:-(p // 2)], atol=1e-3 * pp)
    # symmetric triangle: rising and falling halves equal length, constant |slope|
    one = scan[:p]
    dy = np.diff(np.concatenate([one, [scan[p]]]))
    rising = np.sum(dy > 0)
    falling = np.sum(dy < 0)
    assert abs(rising - falling) <= 1
    slope = 2 * pp * f * ts  # pp up in T/2
    np.testing.assert_allclose(np.abs(dy[np.abs(dy) > 0.9 * slope]), slope, rtol=1e-6)
    assert np.argmax(one) == pytest.approx(p / 4, abs=1)
    assert np.argmin(one) == pytest.approx(3 * p / 4, abs=1)


def test_raster_joins_hold_without_step():
    ts = 1e-4
    y = references.raster(ts, 10.0, 2.0, 10.0, 5.0, 0.2)
    assert np.max(np.abs(np.diff(y))) <= 2 * 2.0 * 10.0 * ts * (1 + 1e-9)


def test_sine_shape():
    ts, f, pp, off = 1e-4, 25.0, 3.0, 5.0
    y = references.sine(ts, f, pp, off, duration_s=0.2)
    assert len(y) == 2000
    k = np.arange(2000)
    np.testing.assert_allclose(y, off + 1.5 * np.sin(2 * np.pi * f * k * ts), atol=1e-12)
    assert y[0] == off and y[1] > off
    assert np.max(y) - np.min(y) == pytest.approx(pp, rel=1e-6)


def test_step_shape():
    y = references.step(1e-3, 2.5, offset_um=1.0, t_step_s=0.1, duration_s=0.5)
    assert len(y) == 500
    np.testing.assert_array_equal(y[:100], 1.0)
    np.testing.assert_array_equal(y[100:], 3.5)


@pytest.mark.parametrize("kwargs", [
    dict(freq_hz=0.0), dict(freq_hz=-1.0), dict(freq_hz=math.nan), dict(freq_hz=math.inf),
    dict(amplitude_um=-1.0), dict(amplitude_um=math.nan), dict(hold_s=-0.1), dict(hold_s=math.inf),
])
def test_raster_invalid_arguments(kwargs):
    base = dict(ts_s=1e-4, freq_hz=10.0, amplitude_um=2.0, offset_um=0.0, periods=1.0, hold_s=0.0)
    base.update(kwargs)
    with pytest.raises(ValueError):
        references.raster(**base)


@pytest.mark.parametrize("kwargs", [dict(freq_hz=0.0), dict(amplitude_um=-2.0), dict(duration_s=-1.0)])
def test_sine_invalid_arguments(kwargs):
    base = dict(ts_s=1e-4, freq_hz=10.0, amplitude_um=2.0, offset_um=0.0, duration_s=0.1)
    base.update(kwargs)
    with pytest.raises(ValueError):
        references.sine(**base)


# --------------------------------------------------------------------------------------------------------
# argument validation (gaps found while writing these tests, since fixed)


@pytest.mark.parametrize("fn", [
    lambda: references.raster(0.0, 10.0),
    lambda: references.sine(0.0, 10.0, 1.0),
    lambda: references.step(0.0, 1.0),
], ids=["raster", "sine", "step"])
def test_zero_sample_time_raises_value_error(fn):
    with pytest.raises(ValueError):
        fn()


def test_raster_negative_periods_raises():
    with pytest.raises(ValueError):
        references.raster(1e-4, 10.0, periods=-1.0)


def test_step_negative_time_is_rejected_or_clamped():
    try:
        y = references.step(1e-3, 1.0, t_step_s=-0.1, duration_s=1.0)
    except ValueError:
        return
    # if accepted, a step "before the start" can only mean: stepped from the first sample on
    np.testing.assert_array_equal(y, np.ones(1000))


def test_step_nan_amplitude_raises():
    with pytest.raises(ValueError):
        references.step(1e-4, math.nan)
