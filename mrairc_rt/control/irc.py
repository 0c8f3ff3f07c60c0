"""The standard IRC controller (Fig. 4) with fixed gains, and what every law shares: the filter, the limits,
the controller interface. Updated once per sample, no I/O.

RT path: ``update()`` runs inside the 10 kHz loop. It uses floats, tuples and local variables only: no
logging, no pydantic, no numpy, no allocation beyond Python floats.

The controller realises the loop documented in ``discrete.py``. The adaptive laws (``control.laws``: the
MIT rule of Eqs. 15-16, MMST) subclass ``Irc`` and change kd and kt between samples; they are found by name
in ``control.laws.LAWS``.

The interface every controller offers the cycle and the command service (``Irc`` implements it):
    name, law (None for fixed gains), adaptive; kd, kt, u, saturated, y_m1, y_m2, eps1, eps2, e2
    update(y_um, y_d_um) -> u_v            RT path
    reset(y_um, u_v, y_d_um), take_over(other), set_gains(kd, kt)
    on_scan(freq_hz)                       feed-forward knowledge at start_scan (MMST schedules by it)
    status_fields() -> dict                what the law adds to status / telemetry (MMST: load_est_g)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mrairc_rt.control import kernels
from mrairc_rt.control.discrete import DiscreteDesign, Tf
from mrairc_rt.control.safe_set import SafeSet


class Iir:
    """Transposed direct-form II IIR filter, explicit state. ``step`` (RT path) is a kernel specialised to the
    filter's order (``control.kernels.iir``); the state is read and written through ``state``/``set_state``."""

    __slots__ = ("b", "a", "n", "step", "_get", "_set")

    def __init__(self, tf: Tf) -> None:
        b, a = list(tf.b), list(tf.a)
        n = max(len(a), len(b))
        b += [0.0] * (n - len(b))
        a += [0.0] * (n - len(a))
        if a[0] != 1.0:
            raise ValueError("a[0] must be 1")
        self.b = tuple(b)
        self.a = tuple(a)
        self.n = n - 1
        self.step, self._get, self._set = kernels.iir(self.b, self.a)

    @property
    def s(self) -> list[float]:
        """The state (a copy)."""
        return self._get()[0]

    @property
    def y(self) -> float:
        """The last output."""
        return self._get()[1]

    def same_filter(self, other: "Iir") -> bool:
        return self.a == other.a and self.b == other.b

    def copy_state(self, other: "Iir") -> None:
        self._set(*other._get())

    def reset_steady(self, x: float) -> None:
        """State of the filter resting at a constant input ``x`` (output = DC gain * x)."""
        b, a, n = self.b, self.a, self.n
        yss = x * sum(b) / sum(a)
        s = [0.0] * n
        acc = 0.0
        for i in range(n, 0, -1):
            acc += b[i] * x - a[i] * yss
            s[i - 1] = acc
        self._set(s, yss)


@dataclass(frozen=True)
class Limits:
    """Drive range and gain box. Gains are always kept inside; kt*kd additionally below kt_kd_max."""

    u_min_v: float = 0.0
    u_max_v: float = 100.0
    kd_min: float = 100.0
    kd_max: float = 20000.0
    kt_min: float = 10.0
    kt_max: float = 2000.0
    kt_kd_max: float = math.inf
    safe: SafeSet | None = None  # projection onto the computed stable set kt <= kt_limit(kd)


