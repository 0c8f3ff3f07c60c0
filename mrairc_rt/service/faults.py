"""Fault checks of the cycle, and the fault history.

Checked every tick (RT path), in this order; the first that trips names the fault:

* **window**: the measurement is outside ``[y_fault_min_um, y_fault_max_um]`` or not finite;
* **clipped**: the reading sits on a rail of the sensor/ADC range (the converter clips there) for longer than
  ``clip_s`` while the reference is not within ``clip_margin_um`` of that rail (a reference at the rail makes
  a reading there plausible);
* **stuck**: the reading has not changed at all for ``stuck_s`` while the drive moved by more than
  ``stuck_drive_v`` (the actuator moved, the sensor did not);
* **noisy**: the reading jumps more from one sample to the next than the stage can move: the mean of
  ``|y_k - y_(k-1)|``, low-pass filtered with the time constant ``noise_s``, beyond ``noise_um`` per sample (white
  noise of RMS s gives 1.13 s; the fastest closed-loop motion, a 10 mm/s setpoint ramp, is 1 um per sample);
* **not following**: the measurement does not follow the drive. The residual ``y - g u`` (``g`` the nominal
  model's DC gain, ``u`` the drive last written), low-pass filtered with the time constant ``follow_s`` and taken
  relative to its value at the start (or the last reset), leaves ``+-follow_um``. A disconnected drive (the
  amplifier's input or output open), a dead amplifier or a sensor that has drifted all show this way; fast
  dynamics (scans up to 1 kHz, resonances) are filtered out, and the stage's hysteresis (up to ~10 % of the
  range) stays well inside the band;
* after the controller's update: **diverged**, the tracking error beyond ``max_error_um`` for longer than
  ``error_s``, or a non-finite gain or drive.

Exceptions from ``read``/``write`` and anything else raised in the cycle are faults too (the cycle catches
them; an exception with a ``fault_cause`` attribute names its own cause, e.g. ``hal.base.WatchdogExpired``).
Adding a check: a counter and a test in ``check_pre``/``check_post``, its thresholds in
``config.FaultConfig``, a test (DEVELOPERS.md). ``cause(code, y)`` is the short name the ``fault`` event and the
history carry (``CAUSES``); ``describe`` says it in words.

``FaultLog`` keeps the active fault and a bounded history (``HISTORY``) for ``status``.
"""

from __future__ import annotations

import math
from collections import deque

HISTORY = 32
#: check results: OK, or which check tripped
OK, WINDOW, CLIPPED, STUCK, DIVERGED, NON_FINITE, NOT_FOLLOWING, NOISY = 0, 1, 2, 3, 4, 5, 6, 7
#: the ``cause`` of each (a non-finite measurement trips WINDOW and is named ``non_finite_measurement``); faults
#: raised as exceptions are ``exception`` (or the exception's own ``fault_cause``, e.g. ``watchdog``)
CAUSES = {WINDOW: "window", CLIPPED: "clipped", STUCK: "stuck", DIVERGED: "diverged", NON_FINITE: "non_finite",
          NOT_FOLLOWING: "not_following", NOISY: "noisy"}
_INF = math.inf


