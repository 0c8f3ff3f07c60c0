"""Faster-than-real-time simulation: the daemon's own cycle (``service.cycle.Cycle``: read -> reference ->
fault checks -> update -> fault checks -> write -> telemetry row) with the same controller and HAL objects,
the SIL stage in lockstep, ticked back to back instead of at the clock's deadlines. The run stops at the
first fault; divergence (|y_d - y| beyond ``diverge_um``) is one. Offline driver code; what it calls per
sample is the RT path.
"""

from __future__ import annotations

import dataclasses as _dc
import math
from dataclasses import dataclass, field

import numpy as np

from hal.base import HardwareInterface
from mrairc_rt.config import Config
from mrairc_rt.control.irc import Irc
from mrairc_rt.control.metrics import TrackingMetrics, scan_metrics
from mrairc_rt.control.references import raster
from mrairc_rt.control.trajectory import hold_samples
from mrairc_rt.plant.family import check_load_g
from mrairc_rt.service.faults import FaultMonitor


@dataclass
class RunLog:
    ts_s: float
    y_d: np.ndarray
    y: np.ndarray
    u: np.ndarray
    kd: np.ndarray
    kt: np.ndarray
    eps1: np.ndarray
    eps2: np.ndarray
    stable: bool
    diverged_at_s: float | None = None
    extra: dict = field(default_factory=dict)

    @property
    def t_s(self) -> np.ndarray:
        return np.arange(len(self.y)) * self.ts_s


def run(ctrl: Irc, hal: HardwareInterface, y_d: np.ndarray, *, events: dict[int, float] | None = None,
        diverge_um: float = 20.0, faults: FaultMonitor | None = None, n_hold: int = 0,
        block: int = 1000) -> RunLog:
    """Run ``ctrl`` against the active ``hal`` along ``y_d`` (one sample each) through the daemon's cycle.

    ``events`` maps a sample index to a new load in grams (live ``set_load``, before that sample's tick).
    ``faults``: the cycle's checks (default: divergence only); their divergence threshold is ``diverge_um``,
    at the first sample. The run stops at the first fault and is flagged unstable.
    """
    from mrairc_rt.service.cycle import RUN, ControllerSlot, Cycle, Rows  # noqa: PLC0415
    from mrairc_rt.service.player import Player  # noqa: PLC0415

    events = events or {}
    inf = math.inf
    mon = faults or FaultMonitor(-inf, inf, -inf, inf, stuck_samples=1 << 62)
    mon.err_max, mon.err_n, mon.err_skip_saturated = float(diverge_um), 0, False
    n = len(y_d)
    rows = Rows(max(1, min(block, n)))
    player = Player()
    slot = ControllerSlot({ctrl.name: ctrl}, ctrl.name)
    cycle = Cycle(hal, slot, player, mon, rows, safe_u_v=ctrl.lim.u_min_v, ramp_to_safe_samples=1, ts_s=hal.ts_s)
    cycle.state, cycle.u = RUN, ctrl.u  # the caller has reset the controller
    mon.reset(math.nan, ctrl.u)
    player.play_values(y_d.tolist(), n_hold)
    keep = ("y_d", "y", "u", "kd", "kt", "eps1", "eps2")
    out = {k: [] for k in keep}
    cols = rows.cols

    def flush() -> None:
        m = rows.n
        for k in keep:
            out[k].extend(cols[k] if m == rows.block else cols[k][:m])
        rows.n = 0

    tick, ts = cycle.tick, hal.ts_s
    ev_at = sorted(events)
    next_ev = ev_at.pop(0) if ev_at else -1
    B = rows.block
    for k in range(n):
        if k == next_ev:
            hal.set_load(events[k])
            next_ev = ev_at.pop(0) if ev_at else -1
        tick(k * ts)
        if rows.n == B:
            flush()
        if cycle.state != RUN:
            break
    flush()
    stable = cycle.state == RUN
    m = len(out["y"])
    a = np.array
    return RunLog(ts_s=ts, y_d=a(out["y_d"]), y=a(out["y"]), u=a(out["u"]), kd=a(out["kd"]), kt=a(out["kt"]),
                  eps1=a(out["eps1"]), eps2=a(out["eps2"]), stable=stable,
                  diverged_at_s=None if stable else (m - 1) * ts,
                  extra={} if stable else {"fault": cycle.log.active})