class Irc:
    """Standard IRC with fixed gains (Fig. 4). Also runs the reference models for monitoring, so the
    same telemetry (y_m1, y_m2, eps1, eps2) is available whichever controller is active."""

    name = "irc"
    law: str | None = None  # the adaptive law's registry name (control.laws); None = fixed gains
    adaptive = False
    #: the extra fields this controller reports in status / stats / telemetry blocks (status_fields keys)
    status_keys: tuple[str, ...] = ()
    __slots__ = ("dd", "lim", "ts_s", "d", "kd", "kt", "u", "y_track", "v", "e1", "e2", "y_m1", "y_m2",
                 "eps1", "eps2", "saturated", "_md", "_mt", "kd_init", "kt_init", "_md_step", "_mt_step", "_u_max",
                 "_u_min")

    def __init__(self, dd: DiscreteDesign, limits: Limits = Limits(), kd: float | None = None,
                 kt: float | None = None) -> None:
        self.dd = dd
        self.lim = limits
        self.ts_s = dd.ts_s
        self.d = dd.d
        self.kd_init = dd.kd0 if kd is None else float(kd)
        self.kt_init = dd.kt0 if kt is None else float(kt)
        self._md = Iir(dd.m_damp)
        self._mt = Iir(dd.m_track)
        self._md_step, self._mt_step = self._md.step, self._mt.step  # the filters' kernels (fixed per filter)
        self._u_max, self._u_min = limits.u_max_v, limits.u_min_v
        self.kd = self.kd_init
        self.kt = self.kt_init
        self.set_gains(kd=self.kd_init, kt=self.kt_init)
        self.reset(0.0, 0.0)

    # ---- offline helpers (not RT path) ------------------------------------------------------------------
    def set_gains(self, kd: float | None = None, kt: float | None = None) -> None:
        lim = self.lim
        for name, val, lo, hi in (("kd", kd, lim.kd_min, lim.kd_max), ("kt", kt, lim.kt_min, lim.kt_max)):
            if val is None:
                continue
            if not (isinstance(val, (int, float)) and math.isfinite(val) and lo <= val <= hi):
                raise ValueError(f"{name}={val!r} outside its bounds [{lo:g}, {hi:g}]")
        kd_ = self.kd if kd is None else float(kd)
        kt_ = self.kt if kt is None else float(kt)
        if kd_ * kt_ > lim.kt_kd_max:
            raise ValueError(f"kt*kd = {kd_ * kt_:.4g} exceeds the stability bound {lim.kt_kd_max:.4g}")
        if lim.safe is not None and not lim.safe.contains(kd_, kt_):
            raise ValueError(f"(kd={kd_:.6g}, kt={kt_:.6g}) is outside the stable set of the load envelope "
                             f"(kd in [{lim.safe.kd_min:.4g}, {lim.safe.kd_max:.4g}], "
                             f"kt <= {lim.safe.kt_limit(kd_):.4g} at this kd)")
        self.kd, self.kt = kd_, kt_

    def reset(self, y_um: float, u_v: float, y_d_um: float | None = None) -> None:
        """Bumpless start from rest at measurement ``y_um`` with the drive at ``u_v``: the integrator
        states are set so that the next output continues from ``u_v`` with zero rate (v = 0)."""
        self.u = float(u_v)
        self.y_track = -(y_um + self.d * u_v)
        self.v = 0.0
        self.e2 = 0.0 if y_d_um is None else y_d_um - y_um
        self.e1 = self.y_track - y_um
        self._md.reset_steady(self.y_track)
        self._mt.reset_steady(y_um if y_d_um is None else y_d_um)
        self.y_m1 = self._md.y
        self.y_m2 = self._mt.y
        self.eps1 = y_um - self.y_m1
        self.eps2 = y_um - self.y_m2
        self.saturated = False

    def take_over(self, other: "Irc") -> None:
        """Bumpless switch: continue from another controller's loop and reference-model states."""
        self.u = other.u
        self.y_track = other.y_track
        self.v, self.e1, self.e2 = other.v, other.e1, other.e2
        for mine, theirs in ((self._md, other._md), (self._mt, other._mt)):
            if mine.same_filter(theirs):
                mine.copy_state(theirs)
        self.y_m1, self.y_m2, self.eps1, self.eps2 = other.y_m1, other.y_m2, other.eps1, other.eps2
        self.saturated = other.saturated

    def _project(self, kd: float, kt: float) -> tuple[float, float]:
        """RT path. Projection onto the box, then onto kt*kd <= kt_kd_max, then onto the computed stable set
        (kt gives way: it is the slower loop)."""
        lim = self.lim
        if kd > lim.kd_max:
            kd = lim.kd_max
        elif kd < lim.kd_min:
            kd = lim.kd_min
        if kt > lim.kt_max:
            kt = lim.kt_max
        elif kt < lim.kt_min:
            kt = lim.kt_min
        if kt * kd > lim.kt_kd_max:
            kt = lim.kt_kd_max / kd
        safe = lim.safe
        if safe is not None:
            if kd > safe.kd_max:
                kd = safe.kd_max
            elif kd < safe.kd_min:
                kd = safe.kd_min
            ktl = safe.kt_limit(kd)
            if kt > ktl:
                kt = ktl
        return kd, kt

    def on_scan(self, freq_hz: float) -> None:
        """A scan at ``freq_hz`` starts (feed-forward knowledge the instrument has). Fixed gains: nothing."""

    def status_fields(self) -> dict:
        return {}

    # ---- RT path ----------------------------------------------------------------------------------------------
    def update(self, y_um: float, y_d_um: float) -> float:
        """RT path. One sample of the IRC law; returns the drive voltage u_v to write."""
        ts = self.ts_s
        e2 = y_d_um - y_um
        yt0 = self.y_track
        u0 = self.u
        yt = yt0 + ts * self.kt * e2
        v = yt + y_um + self.d * u0
        u = u0 + ts * self.kd * v
        # conditional integration: while the drive is at a limit, the tracking integrator is held only when
        # the error pushes further into that limit (holding it regardless latches the drive at the rail)
        if u > self._u_max:
            u = self._u_max
            self.saturated = True
            if e2 > 0.0:
                yt = yt0
        elif u < self._u_min:
            u = self._u_min
            self.saturated = True
            if e2 < 0.0:
                yt = yt0
        else:
            self.saturated = False
        self.y_track = yt
        self.u = u
        self.v = v
        self.e2 = e2
        self.e1 = yt - y_um
        ym1 = self._md_step(yt)
        ym2 = self._mt_step(y_d_um)
        self.y_m1 = ym1
        self.y_m2 = ym2
        self.eps1 = y_um - ym1
        self.eps2 = y_um - ym2
        return u
