"""service.timing: the per-tick recording equals Histogram.add; the stall ring keeps the latest episodes."""

from __future__ import annotations

import random

from mrairc_rt.service.rt import Histogram
from mrairc_rt.service.timing import HIST_FINE_US, HIST_MAX_US, STALL_LOG, STALL_NS, TimingStats


def test_record_tick_equals_histogram_add():
    t = TimingStats()
    ref_l, ref_c = Histogram(HIST_MAX_US, fine_max_us=HIST_FINE_US), Histogram(HIST_MAX_US, fine_max_us=HIST_FINE_US)
    rng = random.Random(1)
    for _ in range(5000):
        late, comp = int(rng.expovariate(1e-4)), int(rng.expovariate(2e-5))
        t.record_tick(late, comp)
        ref_l.add(late)
        ref_c.add(comp)
    for mine, ref in ((t.late, ref_l), (t.compute, ref_c)):
        assert list(mine.bins) == list(ref.bins) and mine.count == ref.count
        assert mine.max_ns == ref.max_ns and mine.sum_ns == ref.sum_ns
    assert t.ticks == 5000


def test_overruns_and_the_stall_ring():
    t = TimingStats()
    t.record_overrun(1, STALL_NS // 2, 0, 10, after_cmd=True)
    assert (t.missed, t.overruns, t.stalls, t.overruns_after_cmd) == (1, 1, 0, 1)
    assert t.stall_log()["episodes"] == []
    for k in range(STALL_LOG + 3):
        t.record_overrun(2, STALL_NS + 1 + k, 10 * k, 10 * k + 5, after_cmd=False)
    log = t.stall_log()
    assert log["dropped"] == 3 and len(log["episodes"]) == STALL_LOG
    assert log["episodes"][0] == [30, 35] and log["episodes"][-1] == [10 * (STALL_LOG + 2), 10 * (STALL_LOG + 2) + 5]
    assert t.longest_stall_ns == STALL_NS + STALL_LOG + 3 and t.missed == 1 + 2 * (STALL_LOG + 3)
    t.reset()
    assert t.stall_log()["episodes"] == [] and t.missed == 0
