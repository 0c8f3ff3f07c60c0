"""Reference trajectories: planning (pure, offline) and the per-sample value (RT path), one implementation of
each, used by the daemon's trajectory player, the simulation (``references.raster``) and the command checks.

A trajectory is an approach ramp (raised cosine from ``y0`` to ``start``, peak velocity ``ramp_um_s``), a hold
at ``start``, then a raster: a symmetric triangle of ``freq_hz`` and peak-to-peak ``amplitude_um`` about
``start``, starting at the centre going up (centre -> top at T/4 -> bottom at 3T/4 -> centre at T), so it joins
the hold without a step. A plain setpoint move is a ramp alone.

Sample counts (one definition each): ramp ``ceil(pi/2 |dy| / rate / ts)`` (0 for no move), hold
``round(hold_s / ts)``, raster ``round(periods / freq_hz / ts)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Longest trajectory (approach ramp + hold + raster) one command may ask for, seconds of loop time. The
#: trajectory is generated per tick, so this bounds how long the loop is committed, not memory.
MAX_TRAJECTORY_S = 120.0


def ramp_samples(dy_um: float, rate_um_s: float, ts_s: float) -> int:
    """Samples of a raised-cosine move over ``dy_um`` whose peak velocity is ``rate_um_s``."""
    if dy_um == 0.0:
        return 0
    dur = 0.5 * math.pi * abs(dy_um) / rate_um_s
    return max(1, int(math.ceil(dur / ts_s)))


def hold_samples(hold_s: float, ts_s: float) -> int:
    return int(round(hold_s / ts_s))


def scan_samples(periods: float, freq_hz: float, ts_s: float) -> int:
    return int(round(periods / freq_hz / ts_s))


@dataclass(frozen=True)
class TrajPlan:
    """Approach ramp (y0 -> start), hold at the start value, raster. A plain setpoint move has
    n_hold = n_scan = 0 (and start = the target)."""

    ts_s: float
    y0: float
    start: float
    n_ramp: int
    n_hold: int = 0
    n_scan: int = 0
    freq_hz: float = 0.0
    amplitude_um: float = 0.0

    @property
    def n(self) -> int:
        return self.n_ramp + self.n_hold + self.n_scan

    @property
    def duration_s(self) -> float:
        return self.n * self.ts_s


def plan_move(y0: float, target: float, rate_um_s: float, ts_s: float) -> TrajPlan:
    return TrajPlan(ts_s, y0, target, ramp_samples(target - y0, rate_um_s, ts_s))


def plan_scan(y0: float, offset_um: float, freq_hz: float, amplitude_um: float, periods: float, hold_s: float,
              ramp_um_s: float, ts_s: float) -> TrajPlan:
    """A smooth approach from ``y0`` to the offset, the hold, the raster."""
    off = float(offset_um)
    return TrajPlan(ts_s, y0, off, ramp_samples(off - y0, ramp_um_s, ts_s), n_hold=hold_samples(hold_s, ts_s),
                    n_scan=scan_samples(periods, freq_hz, ts_s), freq_hz=float(freq_hz),
                    amplitude_um=float(amplitude_um))


def metric_tail(plan: TrajPlan, metric_periods: float = 2.0, max_delay_s: float = 0.02) -> int:
    """How many of the scan's last samples ``scan_metrics`` can look at (window + delay search), with a
    period of margin; the daemon keeps only these (bounded memory for long scans)."""
    p = 1.0 / plan.freq_hz / plan.ts_s
    need = int(round(metric_periods * p)) + int(round(max_delay_s / plan.ts_s)) + int(math.ceil(p)) + 1
    return min(plan.n_hold + plan.n_scan, need)


class Trajectory:
    """The values of a plan, sample by sample: ``value(i)`` for 0 <= i < n (RT path, floats only; the plan's
    constants are bound into the function once)."""

    __slots__ = ("plan", "n", "value")

    def __init__(self, plan: TrajPlan) -> None:
        self.plan = plan
        self.n = plan.n
        self.value = _value_fn(plan)

    def values(self) -> list[float]:
        """All samples (offline: the simulation's reference arrays)."""
        v = self.value
        return [v(i) for i in range(self.n)]


def _value_fn(plan: TrajPlan):
    def value(i: int, n_ramp=plan.n_ramp, hold_end=plan.n_ramp + plan.n_hold, y0=float(plan.y0),
              dy=float(plan.start) - float(plan.y0), start=float(plan.start), freq=plan.freq_hz, ts=plan.ts_s,
              half_amp=0.5 * plan.amplitude_um, pi=math.pi, cos=math.cos) -> float:
        """RT path. The reference at sample ``i``: the approach ramp, the hold, then the raster."""
        if i < n_ramp:
            return y0 + dy * (0.5 - 0.5 * cos(pi * (i + 1) / n_ramp))
        if i < hold_end:
            return start
        p = (freq * ((i - hold_end) * ts)) % 1.0
        if p < 0.25:
            tri = 4 * p
        elif p < 0.75:
            tri = 2 - 4 * p
        else:
            tri = 4 * p - 4
        return start + half_amp * tri

    return value
