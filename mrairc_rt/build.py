"""Builders: validated ``Config`` -> the plain objects of the RT path (designs, controllers, HAL drivers).
Configure-time code (not RT path)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.base import HardwareInterface
from hal.sil import SilStage
from hal.stage import BoucWen, ExtraMode
from mrairc_rt.config import Config
from hal.stage import zoh_second_order
from mrairc_rt.controllers import GainSchedule, Irc, Limits, LoadBank, Mmst, Mrairc, MraircParams, modal_form
from mrairc_rt.design import IrcDesign, design_irc
from mrairc_rt.discrete import DiscreteDesign, Tf, discretise
from mrairc_rt.safe_set import SafeSet, compute_safe_set


@dataclass(frozen=True)
class Built:
    design: IrcDesign
    discrete: DiscreteDesign
    limits: Limits
    params: MraircParams
    mmst: bool = False


def build_design(cfg: Config) -> IrcDesign:
    c = cfg.controller
    return design_irc(c.nominal.model(), kt=c.kt, kd=c.kd, d=c.d)


def build_safe_set(cfg: Config, des: IrcDesign) -> SafeSet | None:
    ss = cfg.controller.limits.safe_set
    if not ss.enabled:
        return None
    plants = tuple(cfg.stage.model_for(load) for load in ss.loads_g)
    return compute_safe_set(plants, des.d, cfg.ts_s, cfg.hal.sil.compute_delay_samples, margin=ss.margin)


def build(cfg: Config) -> Built:
    des = build_design(cfg)
    c = cfg.controller
    dd = discretise(des, cfg.ts_s, cfg.hal.sil.compute_delay_samples, c.reference_discretisation, c.m_track_a0)
    lc = c.limits
    chain = cfg.hal.chain.spec()
    lim = Limits(u_min_v=chain.u_min_v, u_max_v=chain.u_max_v, kd_min=lc.kd_min, kd_max=lc.kd_max,
                 kt_min=lc.kt_min, kt_max=lc.kt_max,
                 kt_kd_max=math.inf if lc.kt_kd_max is None else lc.kt_kd_max, safe=build_safe_set(cfg, des))
    a = c.adaptation
    params = MraircParams(law="normalized" if a.law == "mmst" else a.law, gamma_d=a.gamma_d, gamma_t=a.gamma_t,
                          rho_d=a.rho_d, rho_t=a.rho_t, freeze_when_saturated=a.freeze_when_saturated)
    return Built(des, dd, lim, params, a.law == "mmst")


def build_bank(cfg: Config) -> LoadBank:
    m = cfg.controller.mmst
    pr = []
    for load in m.bank_loads_g:
        g = cfg.stage.model_for(load)
        lam, beta = modal_form(*zoh_second_order(g.sigma2, 2 * g.xi * g.wn_rad_s, g.wn_rad_s**2, cfg.ts_s))
        pr.append((lam, beta))
    pre = None
    if m.prefilter_hz is not None:
        if not m.prefilter_hz[1] < 0.5 / cfg.ts_s:
            raise ValueError(f"controller.mmst.prefilter_hz={m.prefilter_hz} must be below Nyquist "
                             f"({0.5 / cfg.ts_s:g} Hz)")
        from scipy import signal  # noqa: PLC0415 (configure time)

        b, a = signal.butter(2, list(m.prefilter_hz), btype="bandpass", fs=1.0 / cfg.ts_s)
        pre = Tf(tuple(float(x) for x in b), tuple(float(x) for x in a))
    return LoadBank(m.bank_loads_g, tuple(pr), cfg.ts_s, m.tau_s, m.spread_floor_um2, m.hysteresis, pre, m.rel_spread)


def build_schedule(cfg: Config) -> GainSchedule:
    s = cfg.controller.mmst.load_schedule()
    return GainSchedule(s.loads_g, s.freqs_hz, s.kd, s.kt)


def make_mrairc(cfg: Config, b: Built, params: MraircParams | None = None, limits: Limits | None = None,
                kd: float | None = None, kt: float | None = None, mmst: bool | None = None) -> Mrairc:
    """The configured adaptive controller (MIT-rule MRAIRC, or its MMST form)."""
    params = params or b.params
    limits = limits or b.limits
    if b.mmst if mmst is None else mmst:
        m = cfg.controller.mmst
        return Mmst(b.discrete, params, limits, build_bank(cfg), build_schedule(cfg), kd=kd, kt=kt,
                    decide_every=m.decide_every, gain_slew_s=m.gain_slew_s)
    return Mrairc(b.discrete, params, limits, kd=kd, kt=kt)


def build_controllers(cfg: Config, built: Built | None = None) -> dict[str, Irc]:
    b = built or build(cfg)
    return {"irc": Irc(b.discrete, b.limits), "mrairc": make_mrairc(cfg, b)}


def build_hal(cfg: Config, load_g: float | None = None) -> HardwareInterface:
    h = cfg.hal
    s = h.sil
    kw = dict(ts_s=cfg.ts_s, load_g=s.load_g if load_g is None else load_g,
              models=cfg.stage.explicit_models(), rule=cfg.stage.rule.rule(), chain=h.chain.spec(),
              quantize=s.quantize, noise_nm_rms=s.noise_nm_rms, seed=s.seed,
              hysteresis=None if s.hysteresis is None else BoucWen(**s.hysteresis.model_dump()),
              extra_modes=tuple(ExtraMode(**m.model_dump()) for m in s.extra_modes),
              compute_delay_samples=s.compute_delay_samples, timing=s.timing, safe_u_v=h.safe_u_v,
              initial_u_v=s.initial_u_v)
    if h.driver == "sil":
        return SilStage(**kw)
    from hal.dspace import DspaceDriver  # noqa: PLC0415  (only when asked for)
    return DspaceDriver.from_settings(h.dspace.model_dump(), chain=h.chain.spec(), ts_s=cfg.ts_s,
                                      safe_u_v=h.safe_u_v, sil_kwargs=kw)