def summarize(log: RunLog, freq_hz: float, periods_metric: float = 2.0,
              max_delay_s: float = 0.02) -> dict:
    out: dict = {"stable": log.stable}
    if log.stable:
        m: TrackingMetrics = scan_metrics(log.y_d, log.y, log.ts_s, freq_hz, periods_metric, max_delay_s)
        out.update(m.as_dict())
    else:
        out.update({"max_um": math.inf, "rms_um": math.inf, "k_star": None, "diverged_at_s": log.diverged_at_s})
    out.update({"kd_final": float(log.kd[-1]), "kt_final": float(log.kt[-1]),
                "kd_min": float(np.min(log.kd)), "kd_max": float(np.max(log.kd)),
                "kt_min": float(np.min(log.kt)), "kt_max": float(np.max(log.kt))})
    # parameter drift: the largest relative deviation of kd, kt from their value 2 s into the run (runs >= 4 s)
    k0 = int(round(2.0 / log.ts_s))
    if log.stable and len(log.kd) >= 2 * k0:
        for name, g in (("kd", log.kd), ("kt", log.kt)):
            out[f"{name}_drift"] = float(np.max(np.abs(g[k0:] / g[k0] - 1.0)))
    if not all(math.isfinite(out[k]) for k in ("kd_final", "kt_final")):
        out["stable"] = False
    return out


# ---- scenarios: a config + what to run ---------------------------------------------------------------------
#: "mrairc" is the configured default adaptive law; "mrairc-mit" the MIT-rule law with normalisation and
#: projection (docs/method.md) whatever the configured law; "mrairc-paper" is Eqs. 15-16 taken literally: the
#: paper's sensitivity, no normalisation, no projection (only a huge box, so that a diverging run stays finite
#: long enough to be reported).
CONTROLLERS = ("irc", "mrairc", "mrairc-mit", "mrairc-paper")
_WIDE = dict(kd_min=-1e12, kd_max=1e12, kt_min=-1e12, kt_max=1e12, kt_kd_max=math.inf, safe=None)


