"""Configuration: pydantic models (``extra="forbid"``) loaded from YAML, and the builders that turn them
into the plain objects the RT path uses. Validation happens here, at load/command time, never per tick.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from hal.converters import ChainSpec
from hal.models import EQ1, SecondOrderModel
from hal.presets import MAX_LOAD_G, LoadRule
from hal.stage import BoucWen, ExtraMode

#: environment variable naming the configs directory (overrides the lookup below)
CONFIG_DIR_ENV = "MRAIRC_CONFIG_DIR"
#: installed package (wheel): the top-level configs/ is shipped as package data under mrairc_rt/configs
#: (pyproject.toml, [tool.setuptools] package-dir), so there is one copy of the files, never two
_PACKAGE_CONFIGS = Path(__file__).resolve().parent / "configs"
#: source checkout / editable install: configs/ next to the package
_SOURCE_CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def config_dir() -> Path:
    """The configs directory: ``$MRAIRC_CONFIG_DIR`` if set, else the package's own (installed wheel), else
    the source tree's ``configs/``. Raises FileNotFoundError saying what to set when there is none."""
    env = os.environ.get(CONFIG_DIR_ENV)
    if env:
        p = Path(env).expanduser()
        if not p.is_dir():
            raise FileNotFoundError(f"{CONFIG_DIR_ENV}={env!r} is not a directory (it must name the directory "
                                    f"holding default.yaml and schedule.yaml)")
        return p.resolve()
    for p in (_PACKAGE_CONFIGS, _SOURCE_CONFIGS):
        if (p / "default.yaml").is_file():
            return p
    raise FileNotFoundError(f"no mrairc-rt configs directory: looked in {_PACKAGE_CONFIGS} (installed package) "
                            f"and {_SOURCE_CONFIGS} (source checkout); set {CONFIG_DIR_ENV}=/path/to/configs "
                            f"or pass --config FILE")


try:  # as found at import (the functions below look again, so a later MRAIRC_CONFIG_DIR is honoured)
    CONFIG_DIR = config_dir()
except FileNotFoundError:
    CONFIG_DIR = _PACKAGE_CONFIGS
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ModelSpec(Strict):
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


class LoadRuleConfig(Strict):
    dc_gain: float = Field(EQ1.dc_gain, gt=0)
    f0_hz: float = Field(205.0, gt=0)
    peak0_db: float = 18.5
    f1_hz: float = Field(98.4, gt=0)
    peak1_db: float = -1.73
    m1_g: float = Field(1000.0, gt=0)

    @model_validator(mode="after")
    def _order(self) -> "LoadRuleConfig":
        if not self.f1_hz < self.f0_hz:
            raise ValueError("f1_hz must be below f0_hz (a load lowers the resonance)")
        dc_db = 20 * math.log10(self.dc_gain)
        for name in ("peak0_db", "peak1_db"):
            if not getattr(self, name) > dc_db:
                raise ValueError(f"{name}={getattr(self, name)} dB must lie above the DC gain ({dc_db:.2f} dB): a "
                                 "second-order model with a lower peak does not exist")
        return self

    def rule(self) -> LoadRule:
        return LoadRule(**self.model_dump())


class PresetConfig(Strict):
    load_g: float = Field(ge=0, le=MAX_LOAD_G)
    model: ModelSpec | None = None  # explicit parameters; None = from the load rule


class StageConfig(Strict):
    """The emulated stage's plants: explicit presets, and the rule for every other load."""

    rule: LoadRuleConfig = LoadRuleConfig()
    presets: tuple[PresetConfig, ...] = (PresetConfig(load_g=0.0, model=ModelSpec(b0=1.198e6, a1=110.0, a0=1.673e6)),
                                         PresetConfig(load_g=200.0), PresetConfig(load_g=400.0),
                                         PresetConfig(load_g=800.0), PresetConfig(load_g=1000.0))

    def explicit_models(self) -> dict[float, SecondOrderModel]:
        return {p.load_g: p.model.model() for p in self.presets if p.model is not None}

    def model_for(self, load_g: float) -> SecondOrderModel:
        m = self.explicit_models().get(float(load_g))
        return m if m is not None else self.rule.rule().model(load_g)

    def preset_loads(self) -> list[float]:
        return sorted(p.load_g for p in self.presets)


