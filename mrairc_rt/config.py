"""Configuration: pydantic models (``extra="forbid"``) loaded from YAML, and the builders that turn them
into the plain objects the RT path uses. Validation happens here, at load/command time, never per tick.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, create_model, field_validator, model_validator

from hal import registry as hal_registry
from hal.converters import ChainSpec
from mrairc_rt.control import laws as law_registry
from mrairc_rt.plant.family import MAX_LOAD_G, LoadRule
from mrairc_rt.plant.models import EQ1, SecondOrderModel
from mrairc_rt.ident.settings import IdentConfig
from mrairc_rt.plant.stagefile import ModelSpec, StageFile, load_stage_file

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


def _with_sections(base: type[BaseModel], name: str, sections: dict[str, type[BaseModel]], doc: str):
    """``base`` plus one field per plugin (driver, law) that brings its own settings model: the plugin's section,
    defaulting to the plugin's defaults. The registries are read here, at import, so ``extra="forbid"`` holds
    and errors point at the field (``hal.sil.load_g``)."""
    return create_model(name, __base__=base, __doc__=doc, __module__=__name__,
                        **{k: (m, Field(default_factory=m)) for k, m in sections.items()})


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
    """The stage the controller believes in: its load family (load g -> second-order model), which the design,
    the safe set, the MMST load bank, the schedule and (unless ``hal.sil`` names a true stage of its own) the
    SIL use. Either the paper's reconstruction (explicit presets, and ``rule`` for every other load) or a stage
    file (``file``: identified models at several loads, ``mrairc_rt.plant.stagefile``; docs/method.md
    section 6). When ``file`` is given its content is read at load time into ``identified``, so a dumped config
    carries the models themselves (worker processes never re-read the file)."""

    rule: LoadRuleConfig = LoadRuleConfig()
    presets: tuple[PresetConfig, ...] = (PresetConfig(load_g=0.0, model=ModelSpec(b0=1.198e6, a1=110.0, a0=1.673e6)),
                                         PresetConfig(load_g=200.0), PresetConfig(load_g=400.0),
                                         PresetConfig(load_g=800.0), PresetConfig(load_g=1000.0))
    file: str | None = None  # a stage file; relative: to the config file's directory, the CWD, the configs dir
    identified: StageFile | None = None  # the stage file's content (filled from ``file``; or inline)
    _family = PrivateAttr(default=None)

    @model_validator(mode="before")
    @classmethod
    def _read_file(cls, data):
        if isinstance(data, dict) and data.get("file") is not None and data.get("identified") is None:
            clash = sorted({"rule", "presets"} & set(data))
            if clash:
                raise ValueError(f"stage.file replaces the paper's rule and presets: drop {', '.join(clash)} "
                                 f"(or the file)")
            p = resolve_path(data["file"])
            data = {**data, "file": str(p), "identified": load_stage_file(p).model_dump(mode="json")}
        return data

    def model_post_init(self, __context) -> None:
        self._family = self.identified.load_family() if self.identified is not None else None

    def explicit_models(self) -> dict[float, SecondOrderModel]:
        if self.identified is not None:
            return self.identified.models()
        return {p.load_g: p.model.model() for p in self.presets if p.model is not None}

    def model_for(self, load_g: float) -> SecondOrderModel:
        if self._family is not None:
            return self._family.model(load_g)
        m = self.explicit_models().get(float(load_g))
        return m if m is not None else self.rule.rule().model(load_g)

    def nominal_model(self) -> SecondOrderModel:
        """The design model when ``controller.nominal`` is not given: the stage file's nominal load, else 0 g."""
        if self.identified is not None:
            return self.identified.nominal()
        return self.model_for(0.0)

    def preset_loads(self) -> list[float]:
        if self.identified is not None:
            return self.identified.loads_g()
        return sorted(p.load_g for p in self.presets)


def resolve_path(path: str | Path, *bases: Path) -> Path:
    """A file named in a config: absolute as given; relative, the first that exists under ``bases``, the CWD,
    the configs directory (else the path itself, so that the error names it)."""
    p = Path(path).expanduser()
    if p.is_absolute():
        return p
    for b in (*bases, Path.cwd(), config_dir()):
        if (Path(b) / p).exists():
            return (Path(b) / p).resolve()
    return p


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


