"""Wiring: validated ``Config`` -> the plain objects of the RT path (designs, controllers, the emulated plant,
HAL drivers by name). Configure-time code (not RT path)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from hal import registry as hal_registry
from hal.base import HardwareInterface
from mrairc_rt.config import Config, config_dir, resolve_path
from mrairc_rt.control import laws
from mrairc_rt.control.design import IrcDesign, design_irc
from mrairc_rt.control.discrete import DiscreteDesign, discretise
from mrairc_rt.control.irc import Irc, Limits
from mrairc_rt.control.laws.base import AdaptiveIrc, MraircParams
from mrairc_rt.control.laws.mmst import GainSchedule
from mrairc_rt.control.safe_set import SafeSet, compute_safe_set
from hal.drivers.sil import SilStage
from mrairc_rt.plant.emulator import BoucWen, ExtraMode, PiezoStage
from mrairc_rt.plant.family import LoadRule, check_load_g, perturbed_family
from mrairc_rt.plant.stagefile import load_stage_file
from mrairc_rt.service.faults import FaultMonitor


@dataclass(frozen=True)
class Built:
    design: IrcDesign
    discrete: DiscreteDesign
    limits: Limits
    params: MraircParams
    law: str = "mmst"


def _nominal_model(cfg: Config):
    """The model the controller is designed on: ``controller.nominal``, else the stage's nominal model."""
    c = cfg.controller
    return c.nominal.model() if c.nominal is not None else cfg.stage.nominal_model()


def build_design(cfg: Config) -> IrcDesign:
    """Eqs. 3-9 for ``controller.nominal`` (default: the stage's nominal model); with
    ``controller.kt_safe_fraction``, kt is that fraction of the all-load stable set's bound at the design kd."""
    c = cfg.controller
    g = _nominal_model(cfg)
    des = design_irc(g, kt=c.kt, kd=c.kd, d=c.d)
    if c.kt_safe_fraction is not None:  # a design rule: the set of limits.safe_set, whether or not it projects
        safe = _safe_set(cfg, des.d, always=True)
        des = design_irc(g, kt=c.kt_safe_fraction * safe.kt_limit(des.kd), kd=des.kd, d=des.d)
    return des


def _safe_set(cfg: Config, d: float, always: bool = False) -> SafeSet | None:
    ss = cfg.controller.limits.safe_set
    if not (ss.enabled or always):
        return None
    plants = tuple(cfg.stage.model_for(load) for load in ss.loads_g)
    return compute_safe_set(plants, d, cfg.ts_s, cfg.loop.compute_delay_samples, margin=ss.margin)


def build_safe_set(cfg: Config, des: IrcDesign) -> SafeSet | None:
    return _safe_set(cfg, des.d)


def build(cfg: Config) -> Built:
    des = build_design(cfg)
    c = cfg.controller
    dd = discretise(des, cfg.ts_s, cfg.loop.compute_delay_samples, c.reference_discretisation, c.m_track_a0)
    lc = c.limits
    chain = cfg.hal.chain.spec()
    lim = Limits(u_min_v=chain.u_min_v, u_max_v=chain.u_max_v, kd_min=lc.kd_min, kd_max=lc.kd_max,
                 kt_min=lc.kt_min, kt_max=lc.kt_max,
                 kt_kd_max=math.inf if lc.kt_kd_max is None else lc.kt_kd_max, safe=build_safe_set(cfg, des))
    a = c.adaptation
    params = MraircParams(gamma_d=a.gamma_d, gamma_t=a.gamma_t, rho_d=a.rho_d, rho_t=a.rho_t,
                          freeze_when_saturated=a.freeze_when_saturated)
    return Built(des, dd, lim, params, a.law)


def load_schedule(cfg: Config):
    """The MMST law's gain schedule (``controller.mmst``: inline, or its file in the configs directory)."""
    return cfg.controller.mmst.load_schedule(config_dir())


def build_schedule(cfg: Config) -> GainSchedule:
    s = load_schedule(cfg)
    return GainSchedule(s.loads_g, s.freqs_hz, s.kd, s.kt)


def make_adaptive(cfg: Config, b: Built, params: MraircParams | None = None, limits: Limits | None = None,
                  kd: float | None = None, kt: float | None = None, law: str | None = None) -> AdaptiveIrc:
    """The adaptive controller of ``law`` (default: the configured one), built by its registry entry."""
    ctx = laws.LawContext(dd=b.discrete, params=params or b.params, limits=limits or b.limits,
                          family=cfg.stage.model_for, config_dir=config_dir())
    return laws.build(law or b.law, ctx, cfg.controller.law_sections(), kd=kd, kt=kt)


def build_controllers(cfg: Config, built: Built | None = None) -> dict[str, Irc]:
    """The two controllers the protocol names: ``irc`` (fixed gains) and ``mrairc`` (the configured law)."""
    b = built or build(cfg)
    return {"irc": Irc(b.discrete, b.limits), "mrairc": make_adaptive(cfg, b)}