class ChainConfig(Strict):
    dac_bits: int = Field(16, ge=2, le=32)
    dac_min_v: float = 0.0
    dac_max_v: float = 10.0
    amp_gain: float = Field(10.0, gt=0)
    adc_bits: int = Field(16, ge=2, le=32)
    adc_min_v: float = 0.0
    adc_max_v: float = 10.0
    sensor_um_per_v: float = Field(10.0, gt=0)

    def spec(self) -> ChainSpec:
        return ChainSpec(**self.model_dump())


class HysteresisConfig(Strict):
    alpha: float = Field(0.25, ge=0, le=1)
    beta: float = Field(0.02, ge=0)
    gamma: float = 0.005


class ExtraModeConfig(Strict):
    freq_hz: float = Field(gt=0, le=4999)
    xi: float = Field(0.02, gt=0, lt=1)
    dc_gain: float = Field(0.02, gt=0)


class SilConfig(Strict):
    timing: Literal["lockstep", "wallclock"] = "lockstep"
    load_g: float = Field(0.0, ge=0, le=MAX_LOAD_G)
    quantize: bool = False
    noise_nm_rms: float = Field(0.0, ge=0, le=1000)
    seed: int = 0
    compute_delay_samples: Literal[0, 1] = 1
    initial_u_v: float = 0.0
    hysteresis: HysteresisConfig | None = None
    extra_modes: tuple[ExtraModeConfig, ...] = ()


class DspaceConfig(Strict):
    """dSPACE MicroLabBox-style driver stub (see hal/dspace.py)."""

    board: Literal["emulated", "microlabbox"] = "emulated"
    dac_channel: int = Field(1, ge=1, le=16)
    adc_channel: int = Field(1, ge=1, le=24)


class HalConfig(Strict):
    driver: Literal["sil", "dspace"] = "sil"
    safe_u_v: float = 0.0
    chain: ChainConfig = ChainConfig()
    sil: SilConfig = SilConfig()
    dspace: DspaceConfig = DspaceConfig()


class AdaptationConfig(Strict):
    law: Literal["paper", "normalized", "mmst"] = "mmst"
    gamma_d: float = -8.4e9
    gamma_t: float = -1.2e9
    # normalisation scales: the RMS of s_d, s_t for a 2 um / 10 Hz raster on the nominal loop (measured);
    # steps are divided by 1 + (s/rho)^2, so faster/larger scans adapt no faster than that one. inf = off
    rho_d: float = Field(4.6e-5, gt=0)
    rho_t: float = Field(5.6e-4, gt=0)
    freeze_when_saturated: bool = True


class ScheduleConfig(Strict):
    """Gains (kd, kt) over (load, scan frequency): written by ``mrairc-rt tune``."""

    loads_g: tuple[float, ...]
    freqs_hz: tuple[float, ...]
    kd: tuple[tuple[float, ...], ...]
    kt: tuple[tuple[float, ...], ...]
    # information only: each row's worst RMS ratio to the oracle over its cell of loads
    worst_ratio: tuple[tuple[float, ...], ...] | None = None
    note: str = ""

    @model_validator(mode="after")
    def _shape(self) -> "ScheduleConfig":
        if list(self.loads_g) != sorted(set(self.loads_g)) or list(self.freqs_hz) != sorted(set(self.freqs_hz)):
            raise ValueError("loads_g and freqs_hz must be strictly increasing")
        if any(f <= 0 for f in self.freqs_hz) or any(g < 0 for g in self.loads_g):
            raise ValueError("freqs_hz must be > 0 and loads_g >= 0")
        for name in ("kd", "kt"):
            tab = getattr(self, name)
            if len(tab) != len(self.loads_g) or any(len(r) != len(self.freqs_hz) for r in tab):
                raise ValueError(f"{name} must be a len(loads_g) x len(freqs_hz) table")
            if any(not (v > 0 and math.isfinite(v)) for r in tab for v in r):
                raise ValueError(f"{name} entries must be finite and > 0")
        return self