class _HalBase(Strict):
    driver: str = "sil"
    safe_u_v: float = 0.0
    chain: ChainConfig = ChainConfig()
    #: the output watchdog the daemon arms at activation (the driver must have the ``watchdog`` capability): no
    #: write for this long and the output goes to safe_u_v (docs/faults.md). None = not armed
    watchdog_ms: float | None = Field(None, gt=0, le=60000)

    @field_validator("driver")
    @classmethod
    def _known_driver(cls, v: str) -> str:
        hal_registry.get(v)  # raises, naming the known drivers
        return v

    def sections(self) -> dict:
        """Every driver's validated settings, by driver name."""
        return {name: getattr(self, name) for name in hal_registry.drivers()}

    @property
    def settings(self):
        """The selected driver's settings (its ``hal.<driver>`` section)."""
        return getattr(self, self.driver)


HalConfig = _with_sections(_HalBase, "HalConfig", {k: v.settings for k, v in hal_registry.drivers().items()},
                           """``hal``: the driver (by name, from ``hal.registry``), the safe output, the converter
    chain, and one section per registered driver (``hal.sil``, ``hal.dspace``, ...), each that driver's own
    settings model.""")


class AdaptationConfig(Strict):
    law: str = "mmst"  # a name in control.laws.LAWS (mmst, normalized, paper)
    gamma_d: float = -8.4e9
    gamma_t: float = -1.2e9
    # normalisation scales: the RMS of s_d, s_t for a 2 um / 10 Hz raster on the nominal loop (measured);
    # steps are divided by 1 + (s/rho)^2, so faster/larger scans adapt no faster than that one. inf = off
    rho_d: float = Field(4.6e-5, gt=0)
    rho_t: float = Field(5.6e-4, gt=0)
    freeze_when_saturated: bool = True

    @model_validator(mode="after")
    def _known(self) -> "AdaptationConfig":
        law_registry.get(self.law)  # raises, naming the known laws
        return self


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


class _ControllerBase(Strict):
    initial: Literal["irc", "mrairc"] = "mrairc"
    # the design model; None = the stage's nominal model (stage.nominal_model(): Eq. 1 for the paper's stage)
    nominal: ModelSpec | None = None
    d: float | None = Field(None, lt=0)  # None = Eq. 3
    kd: float | None = Field(None, gt=0)  # None = Eq. 6
    kt: float = Field(258.0, gt=0)  # the paper's Eq. 17
    # when set, kt = this fraction of the all-load stable set's kt bound at the design kd (replaces kt): a rule for a
    # stage other than the paper's, whose kt = 258 is 0.79 of that bound (328); Eq. 7's continuous, delay-free bound
    # does not transfer (docs/method.md section 6)
    kt_safe_fraction: float | None = Field(None, gt=0, le=1)
    reference_discretisation: Literal["loop", "zoh", "tustin"] = "loop"
    m_track_a0: float | None = Field(None, gt=0)  # e.g. 3.847e11 to use Eq. 18's printed constant
    adaptation: AdaptationConfig = AdaptationConfig()
    limits: LimitsConfig = LimitsConfig()

    def law_sections(self) -> dict:
        """The validated settings of every law that has a section, by section name."""
        return {s.section: getattr(self, s.section) for s in law_registry.LAWS.values() if s.section}


ControllerConfig = _with_sections(
    _ControllerBase, "ControllerConfig", {s.section: s.settings for s in law_registry.LAWS.values() if s.section},
    """``controller``: the design, the adaptive law and its parameters, the limits; plus one section per law that
    brings its own settings (``controller.mmst``), that law's settings model.""")


class FaultConfig(Strict):
    """``loop.faults``: the cycle's checks beyond the measurement window (service/faults.py)."""

    clip_s: float = Field(0.005, ge=0, le=10)  # a reading on a sensor rail this long (reference elsewhere) faults
    clip_margin_um: float = Field(0.5, ge=0)  # a reference this close to the rail makes a reading there plausible
    stuck_s: float = Field(0.02, ge=0, le=10)  # a reading unchanged this long ...
    stuck_drive_v: float = Field(1.0, gt=0)  # ... while the drive moved by more than this faults
    max_error_um: float = Field(20.0, gt=0)  # |y_d - y| beyond this ...
    error_s: float = Field(0.01, ge=0, le=10)  # ... for longer than this is divergence
    #: the measurement not following the drive (a disconnected drive): y - g u (g: the nominal model's DC gain),
    #: low-passed with time constant follow_s, moving more than follow_um from its start value (.inf = off)
    follow_um: float = Field(10.0, gt=0)
    follow_s: float = Field(0.1, gt=0, le=10)
    #: implausible noise: the mean |change of the reading| per sample, low-passed with time constant noise_s, beyond
    #: noise_um (the stage moves at most ~1 um per sample in closed loop; white noise of RMS s gives 1.13 s)
    noise_um: float = Field(3.0, gt=0)
    noise_s: float = Field(0.005, gt=0, le=10)


