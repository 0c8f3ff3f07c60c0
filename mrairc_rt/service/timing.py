"""Loop timing statistics: per-tick histograms, counters, the percentile cache, the stall-episode ring.

Per tick the loop records the wake-up lateness and the compute time (``record_tick``, RT path: integer bins in
preallocated ``array('q')``, no allocation); an overrun (``record_overrun``) counts the skipped deadlines, and
beyond ``STALL_NS`` it is a stall episode, kept as [start, end] in CLOCK_MONOTONIC ns in a ring of the last
``STALL_LOG`` (``status {"stall_log": true}``), so that a client can separate the machine's freezes from its
own measurements.

The percentiles cost ~15 us per histogram, so they are kept in a cache that spare time refreshes one histogram
per step (``refresh_step``), each at least every ``PCT_REFRESH_NS``; ``status`` and the ``stats`` topic answer
at once from the cache (``timing_now``), or exactly over a few steps (``timing_gen``).
"""

from __future__ import annotations

import time
from array import array

from mrairc_rt.service.rt import Histogram

STALL_NS = 1_000_000  # an overrun beyond this is a stall episode
HIST_MAX_US = 10000.0  # histogram range; beyond it: overflow bin + exact max
HIST_FINE_US = 1000.0  # 1 us bins below this, 10 us bins above (1900 bins: percentiles stay cheap)
PCT_REFRESH_NS = 20_000_000  # each histogram's cached percentiles are at most about this old
STALL_LOG = 256  # stall episodes kept (ring; a power of two)

#: timing keys of each histogram's (p50, p99, p99.9); None = not reported
_PCT_KEYS = {"late": ("late_p50_us", "late_p99_us", "late_p999_us"),
             "compute": ("compute_p50_us", "compute_p99_us", "compute_p999_us"),
             "work": (None, "spare_work_p99_us", "spare_work_p999_us"),
             "flush": ("tel_flush_p50_us", "tel_flush_p99_us", None),
             "cmd": ("cmd_step_p50_us", "cmd_step_p99_us", None)}


def run_steps(gen):
    """Run a step generator to completion (outside the loop) and return its value."""
    try:
        while True:
            next(gen)
    except StopIteration as e:
        return e.value


