"""Reference trajectories y_d (micrometres) as arrays, for the simulation (offline). The raster is the
daemon's own, sample for sample: both come from ``trajectory.Trajectory.value``.

* raster: symmetric triangle of frequency ``freq_hz`` and peak-to-peak ``amplitude_um`` about
  ``offset_um``. It starts at the offset going up (phase 0 = centre), so it joins a hold at the offset
  without a step: centre -> top at T/4 -> bottom at 3T/4 -> centre at T.
* the paper's leading hold segment: ``hold_s`` seconds at the raster's start value (0.2 s in the paper).
* step (to ``offset_um + amplitude_um`` at ``t_step_s``) and sine.
"""

from __future__ import annotations

import math

import numpy as np

from mrairc_rt.control.trajectory import Trajectory, TrajPlan, hold_samples, scan_samples


def _finite(**kw: float) -> None:
    for k, v in kw.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ValueError(f"{k} must be a finite number, got {v!r}")


def _check_ts(ts_s: float) -> None:
    if not (isinstance(ts_s, (int, float)) and math.isfinite(ts_s) and ts_s > 0):
        raise ValueError(f"ts_s must be a finite number > 0, got {ts_s!r}")


def _check(freq_hz: float, amplitude_um: float, duration_s: float) -> None:
    _finite(freq_hz=freq_hz, amplitude_um=amplitude_um, duration_s=duration_s)
    if not (math.isfinite(freq_hz) and freq_hz > 0):
        raise ValueError(f"freq_hz must be > 0, got {freq_hz!r}")
    if not (math.isfinite(amplitude_um) and amplitude_um >= 0):
        raise ValueError(f"amplitude_um must be >= 0, got {amplitude_um!r}")
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise ValueError(f"duration must be >= 0, got {duration_s!r}")


def raster(ts_s: float, freq_hz: float, amplitude_um: float = 2.0, offset_um: float = 0.0,
           periods: float = 5.0, hold_s: float = 0.2) -> np.ndarray:
    """Hold at the offset for ``hold_s``, then ``periods`` triangle periods."""
    _check_ts(ts_s)
    _check(freq_hz, amplitude_um, hold_s)
    _finite(offset_um=offset_um, periods=periods)
    if periods < 0:
        raise ValueError(f"periods must be >= 0, got {periods!r}")
    plan = TrajPlan(ts_s, float(offset_um), float(offset_um), 0, n_hold=hold_samples(hold_s, ts_s),
                    n_scan=scan_samples(periods, freq_hz, ts_s), freq_hz=float(freq_hz),
                    amplitude_um=float(amplitude_um))  # no approach: the hold starts at the offset
    return np.array(Trajectory(plan).values(), dtype=float)


def step(ts_s: float, amplitude_um: float, offset_um: float = 0.0, t_step_s: float = 0.0,
         duration_s: float = 1.0) -> np.ndarray:
    _check_ts(ts_s)
    _finite(amplitude_um=amplitude_um, offset_um=offset_um, t_step_s=t_step_s, duration_s=duration_s)
    if not (0 <= t_step_s and duration_s >= 0):
        raise ValueError(f"need t_step_s >= 0 and duration_s >= 0, got {t_step_s!r}, {duration_s!r}")
    n = int(round(duration_s / ts_s))
    k = int(round(t_step_s / ts_s))
    y = np.full(n, float(offset_um))
    y[k:] += amplitude_um
    return y


def sine(ts_s: float, freq_hz: float, amplitude_um: float, offset_um: float = 0.0,
         duration_s: float = 1.0) -> np.ndarray:
    """Sine of peak-to-peak ``amplitude_um`` starting at the offset going up."""
    _check_ts(ts_s)
    _check(freq_hz, amplitude_um, duration_s)
    _finite(offset_um=offset_um)
    t = np.arange(int(round(duration_s / ts_s))) * ts_s
    return offset_um + 0.5 * amplitude_um * np.sin(2 * np.pi * freq_hz * t)
