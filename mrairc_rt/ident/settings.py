"""``ident``: the identification's settings (pydantic, ``extra="forbid"``; a section of ``mrairc_rt.config.Config``,
and what the live ``identify`` command of the daemon uses). Every choice where the paper is silent is here;
docs/method.md section 6 explains the defaults."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from mrairc_rt.plant.stagefile import FamilySpec


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ExcitationSettings(_Strict):
    kind: Literal["multisine", "sweep"] = "multisine"
    f_lo_hz: float = Field(5.0, gt=0)
    f_hi_hz: float = Field(4000.0, gt=0)
    #: peak drive deviation from the operating point, V (the paper's sweep: 0.2 V); reduced to keep the predicted
    #: displacement inside the stroke (``stroke_margin_um``) on the prior model
    amplitude_v: float = Field(1.0, gt=0, le=50)
    duration_s: float = Field(8.0, gt=0, le=600)  # sweep length; multisine: duration_s / period_s periods
    period_s: float = Field(1.0, gt=0, le=60)  # multisine period = frequency resolution 1/period_s
    lines: Literal["linear", "log"] = "linear"
    lines_per_decade: int = Field(100, ge=5, le=10000)
    fade_s: float = Field(0.02, ge=0, le=1)
    crest_iterations: int = Field(30, ge=0, le=1000)

    @model_validator(mode="after")
    def _band(self) -> "ExcitationSettings":
        if not self.f_lo_hz < self.f_hi_hz:
            raise ValueError("need f_lo_hz < f_hi_hz")
        if self.kind == "multisine" and self.duration_s < 2 * self.period_s:
            raise ValueError("a multisine needs duration_s >= 2 period_s (the first period is discarded)")
        return self


class FitSettings(_Strict):
    band_hz: tuple[float, float] | None = None  # None = automatic (below the next anti-resonance or mode)
    residual: bool = True  # fit a static term for the modes above the band beside the first mode
    rel_floor: float = Field(0.01, gt=0, le=1)
    min_prominence_db: float = Field(0.5, ge=0)
    band_next_frac: float = Field(0.5, gt=0, le=1)
    band_max_ratio: float = Field(3.0, gt=1)
    max_modes: int = Field(4, ge=0, le=20)  # modal fit for the emulator: 0 = off
    modal_prominence_db: float = Field(3.0, ge=0)


class IdentConfig(_Strict):
    excitation: ExcitationSettings = ExcitationSettings()
    #: operating point: u0_v if given, else offset_um on the prior model's DC gain, else the middle of the drive
    u0_v: float | None = None
    offset_um: float | None = Field(None, ge=0)
    ramp_s: float = Field(0.2, ge=0, le=10)
    settle_s: float = Field(0.3, ge=0, le=60)
    tail_s: float = Field(0.1, ge=0, le=10)
    stroke_margin_um: float = Field(2.0, ge=0)
    #: closed loop with a low-gain IRC (the reference as instrument): kd = irc_kd_fraction x Eq. 6's, kt = irc_kt
    closed_loop: bool = False
    irc_kd_fraction: float = Field(0.2, gt=0, le=1)
    irc_kt: float = Field(20.0, gt=0)
    coherence_min: float = Field(0.9, ge=0, le=1)
    segment_s: float = Field(1.0, gt=0)  # sweep: Welch segment (resolution 1/segment_s)
    overlap: float = Field(0.5, ge=0, lt=1)
    fit: FitSettings = FitSettings()
    family: FamilySpec = FamilySpec()