class LoopConfig(Strict):
    rate_hz: float = Field(10000.0, ge=100, le=100000)
    sched_fifo_priority: int = Field(80, ge=0, le=99)  # 0 = don't ask for SCHED_FIFO
    cpu: int | None = Field(None, ge=0)  # CPU to pin the loop to; None = the last CPU
    spin_us: float = Field(50.0, ge=0, le=1000)
    lock_memory: bool = True
    cpu_dma_latency: bool = True
    ramp_to_safe_s: float = Field(0.2, ge=0, le=10)
    #: samples between the measurement and the drive taking effect (1: the DAC updates once the computation is
    #: done, as on a real ADC -> compute -> DAC loop). The design, the safe set and the bank use it; the SIL
    #: emulates it.
    compute_delay_samples: Literal[0, 1] = 1
    y_fault_min_um: float = -5.0
    y_fault_max_um: float = 105.0
    faults: FaultConfig = FaultConfig()


class AuthConfig(Strict):
    """``zmq.auth``: CURVE on the command and telemetry sockets, and who may do what (docs/protocol.md,
    "Authentication"). Key files are read when the daemon starts (errors name the key below); a relative path
    is taken from the daemon's working directory."""

    enabled: bool = False
    #: the daemon's key pair (``mrairc-rt keys server`` -> server.key_secret); clients need its public half
    server_secret_file: str | None = None
    #: allow-lists of client public keys: directories of ``NAME.key`` files (NAME shows in status) and/or Z85 keys
    observers_dir: str | None = None
    operators_dir: str | None = None
    observers: tuple[str, ...] = ()
    operators: tuple[str, ...] = ()
    #: the daemon's own key pair is also an observer key (for a probe on the daemon's machine that can read the
    #: server secret, e.g. the container's HEALTHCHECK: reading that file already lets one impersonate the daemon)
    server_key_is_observer: bool = True
    #: the control lease: an operator's lease ends this long after its last command (or after the end of the
    #: trajectory that command started), unless renewed (``lease``) or given back (``release``)
    lease_s: float = Field(30.0, gt=0, le=86400)
    #: bind a non-loopback address without CURVE (anyone who can reach it may drive the stage); else the daemon
    #: refuses to start
    allow_insecure_non_loopback: bool = False

    @field_validator("observers", "operators")
    @classmethod
    def _z85(cls, v: tuple[str, ...], info) -> tuple[str, ...]:
        from mrairc_rt.protocol.keys import check_z85_key  # noqa: PLC0415

        return tuple(check_z85_key(k, f"{info.field_name}[{i}]") for i, k in enumerate(v))

    @model_validator(mode="after")
    def _complete(self) -> "AuthConfig":
        both = set(self.observers) & set(self.operators)
        if both:
            raise ValueError(f"key {sorted(both)[0]} is listed as observer and operator: give each key one role")
        if self.enabled:
            if not self.server_secret_file:
                raise ValueError("enabled: true needs server_secret_file (the daemon's key pair; make one with "
                                 "`mrairc-rt keys --dir DIR server`)")
            if not (self.operators or self.operators_dir or self.observers or self.observers_dir):
                raise ValueError("enabled: true needs at least one client key: operators_dir, operators, "
                                 "observers_dir or observers")
        return self


class ZmqConfig(Strict):
    command_endpoint: str = "tcp://127.0.0.1:5555"
    telemetry_endpoint: str = "tcp://127.0.0.1:5556"
    max_message_bytes: int = Field(65536, ge=256, le=16 * 1024 * 1024)
    telemetry_block: int = Field(100, ge=1, le=10000)
    #: what one subscriber that stops reading may cost: its queue (the PUB socket's SNDHWM) holds at most this
    #: many MB of the largest messages (full telemetry blocks)
    subscriber_queue_mb: float = Field(8.0, gt=0, le=1024)
    auth: AuthConfig = AuthConfig()


