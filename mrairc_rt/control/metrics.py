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


def _window(n_d: int, n: int, window: int, k_max: int) -> tuple[int, int]:
    """Eqs. 21-22's arguments checked: (the delay bound within the data, the window's first sample)."""
    if n_d != n:
        raise ValueError("y_d and y must have the same length")
    if not (0 < window <= n):
        raise ValueError(f"window must be in (0, {n}], got {window}")
    k_max = int(min(k_max, n - window))
    if k_max < 0:
        raise ValueError("k_max must be >= 0")
    return k_max, n - window


def delay_compensated(y_d: np.ndarray, y: np.ndarray, window: int, k_max: int) -> TrackingMetrics:
    """Eqs. 21-22 over the last ``window`` samples, searching delays 0..k_max samples."""
    y_d = np.asarray(y_d, float)
    y = np.asarray(y, float)
    n = len(y)
    k_max, start = _window(len(y_d), n, window, k_max)
    yw = y[start:]
    best_k, best = 0, np.inf
    for k in range(k_max + 1):
        m = np.max(np.abs(y_d[start - k:n - k] - yw))
        if m < best:
            best, best_k = m, k
    e = y_d[start - best_k:n - best_k] - yw
    return TrackingMetrics(max_um=float(np.max(np.abs(e))), rms_um=float(np.sqrt(np.mean(e * e))),
                           k_star=best_k, k_max=k_max, at_bound=best_k == k_max and k_max > 0)


def scan_window(ts_s: float, freq_hz: float, periods: float = 2.0, max_delay_s: float = 0.02) -> tuple[int, int]:
    """(window, k_max) of ``scan_metrics``: the last ``periods`` periods, the delay search bounded by
    ``max_delay_s`` and by a quarter period (a larger "delay" would be a phase flip, not a lag)."""
    p = 1.0 / freq_hz / ts_s
    return int(round(periods * p)), int(min(round(max_delay_s / ts_s), p // 4))


def scan_metrics(y_d: np.ndarray, y: np.ndarray, ts_s: float, freq_hz: float, periods: float = 2.0,
                 max_delay_s: float = 0.02) -> TrackingMetrics:
    """Eqs. 21-22 over the last ``periods`` periods, delay search bounded by ``max_delay_s`` and by a
    quarter period (a larger "delay" would be a phase flip, not a lag)."""
    window, k_max = scan_window(ts_s, freq_hz, periods, max_delay_s)
    return delay_compensated(y_d, y, window, k_max)


@dataclass(frozen=True)
class BatchMetrics:
    """Eqs. 21-22 of a batch of outputs against one reference: arrays (B,), and the common ``k_max``."""

    max_um: np.ndarray
    rms_um: np.ndarray
    k_star: np.ndarray
    k_max: int

    @property
    def at_bound(self) -> np.ndarray:
        return (self.k_star == self.k_max) & (self.k_max > 0)


def delay_compensated_batch(y_d: np.ndarray, y: np.ndarray, window: int, k_max: int,
                            stride: int | None = None, top: int = 128) -> BatchMetrics:
    """``delay_compensated`` for every row of ``y`` (B, n) against one ``y_d`` (n,), the delay search over all
    k at once. Exact, with the same k* (the first k of the smallest maximum). A maximum over any subset of
    the window is a lower bound of a delay's maximum: over every ``stride``-th sample it picks a good k0, whose
    full error gives an upper bound and the ``top`` samples where that error is largest (where the maxima of
    the neighbouring delays are too); the bound over those samples then rules out almost every delay, and the
    rest are evaluated in full, smallest bound first, until the bound exceeds the best maximum found.
    ``stride`` (default: about 128 samples of the window) and ``top`` only change the speed."""
    y_d = np.asarray(y_d, float)
    y = np.atleast_2d(np.asarray(y, float))
    nb, n = y.shape
    k_max, start = _window(len(y_d), n, window, k_max)
    yw = y[:, start:]
    # shifted[k] = y_d[start - k : n - k], k = 0..k_max
    shifted = np.lib.stride_tricks.sliding_window_view(y_d[start - k_max:], window)[::-1]
    stride = max(1, min(int(stride) if stride is not None else window // 128, window))
    top = max(1, min(int(top), window))
    sub_d = shifted[:, ::stride]
    kstar = np.empty(nb, int)
    best = np.empty(nb)
    for i in range(nb):
        w = yw[i]
        lb = np.max(np.abs(sub_d - w[::stride]), axis=1)
        k0 = int(np.argmin(lb))
        e0 = np.abs(shifted[k0] - w)
        bk, bv = k0, float(e0.max())
        sel = np.argpartition(e0, window - top)[window - top:]
        lb = np.maximum(lb, np.max(np.abs(shifted[:, sel] - w[sel]), axis=1))
        lb[k0] = bv
        for k in np.lexsort((np.arange(k_max + 1), lb)):  # by bound, then by k
            if lb[k] > bv:
                break
            if k == k0:
                continue
            m = float(np.max(np.abs(shifted[k] - w)))
            if m < bv or (m == bv and k < bk):
                bk, bv = int(k), m
        kstar[i], best[i] = bk, bv
    e = shifted[kstar] - yw
    rms = np.sqrt(np.mean(e * e, axis=1))
    return BatchMetrics(max_um=best, rms_um=rms, k_star=kstar, k_max=k_max)
