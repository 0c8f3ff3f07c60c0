"""Stage files: the identified models of one stage at several loads, and the load family built from them
(what the design, the safe set, the MMST load bank, the schedule and the SIL use; docs/method.md section 6).

A stage file is YAML validated by ``StageFile`` (pydantic, ``extra="forbid"``):

    name: example-500hz
    description: ...
    nominal_load_g: 0            # the design model's load (one of loads)
    loads:                       # >= 1 identified models (>= 3 from `mrairc-rt identify`)
      - load_g: 0
        model: {sigma2: ..., xi: ..., wn_rad_s: ...}      # or {b0, a1, a0} (Eq. 1's form)
        fit: {fit_percent: ..., ci95: {...}, band_hz: [lo, hi], ...}   # information only
        modes: [{freq_hz, xi, dc_gain}, ...]                # higher modes fitted at this load (information)
    family: {frequency: mass, frequency_of: natural, damping: loglinear}
    extra_modes: [{freq_hz: 1400, xi: 0.01, dc_gain: 0.03}]  # higher modes the SIL emulates when this file is
                                                              # its true stage (hal.sil.stage_file)
    provenance: {...}            # free-form: how it was made

Offline code (not RT path).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from mrairc_rt.plant.family import MAX_LOAD_G, LoadFamily
from mrairc_rt.plant.models import SecondOrderModel


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ModelSpec(_Strict):
    """A second-order model, by (sigma2, xi, wn_rad_s) or by Eq. 1's coefficients (b0, a1, a0)."""

    sigma2: float | None = Field(None, gt=0)
    xi: float | None = Field(None, ge=0, lt=5)
    wn_rad_s: float | None = Field(None, gt=0)
    b0: float | None = Field(None, gt=0)
    a1: float | None = Field(None, ge=0)
    a0: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _one_form(self) -> "ModelSpec":
        a = [self.sigma2, self.xi, self.wn_rad_s]
        b = [self.b0, self.a1, self.a0]
        if all(x is not None for x in a) == all(x is not None for x in b) or (
                any(x is not None for x in a) and any(x is not None for x in b)):
            raise ValueError("give either all of sigma2, xi, wn_rad_s or all of b0, a1, a0")
        return self

    def model(self) -> SecondOrderModel:
        if self.sigma2 is not None:
            return SecondOrderModel(self.sigma2, self.xi, self.wn_rad_s)
        return SecondOrderModel.from_coefficients(self.b0, self.a1, self.a0)

    @classmethod
    def of(cls, m: SecondOrderModel) -> "ModelSpec":
        return cls(sigma2=float(m.sigma2), xi=float(m.xi), wn_rad_s=float(m.wn_rad_s))


class ModeSpec(_Strict):
    """A higher resonant mode in parallel: dc_gain * wn^2 / (s^2 + 2 xi wn s + wn^2), wn = 2 pi freq_hz. The
    sign of dc_gain is the mode's residue sign (negative for a non-collocated mode)."""

    freq_hz: float = Field(gt=0, le=1e6)
    xi: float = Field(gt=0, lt=1)
    dc_gain: float

    @model_validator(mode="after")
    def _nonzero(self) -> "ModeSpec":
        if not (math.isfinite(self.dc_gain) and self.dc_gain != 0):
            raise ValueError("dc_gain must be finite and non-zero")
        return self


class FitInfo(_Strict):
    """How a load's model was obtained (information only: never used by the controller)."""

    fit_percent: float | None = None  # 100 (1 - ||G - G_fit|| / ||G - mean(G)||) over the fit band
    ci95: dict[str, tuple[float, float]] | None = None  # 95 % confidence intervals (sigma2, xi, wn_rad_s, ...)
    band_hz: tuple[float, float] | None = None
    n_bins: int | None = None
    residual_um_per_v: float | None = None  # the static term of the modes above the band (fitted beside)
    peak_hz: float | None = None
    peak_db: float | None = None
    source: str = ""
    stage_time_s: float | None = None  # of the sweep, when from a sweep


class LoadEntry(_Strict):
    load_g: float = Field(ge=0, le=MAX_LOAD_G)
    model: ModelSpec
    fit: FitInfo | None = None
    modes: tuple[ModeSpec, ...] = ()


class FamilySpec(_Strict):
    """How models between the identified loads are interpolated (``plant.family.LoadFamily``)."""

    frequency: Literal["mass", "linear"] = "mass"
    frequency_of: Literal["natural", "peak"] = "natural"
    damping: Literal["loglinear", "linear", "peak_db"] = "loglinear"


class StageFile(_Strict):
    name: str = Field(min_length=1)
    description: str = ""
    nominal_load_g: float = Field(0.0, ge=0, le=MAX_LOAD_G)
    loads: tuple[LoadEntry, ...] = Field(min_length=1)
    family: FamilySpec = FamilySpec()
    extra_modes: tuple[ModeSpec, ...] = ()
    provenance: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self) -> "StageFile":
        loads = [e.load_g for e in self.loads]
        if len(set(loads)) != len(loads):
            raise ValueError(f"loads: each load at most once, got {loads}")
        if self.nominal_load_g not in loads:
            raise ValueError(f"nominal_load_g={self.nominal_load_g:g} is not one of the identified loads {loads}")
        self.load_family().check_envelope()  # raises (naming the load) if the family leaves [0, MAX_LOAD_G]
        return self

    # ---- use --------------------------------------------------------------------------------------------
    def models(self) -> dict[float, SecondOrderModel]:
        return {e.load_g: e.model.model() for e in sorted(self.loads, key=lambda e: e.load_g)}

    def load_family(self) -> LoadFamily:
        f = self.family
        return LoadFamily(list(self.models().items()), frequency=f.frequency, frequency_of=f.frequency_of,
                          damping=f.damping)

    def nominal(self) -> SecondOrderModel:
        return self.models()[self.nominal_load_g]

    def loads_g(self) -> list[float]:
        return sorted(e.load_g for e in self.loads)


def load_stage_file(path: str | Path) -> StageFile:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"stage file not found: {p}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p}: a stage file's top level must be a mapping")
    return StageFile.model_validate(data)


def dump_stage_file(sf: StageFile, header: str = "") -> str:
    """YAML text of a stage file (round-trips through ``StageFile.model_validate``)."""
    d = sf.model_dump(mode="json", exclude_none=True)
    for e in d["loads"]:
        if not e.get("modes"):
            e.pop("modes", None)
    body = yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=110)
    head = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    return head + body


def write_stage_file(path: str | Path, sf: StageFile, header: str = "") -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(dump_stage_file(sf, header))
    return p
