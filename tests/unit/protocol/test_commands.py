"""Protocol validation and state rules, the latency histogram's percentile maths, and the daemon's
trajectory builder. No sockets, no daemon."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from mrairc_rt import protocol as proto
from mrairc_rt.protocol import Bounds, ProtocolError, check_state, decode_request, validate
from mrairc_rt.service.rt import Histogram


# ---- decoding -----------------------------------------------------------------------------------------------
def test_decode_ok():
    cmd, params = decode_request(proto.encode_request("set_load", load_g=1000))
    assert cmd == "set_load" and params == {"load_g": 1000}


@pytest.mark.parametrize("raw, msg", [
    (b"", "empty request"),
    (b"\xc1\xc1\xc1garbage", "not valid msgpack"),
    (b"\x93\x01\x02", "not valid msgpack"),  # truncated array
    (msgpack.packb([1, 2, 3]), "must be a msgpack map, got array"),
    (msgpack.packb("status"), "must be a msgpack map, got string"),
    (msgpack.packb({"x": 1}), "no 'cmd'"),
    (msgpack.packb({"cmd": 5}), "'cmd' must be a string"),
    (msgpack.packb({1: "status", "cmd": "status"}), "keys must be strings"),
    (msgpack.packb({"cmd": "status"}) + b"\x00", "not valid msgpack"),  # extra data
    (msgpack.packb({"cmd": "status", "pad": "x" * 5000}), "exceeds the limit"),
    (msgpack.packb({"cmd": "status", "a": list(range(100))}), "not valid msgpack"),  # container limit
])
def test_decode_errors(raw, msg):
    with pytest.raises(ProtocolError, match=msg):
        decode_request(raw)


# ---- validation -------------------------------------------------------------------------------------------------
B = Bounds()


def test_unknown_command():
    with pytest.raises(ProtocolError, match="unknown command 'fly'"):
        validate("fly", {}, B)


def test_unknown_parameter():
    with pytest.raises(ProtocolError, match="unknown parameter 'frq_hz'"):
        validate("start_scan", {"frq_hz": 10}, B)


def test_missing_required():
    with pytest.raises(ProtocolError, match="missing required parameter 'load_g'"):
        validate("set_load", {}, B)


@pytest.mark.parametrize("cmd, params, msg", [
    ("set_load", {"load_g": "heavy"}, "must be a number, got string"),
    ("set_load", {"load_g": True}, "must be a number, got bool"),
    ("set_load", {"load_g": None}, "must be a number, got nil"),
    ("set_load", {"load_g": [1]}, "must be a number, got array"),
    ("set_load", {"load_g": -1}, "out of range"),
    ("set_load", {"load_g": 1e9}, "out of range"),
    ("set_load", {"load_g": float("nan")}, "must be finite"),
    ("set_setpoint", {"y_um": float("inf")}, "must be finite"),
    ("set_setpoint", {"y_um": 150.0}, "outside the allowed range"),
    ("set_setpoint", {"y_um": -3.0}, "outside the allowed range"),
    ("set_setpoint", {"y_um": 5.0, "ramp_um_s": 0}, "out of range"),
    ("set_controller", {"controller": "pid"}, "not one of"),
    ("set_controller", {"controller": 1}, "must be a string"),
    ("adapt", {"mode": "faster"}, "not one of"),
    ("set_gains", {}, "at least one of"),
    ("set_gains", {"kd": 0}, "out of range"),
    ("set_gains", {"gamma_d": "big"}, "must be a number"),
    ("set_gains", {"gamma_d": 1e300}, "out of range"),
    ("start_scan", {"freq_hz": 0}, "out of range"),
    ("start_scan", {"freq_hz": 5000}, "too high"),
    ("start_scan", {"amplitude_um": -1}, "out of range"),
    ("start_scan", {"offset_um": 99.5, "amplitude_um": 2}, "outside the allowed range"),
    ("start_scan", {"periods": 0}, "out of range"),
    ("start_scan", {"periods": 1e5, "freq_hz": 1}, "more than the limit"),
    ("start_scan", {"hold_s": -0.1}, "out of range"),
    ("status", {"histograms": 1}, "must be true or false"),
    ("stop", {"now": True}, "unknown parameter"),
])
def test_validation_errors(cmd, params, msg):
    with pytest.raises(ProtocolError, match=msg):
        validate(cmd, params, B)


def test_start_scan_defaults_and_normalisation():
    p = validate("start_scan", {"freq_hz": 10, "periods": 5}, B)
    assert p == {"freq_hz": 10.0, "periods": 5.0, "amplitude_um": B.scan_amplitude_um,
                 "offset_um": B.scan_offset_um, "hold_s": B.scan_hold_s, "ramp_um_s": proto.DEFAULT_RAMP_UM_S}
    assert all(type(v) is float for v in p.values())


def test_set_load_only_with_the_capability():
    with pytest.raises(ProtocolError, match="settable_load"):
        validate("set_load", {"load_g": 10}, Bounds(driver="dspace", settable_load=False))
    assert validate("set_load", {"load_g": 10}, Bounds(driver="dspace")) == {"load_g": 10.0}
    assert validate("set_load", {"load_g": 10}, B) == {"load_g": 10.0}


def test_bounds_from_config():
    from mrairc_rt.config import load_config

    cfg = load_config(None, {"loop": {"y_fault_max_um": 50.0}})
    b = Bounds.from_config(cfg)
    assert b.y_min_um == 0.0 and b.y_max_um == 50.0 and b.ts_s == cfg.ts_s
    with pytest.raises(ProtocolError):
        validate("set_setpoint", {"y_um": 60}, b)


def test_every_command_has_a_spec_and_valid_minimal_call():
    minimal = {"set_controller": {"controller": "irc"}, "set_gains": {"kd": 1000.0}, "adapt": {"mode": "run"},
               "set_setpoint": {"y_um": 1.0}, "set_load": {"load_g": 0}}
    for cmd in proto.COMMANDS:
        validate(cmd, dict(minimal.get(cmd, {})), B)


# ---- state rules --------------------------------------------------------------------------------------------
def test_state_rules():
    check_state("start_scan", "run")
    with pytest.raises(ProtocolError, match="in fault .*reset_fault"):
        check_state("start_scan", "fault", fault_reason="y out of range")
    with pytest.raises(ProtocolError, match="in fault"):
        check_state("set_setpoint", "fault")
    check_state("reset_fault", "fault")
    check_state("status", "fault")
    with pytest.raises(ProtocolError, match="not in fault"):
        check_state("reset_fault", "run")
    with pytest.raises(ProtocolError, match="scan is running"):
        check_state("start_scan", "run", scan_active=True)
    check_state("set_load", "run", scan_active=True)  # live load change mid-scan is allowed
    with pytest.raises(ProtocolError, match="shutting down"):
        check_state("set_load", "stopping")
    check_state("status", "stopping")


def test_replies_roundtrip():
    r = proto.decode_message(proto.encode_reply(proto.error_reply("bad", "x")))
    assert r == {"ok": False, "error": "bad", "cmd": "x"}
    r = proto.decode_message(proto.encode_reply(proto.ok_reply("status", v=np.float64(1.5))))
    assert r["ok"] is True and r["v"] == 1.5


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


def test_join_map_items_is_one_map():
    fixed, n = proto.pack_map_items({"a": 1, "rt": [{"name": "x" * 40}] * 3})
    for k in (0, 5, 20, 70000):  # fixmap, map16 and map32 headers
        d = {f"k{i}": i for i in range(k)}
        out = proto.decode_message(proto.join_map_items(fixed, n, d))
        assert out == {"a": 1, "rt": [{"name": "x" * 40}] * 3, **d}


def test_status_options_are_bools():
    assert validate("status", {"fresh": True, "stall_log": False, "histograms": True}) == {
        "fresh": True, "stall_log": False, "histograms": True}
    for name in ("fresh", "stall_log"):
        with pytest.raises(ProtocolError, match="must be true or false"):
            validate("status", {name: 1})


# ---- the daemon's status path (no loop, no sockets) -------------------------------------------------------
@pytest.fixture(scope="module")
def idle_daemon():
    from mrairc_rt.config import load_config
    from mrairc_rt.service.daemon import Daemon

    d = Daemon(load_config(), "tcp://127.0.0.1:*", "tcp://127.0.0.1:*")

    class _Worker:
        alive = False

    d.worker = _Worker()
    return d


def _status(d, **p) -> dict:
    """A status reply as the daemon sends it: stepped to the end, decoded."""
    from mrairc_rt.service.daemon import _run

    g = d._cmd_status(p)
    r = _run(g)
    return proto.decode_message(r if isinstance(r, bytes) else proto.encode_reply(r))


def _steps(g) -> tuple[int, object]:
    n = 0
    while True:
        try:
            next(g)
        except StopIteration as e:
            return n, e.value
        n += 1


def test_status_answers_at_once_from_the_percentile_cache(idle_daemon):
    from mrairc_rt.service.daemon import _run

    d = idle_daemon
    d._cmd_reset_stats({})
    for v in range(1000, 101_000, 1000):  # 1..100 us
        d.late.add(v)
        d.compute.add(2 * v)
    # the cache was computed on empty histograms: those two are recomputed first, one step each, then the map
    # (one step) and its encoding
    n, raw = _steps(d._cmd_status({}))
    assert n == 3 and isinstance(raw, bytes)
    st = proto.decode_message(raw)
    assert st["ok"] and st["cmd"] == "status"
    assert st["law"] == "mmst" and "load_est_g" in st and st["controller"] == "mrairc"
    exact = d.late.summary_us()
    assert st["timing"]["late_p50_us"] == exact["p50"] and st["timing"]["late_max_us"] == 100.0
    # now the cache stands: two steps, and new samples show in counts/max at once, in percentiles after a refresh
    d.late.add(500_000)
    n, raw = _steps(d._cmd_status({}))
    t = proto.decode_message(raw)["timing"]
    assert n == 1 and t["late_max_us"] == 500.0 and t["late_p50_us"] == exact["p50"]
    for _ in range(len(d._hists)):  # what the loop does in spare time, one histogram per step
        d._refresh_pct_step()
    t = _status(d)["timing"]
    exact = d.late.summary_us()
    assert t["late_p50_us"] == exact["p50"] and t["late_p99_us"] == exact["p99"]
    assert t["compute_p99_us"] == d.compute.summary_us()["p99"]
    assert t["percentiles_age_ms"] >= 0
    full = _status(d, fresh=True)
    assert set(full) == set(st)  # the quick reply has every field of the full one
    # fresh / histograms: recomputed over a few ticks (a generator), same figures
    g = d._cmd_status({"fresh": True, "histograms": True})
    assert not isinstance(g, dict)
    st2 = _run(g)
    assert st2["timing"]["late_p50_us"] == exact["p50"]
    assert st2["histograms"]["late_ns"] == d.late.sparse()
    assert st2["law"] == "mmst" and st2["rt"] == st["rt"]
    proto.decode_message(proto.encode_reply(st2))  # encodable
    d._cmd_reset_stats({})
    assert _status(d)["timing"]["late_p50_us"] is None


def test_stall_log_is_a_ring_of_the_latest_episodes(idle_daemon):
    from mrairc_rt.service.daemon import STALL_LOG

    d = idle_daemon
    d._cmd_reset_stats({})
    assert _status(d, stall_log=True)["stall_log"]["episodes"] == []
    for k in range(STALL_LOG + 3):  # as the loop writes them
        j = d._stall_n & (STALL_LOG - 1)
        d._stall_a[j], d._stall_b[j] = 10 * k, 10 * k + 5
        d._stall_n += 1
    log = _status(d, stall_log=True)["stall_log"]
    assert log["dropped"] == 3 and len(log["episodes"]) == STALL_LOG
    assert log["episodes"][0] == [30, 35] and log["episodes"][-1] == [10 * (STALL_LOG + 2), 10 * (STALL_LOG + 2) + 5]
    d._cmd_reset_stats({})


def test_bench_rtt_stats_separates_requests_overlapping_stalls():
    from mrairc_rt.study.bench_loop import rtt_stats

    ms = 1_000_000
    stamps = [(i * 10 * ms, i * 10 * ms + ms // 2) for i in range(100)]  # 0.5 ms each
    stamps[50] = (500 * ms, 508 * ms)  # caught in a 6 ms freeze
    r = rtt_stats(stamps, [[501 * ms, 507 * ms]])
    assert r["commands_overlapping_stalls"] == 1 and r["stall_episodes"] == 1
    assert r["cmd_rtt_max_ms"] == pytest.approx(8.0) and r["cmd_rtt_max_ms_no_stall"] == pytest.approx(0.5)
    assert r["cmd_rtt_p50_ms"] == pytest.approx(0.5)