class MmstConfig(Strict):
    """Multiple models, switching and tuning (law: mmst): see controllers.Mmst and docs/method.md."""

    # dense where the dynamics change fastest with load (light loads), sparse where they hardly change; a model
    # at 1000 g, where the load rule has a kink (the damping is held above it): the estimate interpolates
    # responses linearly between neighbouring models, which is exact only if the family is smooth between them
    bank_loads_g: tuple[float, ...] = (0.0, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0, 400.0, 500.0, 600.0, 700.0,
                                       800.0, 900.0, 1000.0, 1100.0, 1300.0, 1500.0)
    # tau_s, gain_slew_s, hysteresis, prefilter_hz: chosen by `mrairc-rt tune` (seed 0, 55 scenarios;
    # configs/tuned.yaml)
    tau_s: float = Field(0.1, gt=0, le=10)
    decide_every: int = Field(50, ge=1, le=100000)
    gain_slew_s: float = Field(0.01, ge=0, le=10)
    hysteresis: float = Field(0.05, ge=0, lt=1)
    spread_floor_um2: float = Field(1e-8, ge=0)
    # band-pass (Butterworth, 2nd order each side) on u and y before the models are compared: keeps out DC-gain
    # mismatch (creep, hysteresis offsets, an extra mode's static gain) and unmodelled high modes. None = off
    prefilter_hz: tuple[float, float] | None = (10.0, 300.0)  # chosen by `mrairc-rt tune` against (5, 300)
    rel_spread: float = Field(0.05, ge=0, le=10)  # models are told apart only if J spreads by this fraction
    schedule: ScheduleConfig | None = None  # inline; else read from schedule_file
    schedule_file: str = "schedule.yaml"  # relative to the configs/ directory unless absolute

    @model_validator(mode="after")
    def _bank(self) -> "MmstConfig":
        if self.prefilter_hz is not None and not 0 < self.prefilter_hz[0] < self.prefilter_hz[1]:
            raise ValueError("prefilter_hz must be [low, high] with 0 < low < high")
        if len(self.bank_loads_g) < 2 or list(self.bank_loads_g) != sorted(set(self.bank_loads_g)):
            raise ValueError("bank_loads_g needs at least two strictly increasing loads")
        if any(not 0 <= g <= MAX_LOAD_G for g in self.bank_loads_g):
            raise ValueError(f"bank_loads_g must lie in [0, {MAX_LOAD_G:g}]")
        return self

    def load_schedule(self) -> ScheduleConfig:
        if self.schedule is not None:
            return self.schedule
        p = Path(self.schedule_file)
        p = p if p.is_absolute() else config_dir() / p
        if not p.exists():
            raise FileNotFoundError(f"gain schedule not found: {p} (write one with `mrairc-rt tune`; a relative "
                                    f"controller.mmst.schedule_file is looked up in the configs directory, "
                                    f"${CONFIG_DIR_ENV} if set)")
        data = yaml.safe_load(p.read_text()) or {}
        if isinstance(data, dict) and "controller" in data:  # a config overlay (as configs/schedule.yaml)
            data = data["controller"].get("mmst", {})
        if not isinstance(data, dict) or "schedule" not in data:
            raise ValueError(f"{p}: no schedule (expected controller.mmst.schedule)")
        return ScheduleConfig.model_validate(data["schedule"])