class ScanDefaults(Strict):
    freq_hz: float = Field(10.0, gt=0, le=1000)
    amplitude_um: float = Field(2.0, ge=0, le=100)
    offset_um: float = Field(10.0, ge=0, le=100)
    periods: float = Field(5.0, gt=0, le=1e6)
    hold_s: float = Field(0.2, ge=0, le=60)


class Config(Strict):
    loop: LoopConfig = LoopConfig()
    ident: IdentConfig = IdentConfig()
    controller: ControllerConfig = ControllerConfig()
    hal: HalConfig = HalConfig()
    stage: StageConfig = StageConfig()
    zmq: ZmqConfig = ZmqConfig()
    scan: ScanDefaults = ScanDefaults()

    @property
    def ts_s(self) -> float:
        return 1.0 / self.loop.rate_hz


class ConfigError(ValueError):
    """A config file that cannot be read as YAML, or whose top level is not a mapping (the message names the
    file, and for a syntax error the line and column)."""


def resolve_config_path(path: str | Path | None) -> Path:
    """The file ``path`` names: the default config for None; an existing path as given; else a bare file name
    (no directory part) in the configs directory (``config_dir()``), with ``.yaml`` added when it has no
    suffix, so ``--config dspace-emulated.yaml`` (or ``dspace-emulated``) works from any directory and in a
    wheel install. FileNotFoundError lists the shipped configs when nothing matches."""
    if path is None:
        return config_dir() / "default.yaml"
    p = Path(path).expanduser()
    if p.is_file():
        return p
    if p.parent == Path(".") and not p.is_absolute():
        try:
            d = config_dir()
        except FileNotFoundError:
            d = None
        if d is not None:
            for name in (p.name, p.name + ".yaml") if not p.suffix else (p.name,):
                if (d / name).is_file():
                    return d / name
            shipped = ", ".join(sorted(q.name for q in d.glob("*.yaml")))
            raise FileNotFoundError(f"config file not found: {path} (neither here nor in the configs directory "
                                    f"{d}, which has: {shipped})")
    raise FileNotFoundError(f"config file not found: {p}")


def _read_yaml(p: Path):
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise FileNotFoundError(f"config file not found: {p}") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: cannot be read as a config file ({e})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        def at(mark) -> str:
            return f"line {mark.line + 1}, column {mark.column + 1}"

        pm, cm = getattr(e, "problem_mark", None), getattr(e, "context_mark", None)
        problem, context = getattr(e, "problem", None), getattr(e, "context", None)
        msg = f"{p}, {at(pm)}: YAML syntax error: {problem or e}" if pm is not None else f"{p}: YAML syntax error: {e}"
        if context and cm is not None:
            msg += f" ({context} that starts at {at(cm)})"
        raise ConfigError(msg) from None


def load_config(path: str | Path | None = None, overrides: dict | None = None,
                stage_file: str | Path | None = None) -> Config:
    """Load and validate a YAML config (default: default.yaml in the configs directory; a bare file name is
    looked up there too, ``resolve_config_path``); ``overrides`` is a nested dict merged over the file before
    validation; ``stage_file`` (``--stage FILE``) replaces the ``stage`` section by that stage file. Errors are
    ValueError (ConfigError naming the file, line and column for bad YAML; pydantic's ValidationError naming
    the field) or FileNotFoundError."""
    p = resolve_config_path(path)
    data = _read_yaml(p)
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: top level must be a mapping")
    if overrides:
        data = _merge(data, overrides)
    if stage_file is not None:  # the stage is this file: the design model follows it
        data = {**data, "stage": {"file": str(resolve_path(stage_file))}}
        if isinstance(data.get("controller"), dict):
            data["controller"] = {k: v for k, v in data["controller"].items() if k != "nominal"}
    _resolve_files(data, p.parent)
    return Config.model_validate(data)


#: config keys that name files (besides controller.mmst.schedule_file, which is looked up in the configs dir)
FILE_KEYS = (("stage", "file"), ("hal", "sil", "stage_file"))


def _resolve_files(data: dict, base: Path) -> None:
    """Make the relative file keys of a loaded config absolute, relative to the config file's directory first
    (``resolve_path``), in place."""
    for keys in FILE_KEYS:
        d = data
        for k in keys[:-1]:
            d = d.get(k) if isinstance(d, dict) else None
        if isinstance(d, dict) and isinstance(d.get(keys[-1]), str):
            d[keys[-1]] = str(resolve_path(d[keys[-1]], base))


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