def fault_monitor(cfg: Config, **over) -> FaultMonitor:
    """The cycle's fault checks of ``cfg`` (``loop``: the window; ``loop.faults``: clipping, a stuck sensor,
    divergence, implausible noise, a measurement that does not follow the drive), the sensor rails from the converter chain, the
    drive-to-measurement gain from the nominal model; ``over`` replaces FaultMonitor arguments."""
    lc, f, ch = cfg.loop, cfg.loop.faults, cfg.hal.chain.spec()
    tol = 1e-9 * (ch.y_max_um - ch.y_min_um)  # a quantised full-scale code may land an ulp off the rail
    kw = dict(clip_samples=round(f.clip_s / cfg.ts_s), clip_margin_um=f.clip_margin_um,
              stuck_samples=round(f.stuck_s / cfg.ts_s), stuck_drive_v=f.stuck_drive_v, max_error_um=f.max_error_um,
              error_samples=round(f.error_s / cfg.ts_s), follow_gain_um_v=_nominal_model(cfg).dc_gain,
              follow_um=f.follow_um, follow_samples=max(1, round(f.follow_s / cfg.ts_s)), noise_um=f.noise_um,
              noise_samples=max(1, round(f.noise_s / cfg.ts_s)))
    kw.update(over)
    return FaultMonitor(lc.y_fault_min_um, lc.y_fault_max_um, ch.y_min_um + tol, ch.y_max_um - tol, **kw)


@lru_cache(maxsize=16)
def _true_stage_file(path: str, mtime_ns: int):
    return load_stage_file(path)


def true_stage(cfg: Config, **over) -> tuple:
    """(family, extra modes) of the stage the SIL emulates: ``hal.sil.stage_file`` (its family and its
    ``extra_modes``) or else the configured stage's family, with ``hal.sil``'s perturbations of the main mode
    (``resonance_pct``, ``damping_pct``, ``gain_pct``) and its own ``extra_modes`` added."""
    s = cfg.hal.sil.model_copy(update=over) if over else cfg.hal.sil
    modes: tuple[ExtraMode, ...] = ()
    if s.stage_file is not None:
        p = resolve_path(s.stage_file)
        if not p.is_file():
            raise FileNotFoundError(f"hal.sil.stage_file not found: {p}")
        sf = _true_stage_file(str(p), p.stat().st_mtime_ns)
        base = sf.load_family()
        modes = tuple(ExtraMode(m.freq_hz, m.xi, m.dc_gain) for m in sf.extra_modes)
    else:
        base = cfg.stage.model_for
    fam = perturbed_family(base, s.resonance_pct, s.damping_pct, s.gain_pct)
    return fam, modes + tuple(ExtraMode(**m.model_dump()) for m in s.extra_modes)


def make_plant(cfg: Config, load_g: float | None = None, **over) -> PiezoStage:
    """The emulated stage of ``hal.sil`` (its load, noise, hysteresis, extra modes, seed; its own true stage
    and perturbations, ``true_stage``) ; ``over`` replaces ``hal.sil`` fields (e.g. ``noise_nm_rms=3.0``)."""
    s = cfg.hal.sil.model_copy(update=over) if over else cfg.hal.sil
    family, modes = true_stage(cfg, **over)
    return PiezoStage(None, cfg.ts_s, family=family, load_g=s.load_g if load_g is None else load_g,
                      extra_modes=modes,
                      hysteresis=None if s.hysteresis is None else BoucWen(**s.hysteresis.model_dump()),
                      noise_nm_rms=s.noise_nm_rms, seed=s.seed)


def driver_context(cfg: Config, load_g: float | None = None) -> hal_registry.DriverContext:
    return hal_registry.DriverContext(ts_s=cfg.ts_s, chain=cfg.hal.chain.spec(), safe_u_v=cfg.hal.safe_u_v,
                                      compute_delay_samples=cfg.loop.compute_delay_samples,
                                      sections=cfg.hal.sections(), make_plant=lambda: make_plant(cfg, load_g))


def build_hal(cfg: Config, load_g: float | None = None) -> HardwareInterface:
    """The configured driver (found by name in ``hal.registry``), UNCONFIGURED. ``load_g`` overrides the
    emulated stage's starting load."""
    h = cfg.hal
    return hal_registry.make(h.driver, h.settings, driver_context(cfg, load_g))


def sil_stage(ts_s: float = 1e-4, load_g: float = 0.0, *, models: dict | None = None, rule=None,
              noise_nm_rms: float = 0.0, seed: int = 0, hysteresis: BoucWen | None = None,
              extra_modes: tuple[ExtraMode, ...] = (), **sil_kwargs) -> SilStage:
    """A SIL stage over explicit models per load (else ``rule``, default the paper's load rule), without a
    Config: for tests and scripts. ``sil_kwargs`` go to ``SilStage`` (chain, quantize, timing, ...)."""
    rule = rule or LoadRule()
    models = dict(models or {})

    def family(g: float):
        g = check_load_g(g)
        return models.get(g) or rule.model(g)

    plant = PiezoStage(None, ts_s, family=family, load_g=load_g, extra_modes=extra_modes, hysteresis=hysteresis,
                       noise_nm_rms=noise_nm_rms, seed=seed)
    return SilStage(plant, ts_s, **sil_kwargs)
