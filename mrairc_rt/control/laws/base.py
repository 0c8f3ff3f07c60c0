"""What every adaptive law shares: the adaptation parameters of the MIT rule (also reported by the other laws),
the run/freeze/reset switch, the telemetry a law adds. Offline except where marked RT path."""

from __future__ import annotations

import math
from dataclasses import dataclass

from mrairc_rt.control.discrete import DiscreteDesign
from mrairc_rt.control.irc import Irc, Limits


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


class AdaptiveIrc(Irc):
    """An IRC whose kd, kt a law changes between samples. Subclasses implement ``update`` (RT path)."""

    name = "mrairc"
    adaptive = True
    __slots__ = ("p", "adapting")

    def __init__(self, dd: DiscreteDesign, params: MraircParams, limits: Limits, kd: float | None = None,
                 kt: float | None = None) -> None:
        self.p = params
        self.adapting = True
        super().__init__(dd, limits, kd, kt)

    def reset_gains(self) -> None:
        """Gains back to their initial values (``adapt reset``)."""
        self.kd, self.kt = self.kd_init, self.kt_init
