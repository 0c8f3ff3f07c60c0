"""The identification session: a sans-I/O step object, one measurement in, one drive out, so that the same code
runs offline against the HAL (``run_session``: faster than real time on the SIL) and inside the daemon's 10 kHz
loop (a live ``identify`` command).

Phases (``PHASES``), all timed in samples:

    ramp_in   raised-cosine ramp of the drive from where it is (``start(y, u_now)``) to the operating point u0
    settle    hold u0 (open loop), or the low-gain IRC holding the set point (closed loop): transients decay
    excite    u = u0 + r[k] (open loop) or u = IRC(y) + r[k] (closed loop, r added to the drive); recorded
    tail      r = 0, still recorded (the response to the end of the excitation decays)
    ramp_out  raised-cosine ramp from the last drive to ``u_return`` (default: the drive at start)
    done      hold ``u_return``

Safety: the drive is clamped to [u_min_v, u_max_v] (counted); while exciting or in the tail, a measurement
outside [y_min_um, y_max_um] or not finite aborts (``aborted = "stroke"``): the session ramps back at once.

RT path: ``step`` (floats, ints and preallocated ``array('d')`` buffers; no numpy, no logging). Everything
else (construction, ``start``, ``recording``) is configure-time / offline code.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field

import numpy as np

from mrairc_rt.ident.excitation import Excitation

PHASES = ("ramp_in", "settle", "excite", "tail", "ramp_out", "done")
RAMP_IN, SETTLE, EXCITE, TAIL, RAMP_OUT, DONE = range(6)


@dataclass
class Recording:
    """What a session recorded (excite + tail): drive written u, measurement y, excitation r, per tick."""

    u: np.ndarray
    y: np.ndarray
    r: np.ndarray
    ts_s: float
    excitation: dict
    closed_loop: bool
    u0_v: float
    delay_samples: int = 1
    aborted: str = ""
    clamped: int = 0
    stage_time_s: float = 0.0  # the whole session, ramps included
    meta: dict = field(default_factory=dict)


class IdentSession:
    """One identification run (module docstring). ``controller``: an object with ``reset(y, u, y_d)`` and
    ``update(y, y_d) -> u`` (a low-gain ``control.irc.Irc``) for closed loop; ``y_set_um`` its set point."""

    __slots__ = ("exc", "ts_s", "u0_v", "u_min_v", "u_max_v", "y_min_um", "y_max_um", "n_ramp", "n_settle",
                 "n_tail", "n_rec", "ctrl", "y_set_um", "phase", "_k", "_i", "_u_from", "_u_last", "u_return_v",
                 "_u", "_y", "_r", "aborted", "clamped", "ticks", "n_total", "started")

    def __init__(self, excitation: Excitation, ts_s: float, u0_v: float, *, u_min_v: float, u_max_v: float,
                 y_min_um: float = -math.inf, y_max_um: float = math.inf, ramp_s: float = 0.2,
                 settle_s: float = 0.3, tail_s: float = 0.2, controller=None, y_set_um: float | None = None) -> None:
        if not u_min_v <= u0_v <= u_max_v:
            raise ValueError(f"operating point u0 = {u0_v:g} V outside the drive range [{u_min_v:g}, {u_max_v:g}] V")
        if min(ramp_s, settle_s, tail_s) < 0:
            raise ValueError("ramp_s, settle_s and tail_s must be >= 0")
        if controller is not None and y_set_um is None:
            raise ValueError("closed loop needs the set point y_set_um")
        self.exc = excitation
        self.ts_s = float(ts_s)
        self.u0_v = float(u0_v)
        self.u_min_v, self.u_max_v = float(u_min_v), float(u_max_v)
        self.y_min_um, self.y_max_um = float(y_min_um), float(y_max_um)
        self.n_ramp = max(1, int(round(ramp_s / ts_s)))
        self.n_settle = max(1, int(round(settle_s / ts_s)))
        self.n_tail = int(round(tail_s / ts_s))
        self.n_rec = excitation.n_samples + self.n_tail
        self.ctrl = controller
        self.y_set_um = None if y_set_um is None else float(y_set_um)
        self.n_total = 2 * self.n_ramp + self.n_settle + self.n_rec
        zeros = bytes(8 * self.n_rec)
        self._u = array("d", zeros)
        self._y = array("d", zeros)
        self._r = array("d", zeros)
        self.started = False
        self.phase = DONE
        self.u_return_v = self.u0_v
        self._u_last = self.u0_v

    # ---- configure time -------------------------------------------------------------------------------------
    def start(self, y_um: float, u_now_v: float, u_return_v: float | None = None) -> None:
        """Begin from the present measurement and drive; ramp back to ``u_return_v`` (default ``u_now_v``)."""
        if not (math.isfinite(y_um) and math.isfinite(u_now_v)):
            raise ValueError("start needs a finite measurement and drive")
        self.exc.reset()
        self.phase = RAMP_IN
        self._k = 0
        self._i = 0
        self._u_from = float(u_now_v)
        self._u_last = float(u_now_v)
        self.u_return_v = float(u_now_v if u_return_v is None else u_return_v)
        self.aborted = ""
        self.clamped = 0
        self.ticks = 0
        self.started = True

    @property
    def done(self) -> bool:
        return self.phase == DONE

    @property
    def progress(self) -> float:
        """Fraction of the session's ticks done (0..1)."""
        return min(1.0, self.ticks / self.n_total) if self.started else 0.0

    @property
    def phase_name(self) -> str:
        return PHASES[self.phase]

    def abort(self, reason: str = "stopped") -> None:
        """Stop exciting now and ramp back (configure-time call, e.g. a stop command)."""
        if self.phase < RAMP_OUT:
            self.aborted = reason
            self._begin_ramp_out()

    def _begin_ramp_out(self) -> None:
        self.phase = RAMP_OUT
        self._k = 0
        self._u_from = self._u_last

    # ---- RT path --------------------------------------------------------------------------------------------
    def step(self, y_um: float) -> float:
        """RT path. One sample: the measurement now in, the drive to write out (V)."""
        ph = self.phase
        if ph != DONE:
            self.ticks += 1
        if ph == EXCITE or ph == TAIL:
            if not (self.y_min_um <= y_um <= self.y_max_um):  # also catches NaN
                self.aborted = "stroke"
                self._begin_ramp_out()
                ph = RAMP_OUT
        if ph == EXCITE or ph == TAIL:
            i = self._i
            r = self.exc.next() if ph == EXCITE else 0.0
            ctrl = self.ctrl
            u = (ctrl.update(y_um, self.y_set_um) if ctrl is not None else self.u0_v) + r
            if u > self.u_max_v:
                u = self.u_max_v
                self.clamped += 1
            elif u < self.u_min_v:
                u = self.u_min_v
                self.clamped += 1
            self._u[i] = u
            self._y[i] = y_um
            self._r[i] = r
            i += 1
            self._i = i
            if ph == EXCITE and i >= self.exc.n_samples:
                self.phase = TAIL
            if i >= self.n_rec:
                self._u_last = u
                self._begin_ramp_out()
        elif ph == RAMP_IN or ph == RAMP_OUT:
            k = self._k + 1
            self._k = k
            w = 0.5 - 0.5 * math.cos(math.pi * k / self.n_ramp)
            target = self.u0_v if ph == RAMP_IN else self.u_return_v
            u = self._u_from + w * (target - self._u_from)
            if k >= self.n_ramp:
                u = target
                self._k = 0
                if ph == RAMP_IN:
                    self.phase = SETTLE
                    if self.ctrl is not None:
                        self.ctrl.reset(y_um, u, self.y_set_um)
                else:
                    self.phase = DONE
        elif ph == SETTLE:
            ctrl = self.ctrl
            u = ctrl.update(y_um, self.y_set_um) if ctrl is not None else self.u0_v
            k = self._k + 1
            self._k = k
            if k >= self.n_settle:
                self.phase = EXCITE
        else:  # DONE (or not started): hold
            u = self.u_return_v if self.started else self._u_last
        if u > self.u_max_v:
            u = self.u_max_v
        elif u < self.u_min_v:
            u = self.u_min_v
        self._u_last = u
        return u

    # ---- offline ----------------------------------------------------------------------------------------------
    def recording(self, delay_samples: int = 1, **meta) -> Recording:
        """The recorded samples (excite + tail; fewer if aborted) as numpy arrays. ``delay_samples``: the loop's
        compute delay between the drive written and the drive applied (``loop.compute_delay_samples``)."""
        n = self._i if self.started else 0
        return Recording(u=np.frombuffer(self._u, float)[:n].copy(), y=np.frombuffer(self._y, float)[:n].copy(),
                         r=np.frombuffer(self._r, float)[:n].copy(), ts_s=self.ts_s,
                         excitation=self.exc.describe(), closed_loop=self.ctrl is not None, u0_v=self.u0_v,
                         delay_samples=int(delay_samples), aborted=self.aborted, clamped=self.clamped,
                         stage_time_s=self.ticks * self.ts_s, meta=dict(meta))


def run_session(hal, session: IdentSession, u_now_v: float, u_return_v: float | None = None,
                on_tick=None) -> int:
    """Run ``session`` to the end against an ACTIVE ``hal``: ``read -> step -> write`` per tick (faster than real
    time on a lockstep SIL). ``on_tick(k)`` is called after each write (e.g. a live load change). Returns the
    number of ticks. Offline driver code; what it calls per tick is the RT path."""
    read, write, step = hal.read, hal.write, session.step
    y = read()
    session.start(y, u_now_v, u_return_v)
    k = 0
    while True:
        write(step(y))
        k += 1
        if on_tick is not None:
            on_tick(k)
        if session.done:
            return k
        y = read()