@dataclass(frozen=True)
class Scenario:
    controller: str = "mrairc"
    load_g: float = 1000.0
    freq_hz: float = 10.0
    amplitude_um: float = 2.0
    offset_um: float = 10.0
    hold_s: float = 0.2
    scan_s: float = 1.0  # raster duration (at least min_periods periods)
    min_periods: int = 5
    kd0: float | None = None
    kt0: float | None = None
    gamma_d: float | None = None
    gamma_t: float | None = None
    noise_nm: float | None = None
    seed: int | None = None
    quantize: bool | None = None
    load_steps: tuple[tuple[float, float], ...] = ()  # (t_s, load_g)
    second_mode_hz: float | None = None  # an unmodelled second resonance of the stage (xi 0.02, 0.02 um/V)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {self.controller!r}")
        for name in ("load_g", "freq_hz", "amplitude_um", "offset_um", "hold_s", "scan_s", "kd0", "kt0", "gamma_d",
                     "gamma_t", "noise_nm", "second_mode_hz"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if not (self.scan_s > 0 and self.hold_s >= 0 and self.freq_hz > 0 and self.amplitude_um >= 0):
            raise ValueError("need scan_s > 0, hold_s >= 0, freq_hz > 0, amplitude_um >= 0")
        for step in self.load_steps:
            t, g = step
            if not (isinstance(t, (int, float)) and math.isfinite(t) and t >= 0):
                raise ValueError(f"load step time must be a finite number >= 0 s, got {t!r}")
            check_load_g(g)

    @property
    def periods(self) -> int:
        return max(self.min_periods, int(round(self.scan_s * self.freq_hz)))

    @property
    def raster_s(self) -> float:
        """The raster's duration as run: whole periods, at least ``min_periods`` (may differ from ``scan_s``)."""
        return self.periods / self.freq_hz

    @property
    def duration_s(self) -> float:
        """Hold + raster, as run."""
        return self.hold_s + self.raster_s


#: what each adaptive study controller is: (law name or None = the configured law, parameter overrides,
#: limit overrides)
_VARIANTS = {"mrairc": (None, {}, {}), "mrairc-mit": ("normalized", {}, {}),
             "mrairc-paper": ("paper", {"rho_d": math.inf, "rho_t": math.inf}, _WIDE)}


def make_controller(cfg: Config, built, sc: Scenario) -> Irc:
    """The controller object a scenario runs (the same classes as the daemon's)."""
    from mrairc_rt.wiring import make_adaptive  # noqa: PLC0415 (import cycle)

    if sc.controller == "irc":
        return Irc(built.discrete, built.limits, kd=sc.kd0, kt=sc.kt0)
    law, p_over, lim_over = _VARIANTS[sc.controller]
    gam = {k: v for k, v in (("gamma_d", sc.gamma_d), ("gamma_t", sc.gamma_t)) if v is not None}
    p = _dc.replace(built.params, **p_over, **gam)
    lim = _dc.replace(built.limits, **lim_over)
    c = make_adaptive(cfg, built, p, lim, kd=sc.kd0, kt=sc.kt0, law=law)
    c.on_scan(sc.freq_hz)
    return c


def simulate(cfg: Config, sc: Scenario, built=None, y_d: np.ndarray | None = None) -> tuple[dict, RunLog]:
    """Run one scenario faster than real time; returns (summary, log). The stage starts at rest at the
    scan's offset (drive at the equilibrium voltage), the controller bumplessly from there."""
    from mrairc_rt.wiring import build, build_hal  # noqa: PLC0415 (avoid an import cycle at module load)

    sil = cfg.hal.sil
    over = {}
    if sc.noise_nm is not None:
        over["noise_nm_rms"] = sc.noise_nm
    if sc.seed is not None:
        over["seed"] = sc.seed
    if sc.quantize is not None:
        over["quantize"] = sc.quantize
    if sc.second_mode_hz is not None:
        from hal.drivers.sil import ExtraModeSettings  # noqa: PLC0415

        over["extra_modes"] = (*sil.extra_modes, ExtraModeSettings(freq_hz=sc.second_mode_hz))
    dc = cfg.stage.model_for(sc.load_g).dc_gain
    u0 = sc.offset_um / dc
    over["initial_u_v"] = u0
    over["timing"] = "lockstep"
    cfg = cfg.model_copy(update={"hal": cfg.hal.model_copy(update={"driver": "sil",
                                                                    "sil": sil.model_copy(update=over)})})
    built = built or build(cfg)
    hal = build_hal(cfg, load_g=sc.load_g)
    hal.configure()
    hal.activate()
    ts = cfg.ts_s
    if y_d is None:
        y_d = raster(ts, sc.freq_hz, sc.amplitude_um, sc.offset_um, sc.periods, sc.hold_s)
    ctrl = make_controller(cfg, built, sc)
    ctrl.reset(hal.read(), u0, float(y_d[0]))
    events = {int(round(t / ts)): g for t, g in sc.load_steps}
    from mrairc_rt.wiring import fault_monitor  # noqa: PLC0415

    log = run(ctrl, hal, y_d, events=events, diverge_um=max(2.0, 5 * sc.amplitude_um), faults=fault_monitor(cfg),
              n_hold=hold_samples(sc.hold_s, ts))
    hal.deactivate()
    hal.close()
    out = summarize(log, sc.freq_hz)
    out.update(ctrl.status_fields())  # e.g. the MMST law's final load estimate (load_est_g)
    out.update({"controller": sc.controller, "load_g": sc.load_g, "freq_hz": sc.freq_hz,
                "amplitude_um": sc.amplitude_um, "offset_um": sc.offset_um, "duration_s": len(y_d) * ts,
                "samples": len(log.y)})
    return out, log


# ---- CLI: mrairc-rt simulate ---------------------------------------------------------------------------------------
#: the longest run the CLI simulates (hold + raster): the daemon's own limit for a scan (protocol MAX_SCAN_S).
#: The simulation keeps every sample of its log in memory, ~1.4 GB for 1000 s, so longer runs are refused up front.
def _max_sim_s() -> float:
    from mrairc_rt.protocol import MAX_SCAN_S  # noqa: PLC0415

    return float(MAX_SCAN_S)


def add_arguments(p) -> None:
    from mrairc_rt.argtypes import _integer, _load_step, _nonneg, _number, _positive  # noqa: PLC0415

    p.add_argument("--controller", choices=CONTROLLERS, default="mrairc",
                   help="mrairc = the configured adaptive law (default MMST); mrairc-mit = the MIT-rule law with "
                        "normalisation and projection; mrairc-paper = Eqs. 15-16 as printed")
    p.add_argument("--load-g", type=_nonneg("--load-g"), default=1000.0, help="the stage's load, g (0-1500)")
    p.add_argument("--freq-hz", type=_positive("--freq-hz"), default=10.0,
                   help="raster frequency, Hz (at most a tenth of the loop rate, and 1000)")
    p.add_argument("--amplitude-um", type=_nonneg("--amplitude-um"), default=2.0, help="peak-to-peak, um")
    p.add_argument("--offset-um", type=_nonneg("--offset-um"), default=10.0,
                   help="raster centre, um (the raster must stay in the reference range and within the drive's reach)")
    p.add_argument("--hold-s", type=_nonneg("--hold-s"), default=0.2, help="hold at the offset before the raster, s")
    p.add_argument("--duration-s", type=_positive("--duration-s"), default=1.0,
                   help=f"raster duration, s: rounded to whole periods, at least 5 periods; hold + raster <= "
                        f"{_max_sim_s():g} s")
    p.add_argument("--kd0", type=_positive("--kd0"), default=None, help="initial kd (default Eq. 6)")
    p.add_argument("--kt0", type=_positive("--kt0"), default=None, help="initial kt (default config, 258)")
    p.add_argument("--gamma-d", type=_number("--gamma-d"), default=None, help="adaptation gain (default: config)")
    p.add_argument("--gamma-t", type=_number("--gamma-t"), default=None, help="adaptation gain (default: config)")
    p.add_argument("--noise-nm", type=_nonneg("--noise-nm"), default=None, help="sensor noise, nm RMS")
    p.add_argument("--seed", type=_integer("--seed"), default=None, help="noise seed")
    p.add_argument("--quantize", action="store_true", default=None, help="16-bit DAC/ADC quantisation on")
    p.add_argument("--load-step", type=_load_step, action="append", default=[], metavar="T_S:LOAD_G",
                   help="a live load change at T_S seconds from the start of the hold (repeatable; before the end)")
    p.add_argument("--second-mode-hz", type=_positive("--second-mode-hz"), default=None,
                   help="add an unmodelled second resonance to the stage at this frequency")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def check_scenario_flags(cfg: Config, sc: Scenario) -> dict:
    """Refuse what ``simulate`` cannot run, naming the flag and the limit, before anything is allocated; returns
    the run's plan (sample counts). Limits are the daemon's for a scan (protocol.Bounds)."""
    from mrairc_rt.control.trajectory import hold_samples, scan_samples  # noqa: PLC0415
    from mrairc_rt.protocol import Bounds  # noqa: PLC0415

    b = Bounds.from_config(cfg)
    ts = cfg.ts_s
    if sc.freq_hz > b.freq_max_hz:
        raise ValueError(f"--freq-hz must be <= {b.freq_max_hz:g} Hz (1000 Hz, and at most a tenth of the loop rate "
                         f"{cfg.loop.rate_hz:g} Hz, as for the daemon's scans), got {sc.freq_hz:g}")
    n_hold, n_raster = hold_samples(sc.hold_s, ts), scan_samples(sc.periods, sc.freq_hz, ts)
    total_s = (n_hold + n_raster) * ts
    limit = _max_sim_s()
    if total_s > limit:
        raise ValueError(f"--duration-s/--hold-s: the run would last {total_s:.6g} s (hold {sc.hold_s:g} s + raster "
                         f"{sc.periods} periods at {sc.freq_hz:g} Hz = {sc.raster_s:.6g} s); the limit is {limit:g} s "
                         f"(the daemon's longest scan; the simulation keeps every sample in memory)")
    lo, hi = sc.offset_um - sc.amplitude_um / 2, sc.offset_um + sc.amplitude_um / 2
    if lo < b.y_min_um or hi > b.y_max_um:
        raise ValueError(f"--offset-um/--amplitude-um: the raster spans [{lo:g}, {hi:g}] um, outside the reference "
                         f"range [{b.y_min_um:g}, {b.y_max_um:g}] um (the sensor range within the fault window)")
    ch = cfg.hal.chain.spec()
    for g in (sc.load_g, *(g for _, g in sc.load_steps)):
        dc = cfg.stage.model_for(g).dc_gain
        reach = ch.u_max_v * dc
        if hi > reach:
            raise ValueError(f"--offset-um/--amplitude-um: the raster's top ({hi:g} um) is beyond the stage's reach at "
                             f"{g:g} g: {reach:.4g} um at the drive's maximum {ch.u_max_v:g} V ({dc:.4g} um/V)")
    for t, g in sc.load_steps:
        if t >= total_s:
            raise ValueError(f"--load-step {t:g}:{g:g}: {t:g} s is not before the end of the run ({total_s:.6g} s = "
                             f"hold {sc.hold_s:g} s + raster {sc.raster_s:.6g} s)")
    return {"samples_hold": n_hold, "samples_raster": n_raster, "duration_s": total_s}


def main(args) -> int:
    import time  # noqa: PLC0415

    from mrairc_rt.argtypes import _json  # noqa: PLC0415
    from mrairc_rt.config import load_config  # noqa: PLC0415

    cfg = load_config(args.config)
    sc = Scenario(controller=args.controller, load_g=args.load_g, freq_hz=args.freq_hz,
                  amplitude_um=args.amplitude_um, offset_um=args.offset_um, hold_s=args.hold_s,
                  scan_s=args.duration_s, kd0=args.kd0, kt0=args.kt0, gamma_d=args.gamma_d, gamma_t=args.gamma_t,
                  noise_nm=args.noise_nm, seed=args.seed, quantize=args.quantize,
                  load_steps=tuple(args.load_step), second_mode_hz=args.second_mode_hz)
    plan = check_scenario_flags(cfg, sc)
    t0 = time.perf_counter()
    out, _ = simulate(cfg, sc)
    wall = time.perf_counter() - t0
    ts = cfg.ts_s
    # what was run, honestly: the raster is whole periods (at least 5), so it can differ from --duration-s; times
    # are sample counts x ts, rounded to 1 ns for presentation (0.7, not 0.7000000000000001)
    out.update({"duration_s": round(out["duration_s"], 9), "hold_s": round(plan["samples_hold"] * ts, 9),
                "raster_s": round(plan["samples_raster"] * ts, 9), "raster_s_requested": args.duration_s,
                "raster_periods": sc.periods, "samples_hold": plan["samples_hold"],
                "samples_raster": plan["samples_raster"], "wall_s": round(wall, 3)})
    if abs(out["raster_s"] - args.duration_s) > ts / 2:
        out["note"] = (f"the raster runs whole periods, at least {sc.min_periods}: --duration-s {args.duration_s:g} at "
                       f"{sc.freq_hz:g} Hz gives {sc.periods} periods = {out['raster_s']:g} s")
    if args.json:
        print(_json(out))
    else:
        for k, v in out.items():
            print(f"{k:>18}: {v}")
    return 0 if out["stable"] else 3
