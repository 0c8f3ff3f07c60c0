"""The oracle: the best FIXED-gain IRC (kd, kt) for a scenario, found by numerical search. Adaptation can't be
expected to beat the best constant gains by much, so it is the yardstick for MRAIRC (issue 4).

Search: a log-spaced grid over (kd, kt) restricted to gains whose discrete loop is stable on the scenario's
plant (closed-loop poles, no simulation needed to reject), then Nelder-Mead in log coordinates from the best
grid point. Objective: the Eq. 22 RMS of the simulated scenario (the same simulation as ``simulate``).
Offline code.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import minimize

from mrairc_rt.wiring import build
from mrairc_rt.config import Config
from mrairc_rt.control.discrete import is_stable
from mrairc_rt.study.sim import Scenario, simulate


def _rms(cfg: Config, built, sc: Scenario, kd: float, kt: float) -> tuple[float, dict]:
    s, _ = simulate(cfg, dataclasses.replace(sc, controller="irc", kd0=kd, kt0=kt), built)
    return (s["rms_um"] if s["stable"] else math.inf), s


def _unconstrained(cfg: Config) -> Config:
    return cfg.model_copy(update={"controller": cfg.controller.model_copy(update={
        "limits": cfg.controller.limits.model_copy(update={
            "kd_min": 1.0, "kd_max": 1e6, "kt_min": 1.0, "kt_max": 1e6, "kt_kd_max": None,
            "safe_set": cfg.controller.limits.safe_set.model_copy(update={"enabled": False})})})})


def _search(cost, starts, max_evals: int, xatol: float, fatol: float) -> tuple:
    """The best of ``cost(kd, kt)`` over ``starts`` (gain pairs; ``None`` = infeasible, skipped), then Nelder-Mead
    in log gains from it (infeasible = 1e3), kept only if better. Returns (value, kd, kt, feasible starts,
    Nelder-Mead evaluations); kd is None when no start is feasible with a finite cost."""
    best: tuple[float, float | None, float | None] = (math.inf, None, None)
    n_ok = 0
    for kd, kt in starts:
        v = cost(kd, kt)
        if v is None:
            continue
        n_ok += 1
        if v < best[0]:
            best = (v, kd, kt)
    if best[1] is None or max_evals <= 0:
        return (*best, n_ok, 0)

    def f(x):
        v = cost(math.exp(x[0]), math.exp(x[1]))
        return 1e3 if v is None else v

    res = minimize(f, [math.log(best[1]), math.log(best[2])], method="Nelder-Mead",
                   options={"maxfev": max_evals, "xatol": xatol, "fatol": fatol})
    if res.fun < best[0]:
        best = (float(res.fun), math.exp(res.x[0]), math.exp(res.x[1]))
    return (*best, n_ok, int(res.nfev))


def _grid(kd_range, kt_range, n_grid: int) -> list[tuple[float, float]]:
    return [(float(kd), float(kt)) for kd in np.geomspace(*kd_range, n_grid) for kt in np.geomspace(*kt_range, n_grid)]


def robust_gains(cfg: Config, freq_hz: float, loads_g: tuple[float, ...], oracle_rms_um: tuple[float, ...],
                 seeds: tuple[tuple[float, float], ...] = (), safe=None, n_grid: int = 5, max_evals: int = 60,
                 kd_range=(300.0, 15000.0), kt_range=(50.0, 800.0)) -> dict:
    """Fixed gains that minimise the WORST ratio RMS(load) / oracle_rms(load) over ``loads_g`` (one schedule
    row's cell: the row's load and the loads half-way to its neighbours), stable for all of them and inside
    ``safe``. The RMS surface (Eq. 22 at the MAX-optimal delay of Eq. 21) is discontinuous in the gains where
    k* jumps, so an oracle optimum often sits on the edge of a cliff: 10 g off, the same gains cost 1.4x.
    Minimising the worst ratio keeps the row off the cliffs of its whole cell, and normalising by each load's
    own oracle keeps the heaviest load of the cell (largest RMS) from dominating. Start: the best of
    ``seeds`` (e.g. the oracle gains of the cell's loads) and a coarse grid, then Nelder-Mead in log gains."""
    if len(loads_g) != len(oracle_rms_um) or not loads_g:
        raise ValueError("one oracle RMS per load")
    cfg = _unconstrained(cfg)
    built = build(cfg)
    scs = [Scenario(controller="irc", load_g=g, freq_hz=freq_hz) for g in loads_g]
    plants = [cfg.stage.model_for(g) for g in loads_g]
    d, ts, delay = built.design.d, cfg.ts_s, cfg.loop.compute_delay_samples

    def ratios(kd, kt):
        if not (all(is_stable(p, d, kd, kt, ts, delay, 1e-4) for p in plants)
                and (safe is None or safe.contains(kd, kt))):
            return None
        return [_rms(cfg, built, c, kd, kt)[0] / o for c, o in zip(scs, oracle_rms_um)]

    def worst(kd, kt):
        r = ratios(kd, kt)
        return None if r is None else max(r)

    starts = [(float(kd), float(kt)) for kd, kt in seeds] + _grid(kd_range, kt_range, n_grid)
    _, kd, kt, _, _ = _search(worst, starts, max_evals, xatol=0.003, fatol=1e-4)
    if kd is None:
        raise ValueError(f"no gains stable for every load of {loads_g} inside the safe set")
    r = ratios(kd, kt)
    return {"freq_hz": freq_hz, "loads_g": list(loads_g), "kd": kd, "kt": kt, "worst_ratio": max(r),
            "ratios": r, "oracle_rms_um": list(oracle_rms_um), "seeds": [list(x) for x in seeds]}


def schedule_seeds(cfg: Config, sc: Scenario) -> tuple[tuple[float, float], ...]:
    """The configured MMST schedule's gains for the scenario's load and frequency, as an extra start for the
    oracle: the yardstick is then never worse than the schedule's own fixed gains (a search that misses a
    narrow basin would otherwise flatter the adaptive law with ratios below 1). () without a schedule."""
    from mrairc_rt.wiring import build_schedule  # noqa: PLC0415

    try:
        return (build_schedule(cfg).lookup(sc.load_g, sc.freq_hz),)
    except (FileNotFoundError, ValueError):
        return ()


def oracle(cfg: Config, sc: Scenario, n_grid: int = 12, kd_range=(300.0, 15000.0), kt_range=(50.0, 800.0),
           refine: bool = True, max_evals: int = 60, safe=None, seeds: tuple[tuple[float, float], ...] = ()) -> dict:
    """Best fixed gains for ``sc`` (its controller field is ignored). With ``safe`` (a SafeSet), only gains
    inside it are considered: the best gains that are also stable for every load of the envelope. ``seeds``:
    gains tried beside the grid (the refinement starts from the best of all)."""
    # unconstrained by the run-time box: the oracle searches every gain the loop is stable with
    cfg = _unconstrained(cfg)
    built = build(cfg)
    plant = cfg.stage.model_for(sc.load_g)
    d, ts, delay = built.design.d, cfg.ts_s, cfg.loop.compute_delay_samples

    def rms(kd, kt):
        if not is_stable(plant, d, kd, kt, ts, delay, 1e-4) or (safe is not None and not safe.contains(kd, kt)):
            return None
        return _rms(cfg, built, sc, kd, kt)[0]

    starts = _grid(kd_range, kt_range, n_grid) + [(float(a), float(b)) for a, b in seeds]
    _, kd, kt, n_ok, n_nm = _search(rms, starts, max_evals if refine else 0, xatol=0.01, fatol=1e-6)
    if kd is None:
        raise ValueError("no stable fixed gains found in the search box")
    evals = n_ok + n_nm
    r, s = _rms(cfg, built, sc, kd, kt)
    return {"load_g": sc.load_g, "freq_hz": sc.freq_hz, "amplitude_um": sc.amplitude_um, "kd": kd, "kt": kt,
            "rms_um": r, "max_um": s["max_um"], "k_star": s["k_star"], "evaluations": evals}


# ---- CLI: mrairc-rt oracle -----------------------------------------------------------------------------------------
def add_arguments(p) -> None:
    from mrairc_rt.argtypes import _nonneg, _positive  # noqa: PLC0415

    p.add_argument("--load-g", type=_nonneg("--load-g"), default=1000.0)
    p.add_argument("--freq-hz", type=_positive("--freq-hz"), default=10.0)
    p.add_argument("--amplitude-um", type=_nonneg("--amplitude-um"), default=2.0)
    p.add_argument("--offset-um", type=_nonneg("--offset-um"), default=10.0)
    p.add_argument("--duration-s", type=_positive("--duration-s"), default=1.0)
    p.add_argument("--json", action="store_true")


def main(args) -> int:
    import time  # noqa: PLC0415

    from mrairc_rt.argtypes import _json  # noqa: PLC0415
    from mrairc_rt.config import load_config  # noqa: PLC0415

    cfg = load_config(args.config)
    sc = Scenario(controller="irc", load_g=args.load_g, freq_hz=args.freq_hz, amplitude_um=args.amplitude_um,
                  offset_um=args.offset_um, scan_s=args.duration_s)
    t0 = time.perf_counter()
    out = oracle(cfg, sc, seeds=schedule_seeds(cfg, sc))
    out["wall_s"] = time.perf_counter() - t0
    print(_json(out) if args.json else "\n".join(f"{k:>12}: {v}" for k, v in out.items()))
    return 0
