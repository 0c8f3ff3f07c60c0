"""Tracking metrics of the paper, Eqs. 21-22 (offline, numpy).

    k*  = argmin_k max_{t in window} |y_d(t - k ts) - y(t)|          (Eq. 21, bounded: 0 <= k <= k_max)
    MAX = max_{t in window} |y_d(t - k* ts) - y(t)|                   (Eq. 22; the paper omits the |.|)
    RMS = sqrt(mean_{t in window} (y_d(t - k* ts) - y(t))^2)          (Eq. 22; the paper omits the square)

The window is the last two periods of the scan (the paper's [0, 2T]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrackingMetrics:
    max_um: float
    rms_um: float
    k_star: int
    k_max: int
    at_bound: bool  # k* hit the search bound: the delay may be larger than searched

    def as_dict(self) -> dict:
        return {"max_um": self.max_um, "rms_um": self.rms_um, "k_star": self.k_star, "k_max": self.k_max,
                "k_star_at_bound": self.at_bound}


def delay_compensated(y_d: np.ndarray, y: np.ndarray, window: int, k_max: int) -> TrackingMetrics:
    """Eqs. 21-22 over the last ``window`` samples, searching delays 0..k_max samples."""
    y_d = np.asarray(y_d, float)
    y = np.asarray(y, float)
    n = len(y)
    if len(y_d) != n:
        raise ValueError("y_d and y must have the same length")
    if not (0 < window <= n):
        raise ValueError(f"window must be in (0, {n}], got {window}")
    k_max = int(min(k_max, n - window))
    if k_max < 0:
        raise ValueError("k_max must be >= 0")
    start = n - window
    yw = y[start:]
    best_k, best = 0, np.inf
    for k in range(k_max + 1):
        m = np.max(np.abs(y_d[start - k:n - k] - yw))
        if m < best:
            best, best_k = m, k
    e = y_d[start - best_k:n - best_k] - yw
    return TrackingMetrics(max_um=float(np.max(np.abs(e))), rms_um=float(np.sqrt(np.mean(e * e))),
                           k_star=best_k, k_max=k_max, at_bound=best_k == k_max and k_max > 0)


def scan_metrics(y_d: np.ndarray, y: np.ndarray, ts_s: float, freq_hz: float, periods: float = 2.0,
                 max_delay_s: float = 0.02) -> TrackingMetrics:
    """Eqs. 21-22 over the last ``periods`` periods, delay search bounded by ``max_delay_s`` and by a
    quarter period (a larger "delay" would be a phase flip, not a lag)."""
    p = 1.0 / freq_hz / ts_s
    window = int(round(periods * p))
    k_max = int(min(round(max_delay_s / ts_s), p // 4))
    return delay_compensated(y_d, y, window, k_max)
