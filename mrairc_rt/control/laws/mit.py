"""The MIT-rule laws of the paper (Eqs. 12-16): ``paper`` (Eqs. 15-16 as printed) and ``normalized`` (the
exact sensitivity, normalised steps, projection onto the all-load stable set).

Sign convention of the adaptation gains is the paper's: ``kd_dot = gamma_d * eps1 * s_d`` with the
published gamma_d < 0 (Eq. 20). The paper's Eq. 14 gives dy/dkd the wrong sign (it is ~ +F_d[e1] at low
frequency, not -F_d[e1]); its negative adaptation gains undo that, so -gamma_d > 0 is the MIT-rule step
size. See docs/method.md.

* ``paper``: Eqs. 15-16 as printed: s_d = F_d[e1], e1 = y_track - y; s_t = kd * F_t0[e2].
  No normalisation. Taken with the Eq. 20 gains it diverges on the heavily damped 1000 g stage.
* ``normalized``: the exact sensitivity of the implemented loop, s_d = F_d[v] (v is the damping
  integrator's input y_track + y + d*u), normalised gradient steps
      kd_dot = gamma_d * eps1 * s_d / (1 + s_d^2 / rho_d^2)   (same for kt with rho_t),
  so the step is bounded whatever the excitation, and parameter projection onto the configured box and
  onto the all-load stable set. Adaptation also freezes while the drive is saturated.
"""

from __future__ import annotations

import dataclasses
import math

from mrairc_rt.control.discrete import DiscreteDesign
from mrairc_rt.control.irc import Iir, Irc, Limits
from mrairc_rt.control.laws.base import AdaptiveIrc, MraircParams


class Mrairc(AdaptiveIrc):
    """MRAIRC (Fig. 5): the IRC law with kd, kt adapted by the MIT rule (laws ``normalized`` and ``paper``)."""

    __slots__ = ("_fd", "_ft", "s_d", "s_t", "_exact", "_inv_rd2", "_inv_rt2")

    def __init__(self, dd: DiscreteDesign, params: MraircParams = MraircParams(), limits: Limits = Limits(),
                 kd: float | None = None, kt: float | None = None) -> None:
        self._fd = Iir(dd.f_damp)
        self._ft = Iir(dd.f_track0)
        self._exact = params.law == "normalized"
        self._inv_rd2 = 0.0 if math.isinf(params.rho_d) else 1.0 / params.rho_d**2
        self._inv_rt2 = 0.0 if math.isinf(params.rho_t) else 1.0 / params.rho_t**2
        self.s_d = 0.0
        self.s_t = 0.0
        super().__init__(dd, params, limits, kd, kt)

    @property
    def law(self) -> str:
        return self.p.law

    def reset(self, y_um: float, u_v: float, y_d_um: float | None = None) -> None:
        super().reset(y_um, u_v, y_d_um)
        self._fd.reset_steady(self.v if self._exact else self.e1)
        self._ft.reset_steady(self.e2)
        self.s_d = self._fd.y
        self.s_t = self.kd * self._ft.y

    def take_over(self, other: Irc) -> None:
        super().take_over(other)
        if isinstance(other, Mrairc) and other._exact == self._exact and other._fd.a == self._fd.a:
            for mine, theirs in ((self._fd, other._fd), (self._ft, other._ft)):
                mine.copy_state(theirs)
        else:
            self._fd.reset_steady(self.v if self._exact else self.e1)
            self._ft.reset_steady(self.e2)
        self.kd, self.kt = other.kd, other.kt

    # ---- RT path ----------------------------------------------------------------------------------------------
    def update(self, y_um: float, y_d_um: float) -> float:
        """RT path. The IRC law, then one MIT-rule step of kd and kt (Eqs. 15-16)."""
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
            kd, kt = self._project(kd, kt)
            if kd == kd and kt == kt:  # NaN guard: never let a NaN into the gains
                self.kd = kd
                self.kt = kt
        return u


def build_normalized(ctx, settings=None, kd: float | None = None, kt: float | None = None) -> Mrairc:
    """Law registry builder: the MIT rule with the exact sensitivity, normalisation and projection."""
    return Mrairc(ctx.dd, dataclasses.replace(ctx.params, law="normalized"), ctx.limits, kd=kd, kt=kt)


def build_paper(ctx, settings=None, kd: float | None = None, kt: float | None = None) -> Mrairc:
    """Law registry builder: Eqs. 15-16 as printed (the configured limits still apply)."""
    return Mrairc(ctx.dd, dataclasses.replace(ctx.params, law="paper"), ctx.limits, kd=kd, kt=kt)
