"""study.bench_loop helpers (socket-free)."""

import pytest


def test_bench_rtt_stats_separates_requests_overlapping_stalls():
    from mrairc_rt.study.bench_loop import rtt_stats

    ms = 1_000_000
    stamps = [(i * 10 * ms, i * 10 * ms + ms // 2) for i in range(100)]  # 0.5 ms each
    stamps[50] = (500 * ms, 508 * ms)  # caught in a 6 ms freeze
    r = rtt_stats(stamps, [[501 * ms, 507 * ms]])
    assert r["commands_overlapping_stalls"] == 1 and r["stall_episodes"] == 1
    assert r["cmd_rtt_max_ms"] == pytest.approx(8.0) and r["cmd_rtt_max_ms_no_stall"] == pytest.approx(0.5)
    assert r["cmd_rtt_p50_ms"] == pytest.approx(0.5)
