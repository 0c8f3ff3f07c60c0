"""The set of fixed gains (kd, kt) for which the implemented discrete IRC loop is stable on EVERY plant of
an envelope (offline; the RT path only interpolates the resulting table).

Eq. 7 is the light-damping (xi -> 0), continuous-time, delay-free special case of Routh-Hurwitz on the
closed-loop polynomial. Here the same question is answered exactly for the loop as implemented (ZOH plant,
one-sample compute delay, backward-Euler integrators): for each kd of a log grid, the largest kt with all
closed-loop poles inside |z| < 1 - pole_margin, by bisection, minimised over the envelope's plants.
The adaptive law then projects (kd, kt) onto ``kt <= margin * kt_max(kd)``, ``kd <= kd_limit``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mrairc_rt.plant.models import SecondOrderModel
from mrairc_rt.control.discrete import is_stable


@dataclass(frozen=True)
class SafeSet:
    kd_grid: tuple[float, ...]
    kt_max: tuple[float, ...]  # already scaled by the margin
    kd_min: float
    kd_max: float

    def kt_limit(self, kd: float) -> float:
        """Piecewise-linear kt bound at ``kd`` (RT path: pure Python)."""
        g = self.kd_grid
        if kd <= g[0]:
            return self.kt_max[0]
        if kd >= g[-1]:
            return self.kt_max[-1]
        lo, hi = 0, len(g) - 1
        while hi - lo > 1:
            mid = (lo + hi) >> 1
            if g[mid] <= kd:
                lo = mid
            else:
                hi = mid
        w = (kd - g[lo]) / (g[hi] - g[lo])
        # linear in kt between grid points; the true boundary is convex-ish and decreasing, and each grid
        # value is itself scaled by the margin, so the interpolant stays inside the stable set
        return self.kt_max[lo] + w * (self.kt_max[hi] - self.kt_max[lo])

    def contains(self, kd: float, kt: float) -> bool:
        return self.kd_min <= kd <= self.kd_max and 0 < kt <= self.kt_limit(kd)


def _kt_max(g: SecondOrderModel, d: float, kd: float, ts_s: float, delay: int, pole_margin: float) -> float:
    if not is_stable(g, d, kd, 1e-3, ts_s, delay, pole_margin):
        return 0.0
    lo, hi = 1e-3, 1e6
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if is_stable(g, d, kd, mid, ts_s, delay, pole_margin):
            lo = mid
        else:
            hi = mid
        if hi / lo < 1.002:
            break
    return lo


@lru_cache(maxsize=32)
def compute_safe_set(plants: tuple[SecondOrderModel, ...], d: float, ts_s: float, delay: int = 1,
                     kd_lo: float = 100.0, kd_hi: float = 30000.0, n_grid: int = 36,
                     margin: float = 0.8, pole_margin: float = 0.0) -> SafeSet:
    """Gains stable on all ``plants``; ``margin`` scales kt_max and the kd limit (0 < margin <= 1)."""
    if not 0 < margin <= 1:
        raise ValueError(f"margin must be in (0, 1], got {margin}")
    grid = np.geomspace(kd_lo, kd_hi, n_grid)
    ktm = []
    for kd in grid:
        ktm.append(min(_kt_max(g, d, float(kd), ts_s, delay, pole_margin) for g in plants))
    ktm = np.array(ktm)
    ok = ktm > 0
    if not ok.any():
        raise ValueError("no stable kd in the searched range for this envelope")
    # the stable kd range is an interval [first ok, last ok]; keep the grid inside it
    i0, i1 = int(np.argmax(ok)), int(len(ok) - 1 - np.argmax(ok[::-1]))
    kd_max = float(grid[i1]) * margin if i1 < len(grid) - 1 else float(grid[i1])
    kd_min = float(grid[i0]) / margin if i0 > 0 else float(grid[i0])
    g = grid[i0:i1 + 1]
    k = ktm[i0:i1 + 1] * margin
    return SafeSet(kd_grid=tuple(float(x) for x in g), kt_max=tuple(float(x) for x in k),
                   kd_min=kd_min, kd_max=min(kd_max, float(g[-1])))
