"""The scope's data path without Bokeh: min/max decimation checked against a plain loop over the buckets, carried
remainders, restarts, the load estimate per block, stats and events."""

from __future__ import annotations

import numpy as np
import pytest

from mrairc_rt.clients.scope_data import TRACES, MinMax, ScopeData, auto_factor, interval_miss_rate


def brute(t, v, f):
    """Two points per full bucket: (first t, first extreme), (last t, second extreme) -- by a loop."""
    xs, ys = [], []
    for i in range(len(t) // f):
        tb, vb = t[i * f:(i + 1) * f], list(v[i * f:(i + 1) * f])
        lo, hi = vb.index(min(vb)), vb.index(max(vb))
        a, b = (lo, hi) if lo <= hi else (hi, lo)
        xs += [tb[0], tb[-1]]
        ys += [vb[a], vb[b]]
    return np.array(xs), np.array(ys)


def cols(n, seed=0):
    rng = np.random.default_rng(seed)
    return {k: rng.normal(size=n) for k in TRACES}


@pytest.mark.parametrize("f", [2, 3, 7, 20])
def test_minmax_matches_a_loop_and_keeps_extremes(f):
    n = 1000
    t = np.arange(n) * 1e-4
    c = cols(n)
    out = MinMax(f).push(t, c)
    for k in TRACES:
        x, y = brute(t, c[k], f)
        np.testing.assert_array_equal(out["t"], x)
        np.testing.assert_array_equal(out[k], y)
        used = (n // f) * f
        assert out[k].max() == c[k][:used].max() and out[k].min() == c[k][:used].min()


def test_remainders_carry_over_between_pushes():
    n, f = 997, 20
    t = np.arange(n) * 1e-4
    c = cols(n, 1)
    whole = MinMax(f).push(t, c)
    m = MinMax(f)
    parts, i = [], 0
    for step in (1, 5, 100, 33, 300, 558):  # block sizes that do not line up with the buckets
        parts.append(m.push(t[i:i + step], {k: v[i:i + step] for k, v in c.items()}))
        i += step
    assert i == n
    for k in ("t",) + TRACES:
        np.testing.assert_array_equal(np.concatenate([p[k] for p in parts]), whole[k])


def test_factor_one_is_every_sample_and_bad_factors_are_refused():
    t = np.arange(5.0)
    c = {k: np.arange(5.0) * 2 for k in TRACES}
    out = MinMax(1).push(t, c)
    np.testing.assert_array_equal(out["y"], c["y"])
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError):
            MinMax(bad)


def test_auto_factor():
    # 10 kHz x 2 s = 20000 samples; 2000 points = 1000 buckets of 2 points: 20 samples per bucket
    assert auto_factor(10000.0, 2.0) == 20
    assert auto_factor(10000.0, 2.0, points=20000) == 2 and auto_factor(100.0, 1.0) == 1


def block(seq0, n, load_est=None, t0=None):
    t = (np.arange(n) + seq0) * 1e-4 if t0 is None else t0 + np.arange(n) * 1e-4
    b = {"seq0": seq0, "n": n, "t": t.tolist(), "load_est_g": load_est}
    for k in TRACES:
        b[k] = np.sin(t * 50).tolist()
    return b


def test_scopedata_streams_blocks_load_and_detects_a_restart():
    d = ScopeData(factor=20)
    for i in range(5):
        d.ingest("tel", block(i * 100, 100, load_est=250.0 + i))
    got = d.take()
    assert got["restart"] is False and len(got["trace"]["t"]) == 5 * 100 // 20 * 2
    np.testing.assert_array_equal(got["load"][1], [250.0, 251.0, 252.0, 253.0, 254.0])
    assert d.blocks == 5 and d.samples == 500 and d.points == 50
    assert d.take()["trace"] is None  # nothing new
    d.ingest("tel", block(0, 100))  # a new daemon starts over at seq 0
    got = d.take()
    assert got["restart"] is True and len(got["trace"]["t"]) == 10 and got["load"] is None


def test_gaps_are_not_restarts():
    d = ScopeData(factor=20)
    d.ingest("tel", block(0, 100))
    d.ingest("tel", block(500, 100))
    assert d.take()["restart"] is False


def test_stats_and_events():
    d = ScopeData(factor=20)
    d.ingest("stats", {"uptime_s": 3.0, "interval_ticks": 9900, "interval_missed": 100, "interval_stalls": 2,
                       "late_p99_us": 20.0})
    got = d.take()["stats"]
    assert got == [{"uptime_s": 3.0, "miss_pct": pytest.approx(1.0), "late_p99_us": 20.0, "stalls": 2.0}]
    assert interval_miss_rate({"interval_ticks": 0, "interval_missed": 0}) is None
    d.ingest("evt", {"event": "scan_finished", "scan_id": 4, "metrics": {"rms_um": 0.01}}, now=12.5)
    d.ingest("evt", {"event": "stopping", "reason": "signal"}, now=13.0)
    assert [e["event"] for _, e in d.events] == ["scan_finished", "stopping"] and d.events[0][0] == 12.5
    assert d.scan_results[4]["metrics"]["rms_um"] == 0.01
