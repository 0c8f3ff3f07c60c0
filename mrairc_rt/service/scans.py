"""What happens when a trajectory ends (spare time): a move just ends; a scan's last telemetry block is flushed,
its record completed (controller, gains and load at the end), its metric samples handed to the metrics
worker, and its ``scan_finished`` event queued when the worker's (validated) result comes back — or computed
inline when the worker is unavailable. Every finished scan gets its event: a failed metric computation or a
bad reply marks the metrics failed (``metrics_error``)."""

from __future__ import annotations

import time

from mrairc_rt.service import metrics_helper

PENDING_TIMEOUT_S = 3.0
WORKER_TIMEOUT_S = 30.0  # a submitted job without a reply for this long: computed inline


class ScanResults:
    def __init__(self, cycle, worker, publisher, flush, true_load, missed=lambda: 0, saturated=lambda: 0,
                 clock=time.monotonic) -> None:
        self.cycle = cycle
        self.missed = missed  # missed periods so far (timing)
        self.saturated = saturated  # saturated ticks so far (SaturationMonitor.samples)
        self.worker = worker
        self.pub = publisher
        self.flush = flush  # flushes the partial telemetry block (SpareTime.flush)
        self.true_load = true_load
        self.clock = clock
        self.jobs: dict[int, dict] = {}  # scan id -> finished scan record awaiting metrics
        self._sent: dict[int, tuple] = {}  # scan id -> (submit time, meta, yd, y) (kept for the inline fallback)
        self._pending: tuple | None = None  # a job the worker could not take yet
        self._pending_since = 0.0

    def trajectory_ended(self) -> None:
        cy = self.cycle
        c = cy.ctrl
        got = cy.player.finish(cy.seq, {"controller_end": c.name, "kd_end": c.kd, "kt_end": c.kt,
                                        "load_g": self.true_load(), "missed_total": self.missed()})
        if got is None:
            return
        sc, yd, y = got
        sc["saturated_samples"] = self.saturated() - sc.pop("saturated_at_start", 0)
        if cy.rows.n:
            self.flush()
        p = sc["params"]
        meta = {"scan_id": sc["scan_id"], "ts_s": sc["ts_s"], "freq_hz": p["freq_hz"],
                "periods": min(2.0, p["periods"])}
        self.jobs[sc["scan_id"]] = sc
        if self.worker.submit(meta, yd, y):
            self._sent[sc["scan_id"]] = (self.clock(), meta, yd, y)
        else:
            self._pending = (meta, yd, y)
            self._pending_since = self.clock()

    def poll(self) -> None:
        if self._pending is not None:
            meta, yd, y = self._pending
            if self.worker.submit(meta, yd, y):
                self._pending = None
                self._sent[meta["scan_id"]] = (self.clock(), meta, yd, y)
            elif not self.worker.alive or self.clock() - self._pending_since > PENDING_TIMEOUT_S:
                self._pending = None
                self.result(metrics_helper.compute(meta, yd, y), inline=True)
        if not self.jobs:
            return
        now = self.clock()
        for sid, (t, meta, yd, y) in list(self._sent.items()):  # a worker that died or hangs: inline
            if not self.worker.alive or now - t > WORKER_TIMEOUT_S:
                self.result(metrics_helper.compute(meta, yd, y), inline=True)

    def on_reply(self, d: dict) -> None:
        """A metrics reply from the helper (``job`` metrics, or undecodable): validated; a bad one marks the
        metrics of the scan it must be for failed (the only one waiting), else it is dropped."""
        try:
            self.result(metrics_helper.validate_reply(d, set(self._sent)), inline=False)
        except ValueError as e:
            self.worker.bad_replies += 1
            if len(self._sent) == 1:
                self.result({"scan_id": next(iter(self._sent)), "error": f"bad reply from the metrics worker: {e}"},
                            inline=False)

    def result(self, res: dict, inline: bool) -> None:
        sid = res.get("scan_id")
        self._sent.pop(sid, None)
        sc = self.jobs.pop(sid, None)
        if sc is None:
            return
        sc["state"] = "finished"
        sc["metrics"] = res.get("metrics")
        if "error" in res:
            sc["metrics_error"] = res["error"]
        sc["metrics_inline"] = inline
        self.pub.queue_event({"event": "scan_finished", **sc})
