"""What ``mrairc-rt scope`` shows, without Bokeh: the telemetry decimated for a browser, the load estimate per block,
the loop's timing from the ``stats`` topic, the events. Fed message by message (``ScopeData.ingest``), read in
batches (``take``); numpy only, no sockets, so it is unit-tested on its own.

Decimation (``MinMax``): every ``factor`` consecutive samples become two points per trace, the bucket's minimum and
maximum in the order they occurred, placed at the bucket's first and last sample times. Peaks, a fault's spike and
the raster's corners survive (a stride would alias or drop them); 10 kHz with factor 20 is 1000 points per second
per trace.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

#: the per-sample columns the scope draws (docs/protocol.md, "tel")
TRACES = ("y_d", "y", "e2", "u", "kd", "kt")


def auto_factor(rate_hz: float, window_s: float, points: int = 2000) -> int:
    """Samples per min/max bucket so that ``window_s`` of telemetry is about ``points`` points per trace."""
    return max(1, int(math.ceil(rate_hz * window_s * 2.0 / points)))


class MinMax:
    """Min/max decimation of a multi-column stream into buckets of ``factor`` samples (``factor`` 1: unchanged)."""

    def __init__(self, factor: int, columns: tuple[str, ...] = TRACES) -> None:
        if int(factor) != factor or factor < 1:
            raise ValueError(f"decimation factor must be an integer >= 1, got {factor!r}")
        self.factor = int(factor)
        self.columns = tuple(columns)
        self._t = np.zeros(0)
        self._c = {k: np.zeros(0) for k in self.columns}

    @property
    def points_per_bucket(self) -> int:
        return 1 if self.factor == 1 else 2

    def reset(self) -> None:
        self._t = np.zeros(0)
        self._c = {k: np.zeros(0) for k in self.columns}

    def push(self, t, cols: dict) -> dict[str, np.ndarray]:
        """Add samples; returns the points of the buckets completed (``t`` and each column; possibly empty). A
        bucket's remainder waits for the next push."""
        t = np.concatenate((self._t, np.asarray(t, dtype=float)))
        c = {k: np.concatenate((self._c[k], np.asarray(cols[k], dtype=float))) for k in self.columns}
        f = self.factor
        nb = len(t) // f
        used = nb * f
        self._t = t[used:]
        self._c = {k: v[used:] for k, v in c.items()}
        if f == 1:
            return {"t": t[:used], **{k: v[:used] for k, v in c.items()}}
        out = {"t": np.empty(2 * nb)}
        tb = t[:used].reshape(nb, f)
        out["t"][0::2] = tb[:, 0]
        out["t"][1::2] = tb[:, -1]
        rows = np.arange(nb)
        for k, v in c.items():
            a = v[:used].reshape(nb, f)
            imin, imax = np.argmin(a, axis=1), np.argmax(a, axis=1)
            vmin, vmax = a[rows, imin], a[rows, imax]
            first = imin <= imax
            o = np.empty(2 * nb)
            o[0::2] = np.where(first, vmin, vmax)
            o[1::2] = np.where(first, vmax, vmin)
            out[k] = o
        return out


def interval_miss_rate(stats: dict) -> float | None:
    """Missed periods / (ticks + missed) over one ``stats`` interval."""
    it, im = stats.get("interval_ticks"), stats.get("interval_missed")
    if it is None or im is None or it + im <= 0:
        return None
    return im / (it + im)


class ScopeData:
    """The scope's state, fed by ``ingest(topic, message)``. ``take()`` returns what arrived since the last take:
    decimated trace points, load-estimate points, stats points, and whether the stream restarted (the daemon did:
    its sequence numbers went back) so that the plots start over."""

    def __init__(self, factor: int, events: int = 30, stats_points: int = 300) -> None:
        self.dec = MinMax(factor)
        self._new: list[dict] = []
        self._load: list[tuple[float, float]] = []
        self._stats_new: list[dict] = []
        self.events: deque = deque(maxlen=events)  # (received unix s, event map), newest last
        self.stats_points = stats_points
        self.last_stats: dict | None = None
        self.last_t: float | None = None
        self.last_block: dict | None = None
        self.blocks = 0
        self.samples = 0
        self.points = 0  # trace points produced (per trace)
        self.restarted = False
        self._next_seq: int | None = None
        self.scan_results: dict[int, dict] = {}  # scan_id -> scan_finished / scan_aborted event

    def ingest(self, topic: str, msg: dict, now: float = 0.0) -> None:
        if topic == "tel":
            self._tel(msg)
        elif topic == "evt":
            self.events.append((now, msg))
            if msg.get("event") in ("scan_finished", "scan_aborted") and msg.get("scan_id") is not None:
                self.scan_results[int(msg["scan_id"])] = msg
        elif topic == "stats":
            self.last_stats = msg
            self._stats_new.append({"uptime_s": float(msg.get("uptime_s") or 0.0),
                                    "miss_pct": 100.0 * (interval_miss_rate(msg) or 0.0),
                                    "late_p99_us": _f(msg.get("late_p99_us")),
                                    "stalls": float(msg.get("interval_stalls") or 0)})

    def _tel(self, b: dict) -> None:
        seq0, n = int(b["seq0"]), int(b["n"])
        if self._next_seq is not None and seq0 < self._next_seq:  # the sequence went back: a new daemon
            self.dec.reset()
            self._new.clear()
            self._load.clear()
            self.restarted = True
        self._next_seq = seq0 + n
        self.blocks += 1
        self.samples += n
        self.last_block = b
        if n == 0:
            return
        t = b["t"]
        self.last_t = float(t[-1])
        pts = self.dec.push(t, {k: b[k] for k in self.dec.columns})
        if len(pts["t"]):
            self._new.append(pts)
            self.points += len(pts["t"])
        if b.get("load_est_g") is not None:
            self._load.append((self.last_t, float(b["load_est_g"])))

    def take(self) -> dict:
        """``{"restart": bool, "trace": {col: array} | None, "load": (t, g) arrays | None, "stats": [..]}``."""
        out = {"restart": self.restarted, "trace": None, "load": None, "stats": self._stats_new}
        if self._new:
            out["trace"] = {k: np.concatenate([p[k] for p in self._new]) for k in self._new[0]}
        if self._load:
            a = np.asarray(self._load)
            out["load"] = (a[:, 0], a[:, 1])
        self._new, self._load, self._stats_new, self.restarted = [], [], [], False
        return out


def _f(x):
    return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else float("nan")