class FaultMonitor:
    """Thresholds (in samples) and counters of the per-tick checks."""

    __slots__ = ("lo", "hi", "rail_lo", "rail_hi", "clip_n", "clip_margin", "stuck_n", "stuck_du", "err_max",
                 "err_n", "n_clip", "n_stuck", "n_err", "y_prev", "u_ref", "clip_events", "window_text",
                 "err_skip_saturated", "f_gain", "f_max", "f_a", "f_res", "f_base", "nz_max", "nz_a", "nz", "y_last")

    def __init__(self, y_min_um: float, y_max_um: float, rail_lo_um: float, rail_hi_um: float, *,
                 clip_samples: int = 50, clip_margin_um: float = 0.5, stuck_samples: int = 200,
                 stuck_drive_v: float = 1.0, max_error_um: float = math.inf, error_samples: int = 0,
                 error_skips_saturated: bool = True, follow_gain_um_v: float = 0.0, follow_um: float = math.inf,
                 follow_samples: int = 1000, noise_um: float = math.inf, noise_samples: int = 50) -> None:
        self.lo, self.hi = float(y_min_um), float(y_max_um)
        self.rail_lo, self.rail_hi = float(rail_lo_um), float(rail_hi_um)
        self.clip_n = int(clip_samples)
        self.clip_margin = float(clip_margin_um)
        self.stuck_n = int(stuck_samples)
        self.stuck_du = float(stuck_drive_v)
        self.err_max = float(max_error_um)
        self.err_n = int(error_samples)
        self.err_skip_saturated = bool(error_skips_saturated)
        self.f_gain = float(follow_gain_um_v)  # um/V; with follow_um = inf the check is off
        self.f_max = float(follow_um)
        self.f_a = 1.0 / max(1, int(follow_samples))  # first-order low pass, time constant follow_samples
        self.nz_max = float(noise_um)  # um per sample; inf = off
        self.nz_a = 1.0 / max(1, int(noise_samples))
        self.window_text = f"[{self.lo:g}, {self.hi:g}] um"
        self.clip_events = 0  # samples on a rail (for status)
        self.reset(math.nan, 0.0)

    def reset(self, y_um: float, u_v: float) -> None:
        """Counters cleared, from a measurement ``y_um`` with the drive at ``u_v`` (start, reset_fault)."""
        self.n_clip = 0
        self.n_stuck = 0
        self.n_err = 0
        self.y_prev = y_um
        self.u_ref = u_v
        self.f_res = 0.0
        self.f_base = y_um - self.f_gain * u_v  # NaN when unknown: taken from the first reading
        self.nz = 0.0
        self.y_last = y_um

    def check_pre(self, y: float, r: float, u_last: float) -> int:
        """RT path. The measurement ``y`` (with the reference ``r`` and the drive last written): ``OK`` or the
        code of the fault (``describe`` says it in words, off the RT path)."""
        if not (self.lo <= y <= self.hi):  # also NaN
            return WINDOW
        if y <= self.rail_lo or y >= self.rail_hi:
            self.clip_events += 1
            rail = self.rail_lo if y <= self.rail_lo else self.rail_hi
            if -self.clip_margin < r - rail < self.clip_margin:
                self.n_clip = 0
            else:
                self.n_clip += 1
                if self.n_clip > self.clip_n:
                    return CLIPPED
        else:
            self.n_clip = 0
        if y == self.y_prev:
            self.n_stuck += 1
            if self.n_stuck > self.stuck_n and not (-self.stuck_du < u_last - self.u_ref < self.stuck_du):
                return STUCK
        else:
            self.n_stuck = 0
            self.y_prev = y
            self.u_ref = u_last
        d = y - self.y_last
        self.y_last = y
        if d < 0.0:
            d = -d
        elif d != d:  # no previous reading
            d = 0.0
        nz = self.nz
        nz += self.nz_a * (d - nz)
        self.nz = nz
        if nz > self.nz_max:
            return NOISY
        res = y - self.f_gain * u_last
        base = self.f_base
        if base != base:  # reset without a measurement: the first one is the reference
            base = self.f_base = res
        f = self.f_res
        f += self.f_a * (res - base - f)
        self.f_res = f
        if not (-self.f_max < f < self.f_max):
            return NOT_FOLLOWING
        return OK

    def check_post(self, e2: float, kd: float, kt: float, u: float, saturated: bool) -> int:
        """RT path. After the controller's update: divergence of the tracking error, non-finite gains/drive.
        Ticks with the drive saturated do not count toward divergence (nor reset it; ``error_skips_saturated``,
        the daemon's default): a reference out of the drive's reach pins the drive at its limit with a large but
        bounded error, which is reported as a saturation; an unstable loop passes through unsaturated ticks with
        the error growing. The simulation counts every tick (its stop criterion)."""
        if not (-self.err_max < e2 < self.err_max):  # also NaN
            if not (saturated and self.err_skip_saturated):
                self.n_err += 1
                if self.n_err > self.err_n:
                    return DIVERGED
        else:
            self.n_err = 0
        if not (-_INF < kd + kt + u < _INF):
            return NON_FINITE
        return OK

    def describe(self, code: int, y: float, r: float, u: float, e2: float, kd: float, kt: float) -> str:
        """The fault ``code`` in words, with the values that tripped it (called once, when it trips)."""
        if code == WINDOW:
            return f"measurement y={y!r} um outside {self.window_text}"
        if code == CLIPPED:
            rail = self.rail_lo if y <= self.rail_lo else self.rail_hi
            return (f"sensor clipped: the reading sat at the {rail:g} um rail for {self.n_clip} samples while the "
                    f"reference was {r:.6g} um")
        if code == STUCK:
            return (f"sensor stuck: the reading stayed at {y!r} um for {self.n_stuck} samples while the drive "
                    f"moved from {self.u_ref:.4g} V to {u:.4g} V")
        if code == DIVERGED:
            return f"tracking error diverged: |y_d - y| = {abs(e2):.4g} um > {self.err_max:g} um"
        if code == NOISY:
            return (f"implausible sensor noise: the reading changed by {self.nz:.4g} um per sample on average, more "
                    f"than the {self.nz_max:g} um the stage can move in one (noise burst?)")
        if code == NOT_FOLLOWING:
            return (f"the measurement does not follow the drive (disconnected drive?): y - {self.f_gain:.4g} um/V * u, "
                    f"filtered, moved {self.f_res:+.4g} um since the start, beyond +-{self.f_max:g} um (y={y:.6g} um, "
                    f"u={u:.4g} V)")
        return f"non-finite controller output (kd={kd!r}, kt={kt!r}, u={u!r})"

    @staticmethod
    def cause(code: int, y: float) -> str:
        """The short name of fault ``code`` (``CAUSES``); a non-finite measurement is ``non_finite_measurement``."""
        if code == WINDOW and not math.isfinite(y):
            return "non_finite_measurement"
        return CAUSES.get(code, "unknown")


