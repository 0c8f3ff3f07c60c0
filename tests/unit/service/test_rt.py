"""service.rt.Histogram: percentiles against numpy on the same samples."""

import numpy as np
import pytest

from mrairc_rt.service.rt import Histogram


# ---- histogram percentiles ------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_histogram_percentiles_match_numpy_on_integer_us(seed):
    rng = np.random.default_rng(seed)
    samples_us = np.concatenate([rng.integers(0, 30, 5000), rng.integers(30, 2000, 50)])
    h = Histogram(max_us=10000)
    for s in samples_us:
        h.add(int(s) * 1000)
    for q in (0, 1, 25, 50, 90, 99, 99.9, 100):
        assert h.percentile_ns(q) / 1000 == pytest.approx(np.percentile(samples_us, q), abs=1e-9), q
    assert h.max_ns == samples_us.max() * 1000
    assert h.count == len(samples_us)


def test_histogram_percentiles_within_one_bin_on_real_samples():
    rng = np.random.default_rng(7)
    ns = rng.exponential(8000, 20000).astype(np.int64)  # ~8 us mean, long tail
    h = Histogram(max_us=100)
    for v in ns:
        h.add(int(v))
    for q in (50, 90, 99, 99.9):
        ref = np.percentile(ns, q)
        got = h.percentile_ns(q)
        if ref < 100_000:
            assert ref - 1000 <= got <= ref + 1e-6, (q, got, ref)
    # percentiles landing in the overflow bin report the exact maximum
    big = Histogram(max_us=10)
    for v in (1000, 2000, 50_000, 90_000):
        big.add(v)
    assert big.overflow == 2
    assert big.percentile_ns(100) == 90_000
    assert big.order_stat_ns(2) == 90_000  # overflowed order statistic: the max (an upper bound)


def test_two_range_histogram_matches_numpy():
    rng = np.random.default_rng(3)
    fine = rng.integers(0, 1000, 3000)  # 1 us bins: exact
    coarse = rng.integers(1000, 9990, 300) // 10 * 10  # 10 us bins, samples on bin edges: exact too
    samples_us = np.concatenate([fine, coarse, [25_000]])  # and one overflow
    h = Histogram(max_us=10000, fine_max_us=1000, coarse_bin_us=10)
    assert h.nbins == 1000 + 900
    for s_ in samples_us:
        h.add(int(s_) * 1000)
    assert h.overflow == 1 and h.index(999_999) == 999 and h.index(1_000_000) == 1000
    assert h.index(9_999_999) == 1899 and h.index(10_000_000) == 1900
    assert h.edge_ns(1000) == 1_000_000 and h.edge_ns(1899) == 9_990_000
    for q in (10, 50, 90, 95, 99, 99.9, 100):
        assert h.percentile_ns(q) / 1000 == pytest.approx(np.percentile(samples_us, q), abs=1e-9), q
    # off-edge samples in the coarse range: at most one coarse bin (10 us) low
    h2 = Histogram(max_us=10000, fine_max_us=1000, coarse_bin_us=10)
    vals = rng.integers(1_000_000, 9_000_000, 500)
    for v in vals:
        h2.add(int(v))
    for q in (50, 99):
        ref = np.percentile(vals, q)
        assert ref - 10_000 <= h2.percentile_ns(q) <= ref + 1e-6


def test_histogram_summary_and_reset():
    h = Histogram(max_us=50)
    assert h.percentile_ns(50) is None
    for v in (1000, 2000, 3000):
        h.add(v)
    s = h.summary_us()
    assert s["p50"] == 2.0 and s["max"] == 3.0 and s["count"] == 3 and s["mean"] == 2.0
    assert h.sparse() == {1000: 1, 2000: 1, 3000: 1}
    h.reset()
    assert h.count == 0 and h.max_ns == 0 and sum(h.bins) == 0


def test_histogram_sparse_matches_the_bins_fine_coarse_and_overflow():
    h = Histogram(max_us=10000, fine_max_us=1000, coarse_bin_us=10)
    for ns in (0, 999, 1000, 1000, 999_999, 1_000_000, 1_009_999, 5_555_555, 10_000_000, 50_000_000):
        h.add(ns)
    ref = {}
    for i, c in enumerate(h.bins):
        if c:
            ref[h.edge_ns(i)] = ref.get(h.edge_ns(i), 0) + c
    assert h.sparse() == ref
    assert ref[0] == 2 and ref[1000] == 2 and ref[1_000_000] == 2 and ref[h.edge_ns(h.nbins)] == 2
    assert all(type(k) is int and type(v) is int for k, v in h.sparse().items())  # msgpack-able
