"""Fault injection for emulated stages: the SIL driver (``hal/drivers/sil.py``) and, through it, the emulated
dSPACE board. A driver that has it declares ``CAP_FAULT_INJECTION`` and lists what it can inject in
``injection_kinds``.

Kinds, and what ``value`` means for each (default in brackets):

* ``nan``        the reading is NaN                                                           (no value)
* ``stuck``      the reading holds ``value`` um                          [the reading when the injection starts]
* ``clip``       the sensor signal is driven to ``value`` um, beyond the sensor's range, so the ADC chain clips
                 it on a rail (and counts the saturations)             [10 % of the range above the top: 110 um]
* ``dropout``    ``read()`` raises ``OSError`` (the sensor read timed out)                    (no value)
* ``noise``      white noise of ``value`` um RMS is added to the reading (a burst)           [1 um]
* ``disconnect`` the written drive does not reach the plant, which sees ``value`` V instead   [0 V: the
                 amplifier's input is open; a value equal to the present drive is a disconnected piezo that keeps
                 its charge]

An injection lasts ``duration_s`` of plant time (the driver's ``periods_advanced``: samples in lockstep, the
periods that really elapsed in wallclock timing), from the next read on. One at a time: a new one replaces the
one in progress. Scheduled injections (``hal.sil.inject``: ``at_s`` after activation) must not overlap; one that
comes due while a commanded one is in progress starts when that ends, for what is left of its window.

Cost when off: none. The driver calls its plant through two hooks, ``_measure`` and ``_step``, which are the
plant's own bound methods; an injection puts one of the methods below in their place and the original back when
it ends. With a schedule, ``_measure`` is an arming hook (one comparison per read) until the last entry is done.
The hooks are RT path; starting and ending an injection (rare) is not.
"""

from __future__ import annotations

import math
import random
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

KINDS = ("nan", "stuck", "clip", "dropout", "noise", "disconnect")
#: the kinds that act on the reading (the ``_measure`` hook); ``disconnect`` acts on the drive (``_step``)
READ_KINDS = ("nan", "stuck", "clip", "dropout", "noise")
MAX_DURATION_S = 600.0
MAX_NOISE_UM = 100.0
DEFAULT_NOISE_UM = 1.0
#: ``clip``'s default: this fraction of the sensor range beyond its top
CLIP_BEYOND = 0.1
_NAN = math.nan


