"""Piezo-stage physics for the software-in-the-loop emulator: a pure step function of explicit state.

The linear part is the second-order model of the present load (paper Eq. 2), discretised by exact
zero-order hold at the loop period, with state (y_um, ydot_um_s) so that a live load change keeps the
physical position and velocity continuous. Optional, all off by default (deterministic and ideal):

* extra (unmodelled) resonant modes in parallel: G_i(s) = g_i wn_i^2 / (s^2 + 2 xi_i wn_i s + wn_i^2);
* Bouc-Wen rate-independent hysteresis on the drive voltage (the paper's named future work),
  u_eff = u - h with dh = alpha*du - beta*|du|*h - gamma*du*|h| (n = 1);
* white sensor noise (nm RMS) from a seeded RNG.

``step`` and ``measure`` are RT path: floats and local variables only, no allocation beyond floats.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from collections.abc import Callable

from mrairc_rt.plant.models import SecondOrderModel, zoh_second_order


@dataclass(frozen=True)
class ExtraMode:
    freq_hz: float
    xi: float = 0.02
    dc_gain: float = 0.02  # um/V, added in parallel to the main mode


@dataclass(frozen=True)
class BoucWen:
    alpha: float = 0.25
    beta: float = 0.02  # 1/V
    gamma: float = 0.005  # 1/V




class PiezoStage:
    """State and one-sample step of the emulated stage (volts at the piezo in, micrometres out).

    ``family`` (load in g -> model of the main mode) makes the load settable live (``set_load``); it is what
    the SIL driver (``hal.drivers.sil``) is given as its plant."""

    __slots__ = ("ts_s", "model", "_m", "x1", "x2", "_extra", "_xe", "_bw", "h_v", "_u_last",
                 "_noise_um", "_rng", "_gauss", "family", "load_g", "_modes")

    def __init__(self, model: SecondOrderModel | None, ts_s: float, extra_modes: tuple[ExtraMode, ...] = (),
                 hysteresis: BoucWen | None = None, noise_nm_rms: float = 0.0, seed: int = 0,
                 family: Callable[[float], SecondOrderModel] | None = None, load_g: float = 0.0) -> None:
        self.family = family
        if model is None:
            if family is None:
                raise ValueError("PiezoStage needs a model or a family")
            model = family(load_g)  # validates the load
        self.load_g = float(load_g)
        if not (ts_s > 0 and math.isfinite(ts_s)):
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        if not (noise_nm_rms >= 0 and math.isfinite(noise_nm_rms)):
            raise ValueError(f"noise_nm_rms must be >= 0, got {noise_nm_rms}")
        self.ts_s = ts_s
        self.x1 = 0.0
        self.x2 = 0.0
        self.set_model(model)
        self._extra = [zoh_second_order(e.dc_gain * (2 * math.pi * e.freq_hz) ** 2,
                                        2 * e.xi * 2 * math.pi * e.freq_hz, (2 * math.pi * e.freq_hz) ** 2, ts_s)
                       for e in extra_modes]
        self._xe = [[0.0, 0.0] for _ in extra_modes]
        self._modes = tuple(zip(self._xe, self._extra))  # (state, ZOH coefficients) per extra mode
        self._bw = hysteresis
        self.h_v = 0.0
        self._u_last = 0.0
        self._noise_um = noise_nm_rms * 1e-3
        self._rng = random.Random(seed)
        self._gauss = self._rng.gauss

    def set_model(self, model: SecondOrderModel) -> None:
        """Change the linear dynamics (e.g. a new load); position and velocity stay continuous."""
        self.model = model
        self._m = zoh_second_order(model.sigma2, 2 * model.xi * model.wn_rad_s, model.wn_rad_s**2, self.ts_s)

    def set_load(self, load_g: float) -> None:
        """Change the load live (between samples): the main mode becomes ``family(load_g)``."""
        if self.family is None:
            raise ValueError("this stage has no load family: its load cannot be changed")
        model = self.family(load_g)  # validates the load
        self.set_model(model)
        self.load_g = float(load_g)

    @property
    def y_true_um(self) -> float:
        """Noise-free displacement (for tests and simulation logs, not the control path)."""
        return self.x1 + sum(x[0] for x in self._xe)

    def settle_at(self, u_v: float) -> None:
        """Put every state at the equilibrium for a constant drive ``u_v`` (no hysteresis memory)."""
        self.h_v = 0.0
        self._u_last = u_v
        self.x1 = self.model.dc_gain * u_v
        self.x2 = 0.0
        for xe, a in zip(self._xe, self._extra):
            # equilibrium of x = A x + B u: x1 = b1 u / (1 - a11 - a12 a21/(1-a22)) solved generally
            a11, a12, a21, a22, b1, b2 = a
            det = (1 - a11) * (1 - a22) - a12 * a21
            xe[0] = ((1 - a22) * b1 + a12 * b2) * u_v / det
            xe[1] = (a21 * b1 + (1 - a11) * b2) * u_v / det

    # ---- RT path -------------------------------------------------------------------------------
    def step(self, u_v: float) -> None:
        """RT path. Advance one sample with ``u_v`` held (ZOH) over it."""
        bw = self._bw
        if bw is not None:
            du = u_v - self._u_last
            self._u_last = u_v
            h = self.h_v
            h += bw.alpha * du - bw.beta * abs(du) * h - bw.gamma * du * abs(h)
            self.h_v = h
            u_v = u_v - h
        a11, a12, a21, a22, b1, b2 = self._m
        x1 = self.x1
        x2 = self.x2
        self.x1 = a11 * x1 + a12 * x2 + b1 * u_v
        self.x2 = a21 * x1 + a22 * x2 + b2 * u_v
        if self._extra:
            for xe, (a11, a12, a21, a22, b1, b2) in self._modes:
                e1 = xe[0]
                e2 = xe[1]
                xe[0] = a11 * e1 + a12 * e2 + b1 * u_v
                xe[1] = a21 * e1 + a22 * e2 + b2 * u_v

    def measure(self) -> float:
        """RT path. Displacement the sensor sees now, um (noise included when configured)."""
        y = self.x1
        if self._xe:
            for xe in self._xe:
                y += xe[0]
        if self._noise_um:
            y += self._gauss(0.0, self._noise_um)
        return y