class FaultLog:
    """The active fault and the most recent ones (bounded)."""

    def __init__(self, history: int = HISTORY) -> None:
        self.active: dict | None = None
        self.history: deque[dict] = deque(maxlen=history)
        self.count = 0
        self.errors_in_fault = 0  # exceptions in the cycle while already in fault (not new faults)

    def enter(self, record: dict) -> None:
        self.active = record
        self.history.append(record)
        self.count += 1

    def clear(self, t_s: float, seq: int) -> dict | None:
        old = self.active
        if old is not None:
            old["cleared_t_s"] = t_s
            old["cleared_seq"] = seq
        self.active = None
        return old

    def as_status(self) -> dict:
        return {"count": self.count, "errors_in_fault": self.errors_in_fault, "history": list(self.history)}


class SaturationMonitor:
    """Episodes of a saturated drive (the controller clamped it to the drive range: the stage cannot follow),
    watched in spare time after every tick. A saturation is not a fault, but it is never silent: a
    ``saturation`` event when it starts, ``saturation_ended`` with its length when it ends, counts in
    ``status.saturation``, and the samples of each scan in its ``scan_finished`` event."""

    def __init__(self, emit, seq, t_s) -> None:
        self.emit = emit  # event sink
        self.seq = seq  # () -> the cycle's sequence number
        self.t_s = t_s  # () -> loop time
        self.active = False
        self.episodes = 0
        self.samples = 0  # saturated ticks seen
        self._start_seq = 0
        self.last: dict | None = None

    def observe(self, saturated: bool, u_v: float, y_um: float, y_d_um: float) -> None:
        """Spare time, after each tick: the active controller's saturation flag for that tick."""
        if saturated:
            self.samples += 1
            if not self.active:
                self.active = True
                self.episodes += 1
                self._start_seq = self.seq() - 1
                self.last = {"seq": self._start_seq, "t_s": self.t_s(), "u_v": u_v, "y_um": y_um, "y_d_um": y_d_um}
                self.emit({"event": "saturation", **self.last})
        elif self.active:
            self.active = False
            n = self.seq() - 1 - self._start_seq
            self.last["samples"] = n
            self.emit({"event": "saturation_ended", "seq": self.seq() - 1, "samples": n,
                       "started_seq": self._start_seq})

    def as_status(self) -> dict:
        return {"active": self.active, "episodes": self.episodes, "samples": self.samples, "last": self.last}
