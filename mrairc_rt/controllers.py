"""IRC and MRAIRC controllers: one implementation of each law, updated once per sample, no I/O.

RT path: ``update()`` of both classes runs inside the 10 kHz loop. It uses floats, tuples and local
variables only: no logging, no pydantic, no numpy, no allocation beyond Python floats.

Both controllers realise the loop documented in ``discrete.py``; MRAIRC adds the reference models and
the adaptation of kd and kt (Eqs. 15-16, MIT rule). Sign convention of the adaptation gains is the
paper's: ``kd_dot = gamma_d * eps1 * s_d`` with the published gamma_d < 0 (Eq. 20). The paper's Eq. 14
gives dy/dkd the wrong sign (it is ~ +F_d[e1] at low frequency, not -F_d[e1]); its negative adaptation
gains undo that, so -gamma_d > 0 is the MIT-rule step size. See docs/method.md.

Law variants (``MraircParams.law``):
* ``paper``: Eqs. 15-16 as printed: s_d = F_d[e1], e1 = y_track - y; s_t = kd * F_t0[e2].
  No normalisation. Taken with the Eq. 20 gains it diverges on the heavily damped 1000 g stage.
* ``normalized`` (default): the exact sensitivity of the implemented loop, s_d = F_d[v] (v is the damping
  integrator's input y_track + y + d*u), normalised gradient steps
      kd_dot = gamma_d * eps1 * s_d / (1 + s_d^2 / rho_d^2)   (same for kt with rho_t),
  so the step is bounded whatever the excitation, and parameter projection onto the configured box and
  onto kt*kd <= kt_kd_max (the Routh-Hurwitz set of Eq. 7, scaled by a margin).
Adaptation also freezes while the drive is saturated (the gradient is meaningless there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mrairc_rt.discrete import DiscreteDesign, Tf
from mrairc_rt.safe_set import SafeSet


class Iir:
    """Transposed direct-form II IIR filter, explicit state. RT path."""

    __slots__ = ("b", "a", "s", "n", "y")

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
        self.s = [0.0] * max(self.n, 1)
        self.y = 0.0

    def reset_steady(self, x: float) -> None:
        """State of the filter resting at a constant input ``x`` (output = DC gain * x)."""
        b, a, n = self.b, self.a, self.n
        yss = x * sum(b) / sum(a)
        s = self.s
        acc = 0.0
        for i in range(n, 0, -1):
            acc += b[i] * x - a[i] * yss
            s[i - 1] = acc
        self.y = yss

    def step(self, x: float) -> float:
        b = self.b
        a = self.a
        s = self.s
        y = b[0] * x + s[0]
        n = self.n
        for i in range(1, n):
            s[i - 1] = b[i] * x - a[i] * y + s[i]
        s[n - 1] = b[n] * x - a[n] * y
        self.y = y
        return y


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
    __slots__ = ("dd", "lim", "ts_s", "d", "kd", "kt", "u", "y_track", "v", "e1", "e2", "y_m1", "y_m2",
                 "eps1", "eps2", "saturated", "_md", "_mt", "kd_init", "kt_init")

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
            if mine.a == theirs.a and mine.b == theirs.b:
                mine.s[:] = theirs.s
                mine.y = theirs.y
        self.y_m1, self.y_m2, self.eps1, self.eps2 = other.y_m1, other.y_m2, other.eps1, other.eps2
        self.saturated = other.saturated

    # ---- RT path ----------------------------------------------------------------------------------------------
    def update(self, y_um: float, y_d_um: float) -> float:
        """One sample of the IRC law; returns the drive voltage u_v to write."""
        ts = self.ts_s
        e2 = y_d_um - y_um
        yt = self.y_track + ts * self.kt * e2
        v = yt + y_um + self.d * self.u
        u = self.u + ts * self.kd * v
        lim = self.lim
        # conditional integration: while the drive is at a limit, the tracking integrator is held only when
        # the error pushes further into that limit (holding it regardless latches the drive at the rail)
        if u > lim.u_max_v:
            u = lim.u_max_v
            self.saturated = True
            if e2 > 0.0:
                yt = self.y_track
        elif u < lim.u_min_v:
            u = lim.u_min_v
            self.saturated = True
            if e2 < 0.0:
                yt = self.y_track
        else:
            self.saturated = False
        self.y_track = yt
        self.u = u
        self.v = v
        self.e2 = e2
        self.e1 = yt - y_um
        ym1 = self._md.step(yt)
        ym2 = self._mt.step(y_d_um)
        self.y_m1 = ym1
        self.y_m2 = ym2
        self.eps1 = y_um - ym1
        self.eps2 = y_um - ym2
        return u


@dataclass(frozen=True)
class MraircParams:
    law: str = "normalized"  # "paper" | "normalized"
    gamma_d: float = -8.4e9  # Eq. 20
    gamma_t: float = -1.2e9  # Eq. 20
    rho_d: float = 4.6e-5  # normalisation scale of s_d; inf = no normalisation
    rho_t: float = 5.6e-4  # normalisation scale of s_t; inf = no normalisation
    freeze_when_saturated: bool = True

    def __post_init__(self) -> None:
        if self.law not in ("paper", "normalized"):
            raise ValueError(f"law must be 'paper' or 'normalized', got {self.law!r}")
        for name in ("gamma_d", "gamma_t"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        for name in ("rho_d", "rho_t"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")


class Mrairc(Irc):
    """MRAIRC (Fig. 5): the IRC law with kd, kt adapted by the MIT rule."""

    name = "mrairc"
    __slots__ = ("p", "_fd", "_ft", "s_d", "s_t", "adapting", "_exact", "_inv_rd2", "_inv_rt2")

    def __init__(self, dd: DiscreteDesign, params: MraircParams = MraircParams(), limits: Limits = Limits(),
                 kd: float | None = None, kt: float | None = None) -> None:
        self.p = params
        self._fd = Iir(dd.f_damp)
        self._ft = Iir(dd.f_track0)
        self._exact = params.law == "normalized"
        self._inv_rd2 = 0.0 if math.isinf(params.rho_d) else 1.0 / params.rho_d**2
        self._inv_rt2 = 0.0 if math.isinf(params.rho_t) else 1.0 / params.rho_t**2
        self.adapting = True
        self.s_d = 0.0
        self.s_t = 0.0
        super().__init__(dd, limits, kd, kt)

    def reset(self, y_um: float, u_v: float, y_d_um: float | None = None) -> None:
        super().reset(y_um, u_v, y_d_um)
        self._fd.reset_steady(self.v if self._exact else self.e1)
        self._ft.reset_steady(self.e2)
        self.s_d = self._fd.y
        self.s_t = self.kd * self._ft.y

    def take_over(self, other: Irc) -> None:
        super().take_over(other)
        if isinstance(other, Mrairc) and other._exact == self._exact:
            self._fd.s[:] = other._fd.s
            self._ft.s[:] = other._ft.s
        else:
            self._fd.reset_steady(self.v if self._exact else self.e1)
            self._ft.reset_steady(self.e2)
        self.kd, self.kt = other.kd, other.kt

    def reset_gains(self) -> None:
        self.kd, self.kt = self.kd_init, self.kt_init

    # ---- RT path ----------------------------------------------------------------------------------------------
    def update(self, y_um: float, y_d_um: float) -> float:
        u = Irc.update(self, y_um, y_d_um)
        s_d = self._fd.step(self.v if self._exact else self.e1)
        s_t0 = self._ft.step(self.e2)
        kd = self.kd
        s_t = kd * s_t0
        self.s_d = s_d
        self.s_t = s_t
        if self.adapting and not (self.saturated and self.p.freeze_when_saturated):
            p = self.p
            ts = self.ts_s
            kd += ts * p.gamma_d * self.eps1 * s_d / (1.0 + s_d * s_d * self._inv_rd2)
            kt = self.kt + ts * p.gamma_t * self.eps2 * s_t / (1.0 + s_t * s_t * self._inv_rt2)
            lim = self.lim
            # projection onto the box, then onto kt*kd <= kt_kd_max (kt gives way: it is the slower loop)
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
            if kd == kd and kt == kt:  # NaN guard: never let a NaN into the gains
                self.kd = kd
                self.kt = kt
        return u