class InjectionSettings(BaseModel):
    """One scheduled injection (an entry of ``hal.sil.inject``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    kind: Literal["nan", "stuck", "clip", "dropout", "noise", "disconnect"]
    at_s: float = Field(ge=0, le=86400, allow_inf_nan=False)  # plant time after activation
    duration_s: float = Field(gt=0, le=MAX_DURATION_S, allow_inf_nan=False)
    value: float | None = Field(None, allow_inf_nan=False)  # the kind's value (module docstring), None = default


def check_value(kind: str, value: float | None, y_range: tuple[float, float], u_range: tuple[float, float],
                kinds: tuple[str, ...] = KINDS) -> None:
    """Raise ``ValueError`` (a message for the client) when ``kind``/``value`` cannot be injected."""
    if kind not in kinds:
        known = ", ".join(kinds)
        extra = "" if kind not in KINDS else " on this driver"
        raise ValueError(f"kind {kind!r} cannot be injected{extra} (it can inject: {known})")
    if value is not None and not math.isfinite(value):
        raise ValueError(f"{kind}: value must be finite, got {value!r}")
    lo, hi = y_range
    if kind in ("nan", "dropout"):
        if value is not None:
            raise ValueError(f"{kind}: takes no value")
    elif kind == "clip":
        if value is not None and lo <= value <= hi:
            raise ValueError(f"clip: value={value:g} um is inside the sensor range [{lo:g}, {hi:g}] um; a clipping "
                             f"sensor's signal lies beyond it (a reading held inside the range is 'stuck')")
    elif kind == "noise":
        if value is not None and not 0.0 < value <= MAX_NOISE_UM:
            raise ValueError(f"noise: value={value:g} um RMS out of range: must be > 0 and <= {MAX_NOISE_UM:g} um")
    elif kind == "disconnect":
        ulo, uhi = u_range
        if value is not None and not ulo <= value <= uhi:
            raise ValueError(f"disconnect: value={value:g} V outside the drive range [{ulo:g}, {uhi:g}] V")


class Injector:
    """The injection state of one driver. ``owner`` is the driver: it has the hooks ``_measure`` / ``_step``, and
    ``periods_advanced`` and ``u_applied_v``. ``measure``/``step`` are the plant's bound methods."""

    __slots__ = ("owner", "measure0", "step0", "ts_s", "y_range", "u_range", "kinds", "kind", "value", "source",
                 "start_k", "end_k", "count", "_gauss", "schedule", "_pending", "_next", "_due_k", "_hooks")

    def __init__(self, owner, measure, step, ts_s: float, y_range: tuple[float, float],
                 u_range: tuple[float, float], *, kinds: tuple[str, ...] = KINDS, schedule=(), seed: int = 0) -> None:
        self.owner = owner
        self.measure0 = measure
        self.step0 = step
        self.ts_s = float(ts_s)
        self.y_range = (float(y_range[0]), float(y_range[1]))
        self.u_range = (float(u_range[0]), float(u_range[1]))
        self.kinds = tuple(kinds)
        self.kind: str | None = None
        self.value = 0.0
        self.source: str | None = None
        self.start_k = self.end_k = 0
        self.count = 0  # injections started
        self._gauss = random.Random(seed ^ 0x1A7EC7).gauss  # its own stream: the plant's noise is unchanged
        entries = sorted((InjectionSettings.model_validate(e) if isinstance(e, dict) else e for e in schedule),
                         key=lambda e: e.at_s)
        for i, e in enumerate(entries):
            check_value(e.kind, e.value, self.y_range, self.u_range, self.kinds)
            if i and e.at_s < entries[i - 1].at_s + entries[i - 1].duration_s:
                raise ValueError(f"scheduled injections overlap: {entries[i - 1].kind} at {entries[i - 1].at_s:g} s "
                                 f"for {entries[i - 1].duration_s:g} s, and {e.kind} at {e.at_s:g} s")
        self.schedule = tuple(entries)
        self._pending: list[tuple[int, int, str, float | None]] = []
        self._next = 0
        self._due_k = 0
        self._hooks = {"nan": self._m_nan, "stuck": self._m_stuck, "clip": self._m_clip,
                       "dropout": self._m_dropout, "noise": self._m_noise}

    # ---- control (between ticks) ---------------------------------------------------------------------------------
    def activate(self) -> None:
        """The driver became active: the schedule's times count from here."""
        k0 = self.owner.periods_advanced
        ts = self.ts_s
        self._pending = [(k0 + round(e.at_s / ts), k0 + max(1, round((e.at_s + e.duration_s) / ts)), e.kind, e.value)
                         for e in self.schedule]
        self._next = 0
        if self.kind is None:
            self._arm()

    def inject(self, kind: str, duration_s: float, value: float | None = None, source: str = "command") -> dict:
        """Start ``kind`` now for ``duration_s`` (replacing one in progress); returns ``info()``."""
        check_value(kind, value, self.y_range, self.u_range, self.kinds)
        if not 0.0 < duration_s <= MAX_DURATION_S:
            raise ValueError(f"duration_s={duration_s!r} out of range: must be > 0 and <= {MAX_DURATION_S:g} s")
        k = self.owner.periods_advanced
        self._start(kind, value, k, k + max(1, round(duration_s / self.ts_s)), source)
        return self.info()

    def clear(self) -> None:
        """End the injection in progress now (the schedule goes on)."""
        if self.kind is not None:
            self._end()

    def _start(self, kind: str, value: float | None, start_k: int, end_k: int, source: str) -> None:
        o = self.owner
        o._measure, o._step = self.measure0, self.step0
        if value is None:
            if kind == "stuck":
                value = self.measure0()
            elif kind == "clip":
                lo, hi = self.y_range
                value = hi + CLIP_BEYOND * (hi - lo)
            elif kind == "noise":
                value = DEFAULT_NOISE_UM
            elif kind == "disconnect":
                ulo, uhi = self.u_range
                value = min(max(0.0, ulo), uhi)
        self.kind, self.value, self.source = kind, (_NAN if value is None else float(value)), source
        self.start_k, self.end_k = start_k, end_k
        self.count += 1
        if kind == "disconnect":
            o._step = self._s_disconnect
        else:
            o._measure = self._hooks[kind]

    def _end(self) -> None:
        o = self.owner
        o._measure, o._step = self.measure0, self.step0
        self.kind = self.source = None
        self._arm()

    def _arm(self) -> None:
        """Install the arming hook for the next scheduled entry that is not over yet (else the plain hooks)."""
        now = self.owner.periods_advanced
        p = self._pending
        while self._next < len(p) and p[self._next][1] <= now:
            self._next += 1
        if self._next < len(p):
            self._due_k = p[self._next][0]
            self.owner._measure = self._m_arm

    def _start_scheduled(self) -> None:
        start_k, end_k, kind, value = self._pending[self._next]
        self._next += 1
        self._start(kind, value, start_k, end_k, "schedule")

    def info(self) -> dict:
        d = {"kind": self.kind, "injected": self.count,
             "scheduled_left": max(0, len(self._pending) - self._next) if self._pending else len(self.schedule)}
        if self.kind is not None:
            left = max(0, self.end_k - self.owner.periods_advanced)
            d.update(value=None if self.value != self.value else self.value, source=self.source,
                     duration_s=(self.end_k - self.start_k) * self.ts_s, remaining_s=left * self.ts_s)
        return d

    # ---- the hooks (RT path) ------------------------------------------------------------------------------------------
    def _m_arm(self) -> float:
        """RT path. The reading while a scheduled injection is pending: starts it when it is due."""
        if self.owner.periods_advanced >= self._due_k:
            self._start_scheduled()
            return self.owner._measure()
        return self.measure0()

    def _m_nan(self) -> float:
        """RT path. The reading while ``nan`` is injected."""
        if self.owner.periods_advanced >= self.end_k:
            self._end()
            return self.owner._measure()
        return _NAN

    def _m_stuck(self) -> float:
        """RT path. The reading while ``stuck`` is injected: the held value."""
        if self.owner.periods_advanced >= self.end_k:
            self._end()
            return self.owner._measure()
        return self.value

    def _m_clip(self) -> float:
        """RT path. The sensor signal while ``clip`` is injected: beyond the range (the driver's ADC chain clips)."""
        if self.owner.periods_advanced >= self.end_k:
            self._end()
            return self.owner._measure()
        return self.value

    def _m_dropout(self) -> float:
        """RT path. The reading while ``dropout`` is injected: the read fails."""
        if self.owner.periods_advanced >= self.end_k:
            self._end()
            return self.owner._measure()
        raise OSError("injected dropout: the sensor read timed out")

    def _m_noise(self) -> float:
        """RT path. The reading while ``noise`` is injected: the plant's plus white noise of ``value`` um RMS."""
        if self.owner.periods_advanced >= self.end_k:
            self._end()
            return self.owner._measure()
        return self.measure0() + self._gauss(0.0, self.value)

    def _s_disconnect(self, u_v: float) -> None:
        """RT path. One plant sample while ``disconnect`` is injected: the plant sees ``value``, not ``u_v``."""
        if self.owner.periods_advanced >= self.end_k:
            self._end()
            self.step0(u_v)
            return
        self.step0(self.value)