class TimingStats:
    def __init__(self, clock=time.perf_counter_ns) -> None:
        self.clock = clock

        def hist() -> Histogram:
            return Histogram(HIST_MAX_US, fine_max_us=HIST_FINE_US)

        self.late = hist()  # wake-up lateness per tick
        self.compute = hist()  # the cycle (read -> update -> write -> telemetry row), per tick
        self.work = hist()  # spare-time work per tick
        self.flush = hist()  # pack + send of one telemetry block
        self.cmd = hist()  # one command step
        #: name -> histogram, in the order the percentile cache refreshes them
        self.hists = (("late", self.late), ("compute", self.compute), ("work", self.work), ("flush", self.flush),
                      ("cmd", self.cmd))
        self._pct: dict[str, tuple] = {}  # name -> (p50, p99, p999) in us (None when empty)
        self._pct_fields: dict[str, float | None] = {}
        self._pct_ns: dict[str, int] = {}
        self._pct_i = 0
        self.pct_next_ns = 0
        self.static = {"stall_threshold_ms": STALL_NS / 1e6, "histogram_bin_us": self.late.bin_ns / 1000.0,
                       "histogram_max_us": self.late.edge_ns(self.late.nbins) / 1000.0}
        self.stall_a = array("q", bytes(8 * STALL_LOG))
        self.stall_b = array("q", bytes(8 * STALL_LOG))
        self.reset()

    def reset(self) -> None:
        for _name, h in self.hists:
            h.reset()
        self.ticks = 0
        self.missed = 0
        self.stalls = 0
        self.longest_stall_ns = 0
        self.overruns = 0
        self.overruns_after_cmd = 0
        self.missed_after_cmd = 0
        self.cmd_ticks = 0
        self.stall_n = 0
        self._interval = (0, 0, 0)
        now = self.clock()
        self.since_ns = now
        for name, _h in self.hists:  # the histograms are empty: so are their percentiles (exact)
            self._set_pct(name, (None, None, None), now)

    # ---- per tick (RT path) -------------------------------------------------------------------------------------
    def record_tick(self, late: int, comp: int) -> None:
        """RT path. One tick's lateness and compute time, ns."""
        lh, ch = self.late, self.compute
        bin_ns, fine, coarse, off, nb = lh.bin_ns, lh.fine_ns, lh.coarse_ns, lh.coarse_off, lh.nbins
        i = late // bin_ns if late < fine else off + late // coarse
        lh.bins[i if i < nb else nb] += 1
        i = comp // bin_ns if comp < fine else off + comp // coarse
        ch.bins[i if i < nb else nb] += 1
        lh.sum_ns += late
        ch.sum_ns += comp
        lh.count += 1
        ch.count += 1
        if late > lh.max_ns:
            lh.max_ns = late
        if comp > ch.max_ns:
            ch.max_ns = comp
        self.ticks += 1

    def record_overrun(self, kmiss: int, over: int, t_prev: int, t_end: int, after_cmd: bool) -> None:
        """RT path. The tick ended ``over`` ns past its deadline and ``kmiss`` deadlines were skipped."""
        self.missed += kmiss
        self.overruns += 1
        if after_cmd:
            self.overruns_after_cmd += 1
            self.missed_after_cmd += kmiss
        if over > STALL_NS:
            self.stalls += 1
            if over > self.longest_stall_ns:
                self.longest_stall_ns = over
            j = self.stall_n & (STALL_LOG - 1)
            self.stall_a[j] = t_prev
            self.stall_b[j] = t_end
            self.stall_n += 1

    def record_work(self, w: int) -> None:
        """RT path. Spare-time work of one tick, ns (no sum kept)."""
        h = self.work
        i = w // h.bin_ns if w < h.fine_ns else h.coarse_off + w // h.coarse_ns
        h.bins[i if i < h.nbins else h.nbins] += 1
        h.count += 1
        if w > h.max_ns:
            h.max_ns = w

    # ---- the percentile cache (spare time) --------------------------------------------------------------------
    def refresh_step(self) -> None:
        """Recompute the percentiles of the next histogram in turn (one numpy cumsum + search, ~15 us)."""
        i = self._pct_i
        name, h = self.hists[i]
        self._pct_i = (i + 1) % len(self.hists)
        self.refresh(name, h)

    def refresh(self, name: str, h: Histogram) -> None:
        ps = h.percentiles_ns((50, 99, 99.9)) if h.count else (None, None, None)
        self._set_pct(name, tuple(None if v is None else round(v / 1000.0, 3) for v in ps), self.clock())

    def _set_pct(self, name: str, values: tuple, now: int) -> None:
        self._pct[name] = values
        self._pct_ns[name] = now
        for k, v in zip(_PCT_KEYS[name], values):
            if k is not None:
                self._pct_fields[k] = v

    def stale(self, now: int):
        """The histograms whose cache cannot stand for them (computed while empty, or refreshing starved)."""
        return [(name, h) for name, h in self.hists
                if (self._pct[name][0] is None and h.count) or now - self._pct_ns[name] > 4 * PCT_REFRESH_NS]

    def timing_gen(self):
        """Exact timing figures: every histogram re-summarised now, one per step."""
        for name, h in self.hists:
            self.refresh(name, h)
            yield
        return self.timing_now()

    def timing_now(self) -> dict:
        """Live counters, max, mean and counts; percentiles from the cache (``percentiles_age_ms``: the age of
        the oldest)."""
        now = self.clock()
        late, comp = self.late, self.compute
        n_l, n_c = late.count, comp.count
        d = {"ticks": self.ticks, "missed": self.missed, "miss_rate": self.missed / max(1, self.ticks + self.missed),
             "overruns": self.overruns, "stalls": self.stalls, "overruns_after_cmd": self.overruns_after_cmd,
             "missed_after_cmd": self.missed_after_cmd, "cmd_ticks": self.cmd_ticks,
             "longest_stall_ms": round(self.longest_stall_ns * 1e-6, 3),
             "late_max_us": round(late.max_ns * 1e-3, 3) if n_l else None,
             "late_mean_us": round(late.sum_ns / n_l * 1e-3, 3) if n_l else None, "late_overflow": late.overflow,
             "compute_max_us": round(comp.max_ns * 1e-3, 3) if n_c else None,
             "compute_mean_us": round(comp.sum_ns / n_c * 1e-3, 3) if n_c else None}
        d.update(self._pct_fields)
        for key, h in (("spare_work_max_us", self.work), ("tel_flush_max_us", self.flush),
                       ("cmd_step_max_us", self.cmd)):
            d[key] = round(h.max_ns * 1e-3, 3) if h.count else None
        d["percentiles_age_ms"] = round((now - min(self._pct_ns.values())) * 1e-6, 3)
        d.update(self.static)
        d["since_s"] = round((now - self.since_ns) * 1e-9, 3)
        return d

    def interval(self) -> dict:
        """Ticks, missed periods and stalls since the previous call (the stats topic)."""
        t0, m0, s0 = self._interval
        self._interval = (self.ticks, self.missed, self.stalls)
        return {"interval_ticks": self.ticks - t0, "interval_missed": self.missed - m0,
                "interval_stalls": self.stalls - s0}

    def stall_log(self) -> dict:
        """The most recent stall episodes (at most STALL_LOG) since the last reset, oldest first."""
        n = self.stall_n
        k = min(n, STALL_LOG)
        m = STALL_LOG - 1
        eps = [[self.stall_a[j & m], self.stall_b[j & m]] for j in range(n - k, n)]
        return {"clock": "CLOCK_MONOTONIC ns", "episodes": eps, "dropped": n - k}

    def histograms(self) -> dict:
        return {"late_ns": self.late.sparse(), "bin_ns": self.late.bin_ns, "compute_ns": self.compute.sparse()}