class SafeSetConfig(Strict):
    enabled: bool = True
    loads_g: tuple[float, ...] = tuple(float(x) for x in range(0, 1501, 100))
    margin: float = Field(0.8, gt=0, le=1)


class LimitsConfig(Strict):
    kd_min: float = Field(100.0, gt=0)
    kd_max: float = Field(20000.0, gt=0)
    kt_min: float = Field(10.0, gt=0)
    kt_max: float = Field(2000.0, gt=0)
    kt_kd_max: float | None = Field(None, gt=0)  # None = no product bound (the safe set is exact)
    safe_set: SafeSetConfig = SafeSetConfig()

    @model_validator(mode="after")
    def _order(self) -> "LimitsConfig":
        if not (self.kd_min < self.kd_max and self.kt_min < self.kt_max):
            raise ValueError("need kd_min < kd_max and kt_min < kt_max")
        return self


class ControllerConfig(Strict):
    initial: Literal["irc", "mrairc"] = "mrairc"
    nominal: ModelSpec = ModelSpec(b0=1.198e6, a1=110.0, a0=1.673e6)  # the design model (Eq. 1)
    d: float | None = Field(None, lt=0)  # None = Eq. 3
    kd: float | None = Field(None, gt=0)  # None = Eq. 6
    kt: float = Field(258.0, gt=0)  # the paper's Eq. 17
    reference_discretisation: Literal["loop", "zoh", "tustin"] = "loop"
    m_track_a0: float | None = Field(None, gt=0)  # e.g. 3.847e11 to use Eq. 18's printed constant
    adaptation: AdaptationConfig = AdaptationConfig()
    mmst: MmstConfig = MmstConfig()
    limits: LimitsConfig = LimitsConfig()


class LoopConfig(Strict):
    rate_hz: float = Field(10000.0, ge=100, le=100000)
    sched_fifo_priority: int = Field(80, ge=0, le=99)  # 0 = don't ask for SCHED_FIFO
    cpu: int | None = Field(None, ge=0)  # CPU to pin the loop to; None = the last CPU
    spin_us: float = Field(50.0, ge=0, le=1000)
    lock_memory: bool = True
    cpu_dma_latency: bool = True
    ramp_to_safe_s: float = Field(0.2, ge=0, le=10)
    y_fault_min_um: float = -5.0
    y_fault_max_um: float = 105.0


class ZmqConfig(Strict):
    command_endpoint: str = "tcp://127.0.0.1:5555"
    telemetry_endpoint: str = "tcp://127.0.0.1:5556"
    max_message_bytes: int = Field(65536, ge=256, le=16 * 1024 * 1024)
    telemetry_block: int = Field(100, ge=1, le=10000)
    sndhwm: int = Field(10000, ge=10)


class ScanDefaults(Strict):
    freq_hz: float = Field(10.0, gt=0, le=1000)
    amplitude_um: float = Field(2.0, ge=0, le=100)
    offset_um: float = Field(10.0, ge=0, le=100)
    periods: float = Field(5.0, gt=0, le=1e6)
    hold_s: float = Field(0.2, ge=0, le=60)


class Config(Strict):
    loop: LoopConfig = LoopConfig()
    controller: ControllerConfig = ControllerConfig()
    hal: HalConfig = HalConfig()
    stage: StageConfig = StageConfig()
    zmq: ZmqConfig = ZmqConfig()
    scan: ScanDefaults = ScanDefaults()

    @property
    def ts_s(self) -> float:
        return 1.0 / self.loop.rate_hz


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> Config:
    """Load and validate a YAML config (default: configs/default.yaml); ``overrides`` is a nested dict
    merged over the file before validation."""
    p = Path(path) if path is not None else config_dir() / "default.yaml"
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except FileNotFoundError:
        raise FileNotFoundError(f"config file not found: {p}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p}: top level must be a mapping")
    if overrides:
        data = _merge(data, overrides)
    return Config.model_validate(data)


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
