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

from mrairc_rt.build import build
from mrairc_rt.config import Config
from mrairc_rt.discrete import is_stable
from mrairc_rt.sim import Scenario, simulate


def _rms(cfg: Config, built, sc: Scenario, kd: float, kt: float) -> tuple[float, dict]:
    s, _ = simulate(cfg, dataclasses.replace(sc, controller="irc", kd0=kd, kt0=kt), built)
    return (s["rms_um"] if s["stable"] else math.inf), s


def _unconstrained(cfg: Config) -> Config:
    return cfg.model_copy(update={"controller": cfg.controller.model_copy(update={
        "limits": cfg.controller.limits.model_copy(update={
            "kd_min": 1.0, "kd_max": 1e6, "kt_min": 1.0, "kt_max": 1e6, "kt_kd_max": None,
            "safe_set": cfg.controller.limits.safe_set.model_copy(update={"enabled": False})})})})


def oracle_column(cfg: Config, loads_g: tuple[float, ...], freq_hz: float, safe=None, n_grid: int = 10,
                  first_evals: int = 80, next_evals: int = 40, coarse: int = 6, jump: float = 0.85,
                  robust_g: float = 0.0) -> list[dict]:
    """Oracle gains along increasing loads at one scan frequency, by continuation: a thorough search at the
    first load, then each next load starts from the previous optimum (Nelder-Mead in log gains). The RMS
    surface is a narrow, bumpy valley with many near-equal optima; continuation follows ONE branch of it, so
    the table is smooth in load and interpolating between rows stays near the valley. A coarse grid is also
    evaluated at each load and taken instead only when it is clearly better (by the factor ``jump``).
    With ``robust_g`` > 0 each row minimises the WORST RMS over the loads load - robust_g, load, load + robust_g
    (clipped to the table's range): gains that hold up when the load estimate is off, or between rows."""
    cfg = _unconstrained(cfg)
    built = build(cfg)
    out = []
    prev = None
    lo_g, hi_g = min(loads_g), max(loads_g)
    d, ts, delay = built.design.d, cfg.ts_s, cfg.hal.sil.compute_delay_samples
    for load in loads_g:
        sc = Scenario(controller="irc", load_g=load, freq_hz=freq_hz)
        around = sorted({min(hi_g, max(lo_g, load + k * robust_g)) for k in (-1, 0, 1)})
        scs = [Scenario(controller="irc", load_g=g, freq_hz=freq_hz) for g in around]
        plants = [cfg.stage.model_for(g) for g in around]

        def ok(kd, kt):
            return all(is_stable(p, d, kd, kt, ts, delay, 1e-4) for p in plants) and (
                safe is None or safe.contains(kd, kt))

        def f(x):
            kd, kt = math.exp(x[0]), math.exp(x[1])
            return max(_rms(cfg, built, c, kd, kt)[0] for c in scs) if ok(kd, kt) else 1e3

        cands = []
        n = n_grid if prev is None else coarse
        for kd in np.geomspace(300.0, 15000.0, n):
            for kt in np.geomspace(50.0, 800.0, n):
                if ok(kd, kt):
                    cands.append((f([math.log(kd), math.log(kt)]), math.log(kd), math.log(kt)))
        grid_best = min(cands) if cands else (math.inf, 0.0, 0.0)
        if prev is None:
            start = grid_best
        else:
            warm = (f(prev), prev[0], prev[1])
            start = grid_best if grid_best[0] < jump * warm[0] else warm
        res = minimize(f, [start[1], start[2]], method="Nelder-Mead",
                       options={"maxfev": first_evals if prev is None else next_evals, "xatol": 0.005,
                                "fatol": 1e-7, "initial_simplex": None})
        x = res.x if res.fun <= start[0] else np.array([start[1], start[2]])
        prev = (float(x[0]), float(x[1]))
        kd, kt = math.exp(prev[0]), math.exp(prev[1])
        r, s = _rms(cfg, built, sc, kd, kt)
        out.append({"load_g": load, "freq_hz": freq_hz, "kd": kd, "kt": kt, "rms_um": r, "max_um": s["max_um"],
                    "worst_rms_um": float(f(prev)) if robust_g > 0 else r})
    return out


def oracle(cfg: Config, sc: Scenario, n_grid: int = 12, kd_range=(300.0, 15000.0), kt_range=(50.0, 800.0),
           refine: bool = True, max_evals: int = 60, safe=None) -> dict:
    """Best fixed gains for ``sc`` (its controller field is ignored). With ``safe`` (a SafeSet), only gains
    inside it are considered: the best gains that are also stable for every load of the envelope."""
    # unconstrained by the run-time box: the oracle searches every gain the loop is stable with
    cfg = _unconstrained(cfg)
    built = build(cfg)
    plant = cfg.stage.model_for(sc.load_g)
    d, ts, delay = built.design.d, cfg.ts_s, cfg.hal.sil.compute_delay_samples
    best = (math.inf, None, None, None)
    evals = 0
    for kd in np.geomspace(*kd_range, n_grid):
        for kt in np.geomspace(*kt_range, n_grid):
            if not is_stable(plant, d, kd, kt, ts, delay, 1e-4) or (safe is not None and not safe.contains(kd, kt)):
                continue
            r, s = _rms(cfg, built, sc, float(kd), float(kt))
            evals += 1
            if r < best[0]:
                best = (r, float(kd), float(kt), s)
    if best[1] is None:
        raise ValueError("no stable fixed gains found in the search box")
    if refine:
        def f(x):
            kd, kt = math.exp(x[0]), math.exp(x[1])
            if not is_stable(plant, d, kd, kt, ts, delay, 1e-4) or (safe is not None and not safe.contains(kd, kt)):
                return 1e3
            return _rms(cfg, built, sc, kd, kt)[0]

        res = minimize(f, [math.log(best[1]), math.log(best[2])], method="Nelder-Mead",
                       options={"maxfev": max_evals, "xatol": 0.01, "fatol": 1e-6})
        evals += res.nfev
        if res.fun < best[0]:
            kd, kt = math.exp(res.x[0]), math.exp(res.x[1])
            r, s = _rms(cfg, built, sc, kd, kt)
            best = (r, kd, kt, s)
    r, kd, kt, s = best
    return {"load_g": sc.load_g, "freq_hz": sc.freq_hz, "amplitude_um": sc.amplitude_um, "kd": kd, "kt": kt,
            "rms_um": r, "max_um": s["max_um"], "k_star": s["k_star"], "evaluations": evals}
