"""Faster-than-real-time simulation: exactly the daemon's cycle ``hal.read() -> controller.update() ->
hal.write()``, with the SIL stage in lockstep and the same controller objects, just without waiting for
the clock. Offline driver code; what it calls per sample is the RT path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hal.sil import SilStage
from mrairc_rt.controllers import Irc, Mrairc
from mrairc_rt.metrics import TrackingMetrics, scan_metrics


@dataclass
class RunLog:
    ts_s: float
    y_d: np.ndarray
    y: np.ndarray
    u: np.ndarray
    kd: np.ndarray
    kt: np.ndarray
    eps1: np.ndarray
    eps2: np.ndarray
    stable: bool
    diverged_at_s: float | None = None
    extra: dict = field(default_factory=dict)

    @property
    def t_s(self) -> np.ndarray:
        return np.arange(len(self.y)) * self.ts_s


def run(ctrl: Irc, hal: SilStage, y_d: np.ndarray, *, events: dict[int, float] | None = None,
        diverge_um: float = 20.0) -> RunLog:
    """Run ``ctrl`` against the active ``hal`` along ``y_d`` (one sample each).

    ``events`` maps a sample index to a new load in grams (live ``set_load``). The run stops early and is
    flagged unstable when |y - y_d| exceeds ``diverge_um`` or a gain/drive becomes non-finite.
    """
    events = events or {}
    yd = y_d.tolist()
    n = len(yd)
    ys = [0.0] * n
    us = [0.0] * n
    kds = [0.0] * n
    kts = [0.0] * n
    e1s = [0.0] * n
    e2s = [0.0] * n
    read, write, update = hal.read, hal.write, ctrl.update
    stable, k_div = True, None
    ev_at = sorted(events)
    next_ev = ev_at.pop(0) if ev_at else -1
    for k in range(n):
        if k == next_ev:
            hal.set_load(events[k])
            next_ev = ev_at.pop(0) if ev_at else -1
        y = read()
        r = yd[k]
        u = update(y, r)
        write(u)
        ys[k] = y
        us[k] = u
        kds[k] = ctrl.kd
        kts[k] = ctrl.kt
        e1s[k] = ctrl.eps1
        e2s[k] = ctrl.eps2
        if not (abs(y - r) < diverge_um) or not math.isfinite(ctrl.kd + ctrl.kt):
            stable, k_div = False, k
            break
    m = n if k_div is None else k_div + 1
    a = np.array
    return RunLog(ts_s=hal.ts_s, y_d=np.asarray(y_d[:m], float), y=a(ys[:m]), u=a(us[:m]), kd=a(kds[:m]),
                  kt=a(kts[:m]), eps1=a(e1s[:m]), eps2=a(e2s[:m]), stable=stable,
                  diverged_at_s=None if k_div is None else k_div * hal.ts_s)


def summarize(log: RunLog, freq_hz: float, periods_metric: float = 2.0,
              max_delay_s: float = 0.02) -> dict:
    out: dict = {"stable": log.stable}
    if log.stable:
        m: TrackingMetrics = scan_metrics(log.y_d, log.y, log.ts_s, freq_hz, periods_metric, max_delay_s)
        out.update(m.as_dict())
    else:
        out.update({"max_um": math.inf, "rms_um": math.inf, "k_star": None, "diverged_at_s": log.diverged_at_s})
    out.update({"kd_final": float(log.kd[-1]), "kt_final": float(log.kt[-1]),
                "kd_min": float(np.min(log.kd)), "kd_max": float(np.max(log.kd)),
                "kt_min": float(np.min(log.kt)), "kt_max": float(np.max(log.kt))})
    if not all(math.isfinite(out[k]) for k in ("kd_final", "kt_final")):
        out["stable"] = False
    return out


__all__ = ["RunLog", "run", "summarize", "Mrairc", "Irc"]
