"""The oracle: the best FIXED-gain IRC (kd, kt) for a scenario, found by numerical search. Adaptation can't be
expected to beat the best constant gains by much, so it is the yardstick for MRAIRC (issue 4). Offline code.

Objectives (``OBJECTIVES``), for one scenario or the worst over a schedule row's cell of loads:
* ``rms``: the Eq. 22 RMS (over a cell: the worst ratio RMS / RMS* of each load's own rms-oracle);
* ``max``: the Eq. 22 MAX (over a cell: the worst ratio MAX / MAX*);
* ``balanced``: in this order, never worse than the fixed IRC design in RMS or MAX at any load, the peak
  error ``BALANCED_MARGIN`` (12 %) below IRC's as far as that allows, the smallest RMS ratio (``score``;
  docs/method.md section 4 says why this and not a symmetric compromise, and why 12 %).

Search: gains whose closed loop (the linear part of the run: plant, extra modes, delay, integrators) has a
pole outside |z| < 1 - 1e-4, or that lie outside ``safe``, are rejected without a run; the rest are
evaluated by the fast path (``fastsim``: exact, batched) where the scenario is LTI: a start grid as one batch,
batched local grids around the best (``LOCAL_LEVELS``), then Nelder-Mead in log gains from the best. A scenario the fast path refuses (noise, quantisation, a load step) is searched on
its LTI part (the same scenario without them) and the best ``tick_candidates`` gains found there are
measured by the per-tick simulation of the real scenario, with ``tick_evals`` more Nelder-Mead steps per tick
from the best: every number reported is then measured on the real scenario. A run the fast path finds
saturating is measured per tick as well.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import minimize

from mrairc_rt.config import Config
from mrairc_rt.study.fastsim import OK, REJECTED, SATURATED, FixedGainEvaluator, built_for
from mrairc_rt.study.sim import Scenario, simulate

OBJECTIVES = ("rms", "max", "balanced")
#: balanced: the peak error this fraction below the fixed IRC design's (at every load of a cell) is the target:
#: the 10 % of issue 9 and 2 % so that the design value does not sit on it (docs/method.md section 4)
BALANCED_MARGIN = 0.12
#: the balanced objective's order: never worse than IRC (a relative excess over IRC's MAX or RMS costs
#: _GUARD per unit), then the peak target (_TARGET per unit of relative excess), then the RMS ratio
_GUARD = 1000.0
_TARGET = 100.0
_POLE_MARGIN = 1e-4


def _unconstrained(cfg: Config) -> Config:
    return cfg.model_copy(update={"controller": cfg.controller.model_copy(update={
        "limits": cfg.controller.limits.model_copy(update={
            "kd_min": 1.0, "kd_max": 1e6, "kt_min": 1.0, "kt_max": 1e6, "kt_kd_max": None,
            "safe_set": cfg.controller.limits.safe_set.model_copy(update={"enabled": False})})})})


@dataclasses.dataclass(frozen=True)
class Refs:
    """Per load of a cell: the rms and max normalisers (the oracles RMS*, MAX*) and the fixed IRC design's RMS
    and MAX there (the balanced objective's guards; inf = none)."""

    rms: tuple[float, ...]
    max: tuple[float, ...]
    irc_rms: tuple[float, ...] = ()
    irc_max: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.rms)
        for name in ("irc_rms", "irc_max"):
            if not getattr(self, name):
                object.__setattr__(self, name, (math.inf,) * n)
        if not (len(self.max) == len(self.irc_rms) == len(self.irc_max) == n):
            raise ValueError("one reference per load")

    @classmethod
    def raw(cls, n: int = 1) -> "Refs":
        return cls((1.0,) * n, (1.0,) * n)

    @property
    def cap(self) -> tuple[float, ...]:
        """The balanced objective's MAX target: ``BALANCED_MARGIN`` below IRC's."""
        return tuple((1.0 - BALANCED_MARGIN) * m for m in self.irc_max)


def score(objective: str, rms: np.ndarray, mx: np.ndarray, refs: Refs) -> np.ndarray:
    """The objective of gains with these per-load metrics (last axis = the cell's loads); inf if any is.

    balanced = worst RMS/RMS* + _TARGET x (relative excess of the worst MAX over 0.88 x IRC's)
               + _GUARD x (relative excess of MAX over IRC's + relative excess of RMS over IRC's):
    lexicographic in effect (a 1e-3 relative excess outweighs RMS/RMS* = 1.1): no worse than IRC in either
    index, then the peak 12 % below IRC's as far as that allows, then the smallest RMS."""
    rms = np.asarray(rms, float)
    mx = np.asarray(mx, float)
    r = np.max(rms / np.asarray(refs.rms), axis=-1)
    m = np.max(mx / np.asarray(refs.max), axis=-1)
    if objective == "rms":
        out = r
    elif objective == "max":
        out = m
    elif objective == "balanced":
        def over(x, ref):
            return np.maximum(np.max(x / np.asarray(ref), axis=-1) - 1.0, 0.0)

        out = r + _TARGET * over(mx, refs.cap) + _GUARD * (over(mx, refs.irc_max) + over(rms, refs.irc_rms))
    else:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    bad = ~(np.all(np.isfinite(rms), axis=-1) & np.all(np.isfinite(mx), axis=-1))
    return np.where(bad, math.inf, out)


class CellEvaluator:
    """Fixed gains on a scenario at each load of a cell: (RMS, MAX) per load, by the fast path where it
    applies, else (and for runs it finds saturating) by the per-tick simulation. ``feasible`` is the pole
    test (every load) and the ``safe`` set.

    ``links`` ((load, kd_nb, kt_nb), ...) add columns where the gains are the midpoint of the candidate's and a
    neighbouring schedule row's, at the load half-way to it: what the schedule interpolates there."""

    def __init__(self, cfg: Config, sc: Scenario, loads_g: tuple[float, ...], safe=None, links=()) -> None:
        self.cfg = _unconstrained(cfg)
        self.built = built_for(self.cfg)
        self.sc = dataclasses.replace(sc, controller="irc")
        self.cell = tuple(float(g) for g in loads_g)
        self.loads = self.cell + tuple(float(h) for h, _, _ in links)
        self._nb = np.array([[math.nan, math.nan]] * len(self.cell) + [[float(a), float(b)] for _, a, b in links])
        self.safe = safe
        self.lin = FixedGainEvaluator(self.cfg, self.sc, self.built, require_lti=False)
        self.lti = self.lin.why_not is None
        # a load step visits more plants: the gains must be stable on every one of them
        self.visited = tuple(sorted({g for _, g in self.sc.load_steps} - set(self.cell)))
        self.counts = {"fast": 0, "ticks": 0}

    def _columns(self, kd, kt) -> tuple[np.ndarray, np.ndarray]:
        """Per candidate and column, the gains run there: (B, L) each."""
        kd = np.asarray(kd, float)[:, None]
        kt = np.asarray(kt, float)[:, None]
        link = ~np.isnan(self._nb[:, 0])
        ckd = np.where(link, 0.5 * (kd + self._nb[:, 0]), kd)
        ckt = np.where(link, 0.5 * (kt + self._nb[:, 1]), kt)
        return ckd, ckt

    def _in_safe(self, kd, kt) -> np.ndarray:
        if self.safe is None:
            return np.ones(len(np.atleast_1d(kd)), bool)
        return np.array([self.safe.contains(float(a), float(b)) for a, b in zip(np.atleast_1d(kd), np.atleast_1d(kt))])

    def feasible(self, kd, kt) -> np.ndarray:
        kd, kt = np.atleast_1d(np.asarray(kd, float)), np.atleast_1d(np.asarray(kt, float))
        ckd, ckt = self._columns(kd, kt)
        loads = np.broadcast_to(np.array(self.loads), ckd.shape)
        ok = self.lin.stable(loads.ravel(), ckd.ravel(), ckt.ravel(), _POLE_MARGIN).reshape(ckd.shape).all(axis=1)
        for g in self.visited:
            ok &= self.lin.stable(np.full(len(kd), g), kd, kt, _POLE_MARGIN)
        return ok & self._in_safe(kd, kt)

    def evaluate(self, kd: float, kt: float, per_tick: bool = False):
        """One pair of gains: None if infeasible, else (RMS, MAX), each (1, n_columns) (the fast path tests the
        poles on the loops it builds anyway: one pass)."""
        if not self._in_safe(kd, kt)[0]:
            return None
        if per_tick or not self.lti or self.visited:
            return self.metrics([kd], [kt], per_tick) if self.feasible([kd], [kt])[0] else None
        ckd, ckt = self._columns([kd], [kt])
        r = self.lin.run(self.loads, ckd[0], ckt[0], pole_margin=_POLE_MARGIN)
        self.counts["fast"] += len(self.loads)
        if np.any(r["status"] == REJECTED):
            return None
        rms, mx = r["rms_um"][None, :].copy(), r["max_um"][None, :].copy()
        for j in np.nonzero(r["status"] == SATURATED)[0]:
            rms[0, j], mx[0, j] = self.ticks(dataclasses.replace(self.sc, load_g=self.loads[j]), ckd[0, j], ckt[0, j])
        return rms, mx

    def ticks(self, sc: Scenario, kd: float, kt: float) -> tuple[float, float]:
        self.counts["ticks"] += 1
        s, _ = simulate(self.cfg, dataclasses.replace(sc, kd0=float(kd), kt0=float(kt)), self.built)
        return (s["rms_um"], s["max_um"]) if s["stable"] else (math.inf, math.inf)

    def metrics(self, kd, kt, per_tick: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(RMS, MAX), each (B, n_columns). ``per_tick``: the real scenario by the per-tick simulation; else the
        fast path (for a non-LTI scenario: its LTI part, the worst over the loads a load step visits)."""
        ckd, ckt = self._columns(kd, kt)
        nb, nl = ckd.shape
        rms, mx = np.full((nb, nl), math.inf), np.full((nb, nl), math.inf)
        if per_tick:
            for i in range(nb):
                for j, g in enumerate(self.loads):
                    rms[i, j], mx[i, j] = self.ticks(dataclasses.replace(self.sc, load_g=g), ckd[i, j], ckt[i, j])
            return rms, mx
        ev = self.lin if self.lti else _lti_part(self)
        loads = np.broadcast_to(np.array(self.loads), ckd.shape)
        r = ev.run(loads.ravel(), ckd.ravel(), ckt.ravel())
        self.counts["fast"] += nb * nl
        rms[:], mx[:] = r["rms_um"].reshape(nb, nl), r["max_um"].reshape(nb, nl)
        for i, j in zip(*np.nonzero(r["status"].reshape(nb, nl) == SATURATED)):
            rms[i, j], mx[i, j] = self.ticks(dataclasses.replace(ev.sc, load_g=self.loads[j]), ckd[i, j], ckt[i, j])
        for g in self.visited:  # the surrogate of a load step: the worst of the loads it visits
            rv = ev.run(np.full(nb, g), ckd[:, 0], ckt[:, 0])
            self.counts["fast"] += nb
            rms[:, 0] = np.maximum(rms[:, 0], rv["rms_um"])
            mx[:, 0] = np.maximum(mx[:, 0], rv["max_um"])
        return rms, mx


def _lti_part(ev: CellEvaluator) -> FixedGainEvaluator:
    """The scenario without what makes it non-LTI (noise, quantisation, load steps): the surrogate a non-LTI
    scenario is searched on."""
    part = getattr(ev, "_part", None)
    if part is None:
        sc = dataclasses.replace(ev.sc, noise_nm=0.0, quantize=False, load_steps=())
        cfg = ev.cfg.model_copy(update={"hal": ev.cfg.hal.model_copy(update={
            "sil": ev.cfg.hal.sil.model_copy(update={"noise_nm_rms": 0.0, "quantize": False, "hysteresis": None})})})
        part = ev._part = FixedGainEvaluator(cfg, sc, ev.built)
    return part


def safe_grid(safe, n_kd: int, n_kt: int, kt_min: float = 50.0) -> list[tuple[float, float]]:
    """An ``n_kd`` x ``n_kt`` grid inside the all-load stable set: kd log-spaced over its range, kt log-spaced
    from ``kt_min`` to the set's bound at that kd."""
    out = []
    for kd in np.geomspace(safe.kd_min, safe.kd_max, n_kd):
        top = safe.kt_limit(float(kd))
        out += [(float(kd), float(kt)) for kt in np.geomspace(min(kt_min, top), top, n_kt)
                if safe.contains(float(kd), float(kt))]
    return out


def _grid(kd_range, kt_range, n_grid: int) -> list[tuple[float, float]]:
    return [(float(kd), float(kt)) for kd in np.geomspace(*kd_range, n_grid) for kt in np.geomspace(*kt_range, n_grid)]


def _nelder_mead(cost, x0: tuple[float, float], max_evals: int, xatol: float, fatol: float):
    """Nelder-Mead in log gains from ``x0``; ``cost(kd, kt)`` -> value or None (infeasible = 1e3)."""
    def f(x):
        v = cost(math.exp(x[0]), math.exp(x[1]))
        return 1e3 if v is None or not math.isfinite(v) else v

    res = minimize(f, [math.log(x0[0]), math.log(x0[1])], method="Nelder-Mead",
                   options={"maxfev": max_evals, "xatol": xatol, "fatol": fatol})
    return float(res.fun), math.exp(res.x[0]), math.exp(res.x[1]), int(res.nfev)


class Starts(tuple):
    """(feasible gains (B, 2), RMS (B, L), MAX (B, L)) of a batch of starts, evaluated once for several searches."""


def evaluate_starts(ev: CellEvaluator, starts) -> Starts:
    starts = np.array([(float(a), float(b)) for a, b in starts], float).reshape(-1, 2)
    feas = ev.feasible(starts[:, 0], starts[:, 1]) if len(starts) else np.zeros(0, bool)
    cand = starts[feas]
    if not len(cand):
        return Starts((cand, np.zeros((0, len(ev.loads))), np.zeros((0, len(ev.loads)))))
    rms, mx = ev.metrics(cand[:, 0], cand[:, 1])
    return Starts((cand, rms, mx))


#: batched local grids after the starts: (points per axis, half-span of log kd, half-span of log kt, how many
#: of the best distinct points so far each level is centred on). The RMS surface has narrow valleys (k* jumps
#: across a fraction of a percent of kt), which Nelder-Mead alone, from one start, often steps over.
LOCAL_LEVELS = ((5, 0.25, 0.06, 2), (5, 0.06, 0.015, 1))


def _local_grid(kd: float, kt: float, n: int, skd: float, skt: float) -> list[tuple[float, float]]:
    return [(kd * math.exp(a), kt * math.exp(b)) for a in np.linspace(-skd, skd, n) for b in np.linspace(-skt, skt, n)]


def search(ev: CellEvaluator, objective: str, refs: Refs, starts, max_evals: int, xatol: float = 0.01,
           fatol: float = 1e-6, tick_candidates: int = 4, tick_evals: int = 12, local=LOCAL_LEVELS,
           from_start: bool = False) -> dict:
    """The gains that minimise ``objective`` on ``ev``'s cell: ``starts`` (gain pairs evaluated as one batch, or
    a ``Starts`` already evaluated), then the batched local grids ``local`` around the best, then Nelder-Mead
    from the best. A non-LTI scenario: the search runs on its LTI part, then its best ``tick_candidates`` and
    ``tick_evals`` Nelder-Mead steps are measured per tick on the real scenario. Returns the gains, the score,
    per-load RMS and MAX, and the evaluation counts; kd is None when no start is feasible. ``from_start``:
    Nelder-Mead also from the best start itself (the search before the local grids), keeping the better."""
    cand, rms, mx = starts if isinstance(starts, Starts) else evaluate_starts(ev, starts)
    out = {"kd": None, "kt": None, "score": math.inf, "rms_um": None, "max_um": None, "objective": objective,
           "feasible_starts": int(len(cand))}
    if not len(cand):
        return {**out, "evaluations": dict(ev.counts)}
    sc = score(objective, rms, mx, refs)
    pool = [(float(v), float(a), float(b)) for v, (a, b) in zip(sc, cand) if math.isfinite(v)]

    def cost(kd, kt, per_tick=False):
        rm = ev.evaluate(kd, kt, per_tick)
        return None if rm is None else float(score(objective, rm[0], rm[1], refs)[0])

    for n, skd, skt, k in local if max_evals > 0 else ():
        centres = []
        for v, a, b in sorted(pool):  # the best k points that are not in one another's grid
            if all(abs(math.log(a / c[0])) > skd or abs(math.log(b / c[1])) > skt for c in centres):
                centres.append((a, b))
            if len(centres) == k:
                break
        for a, b in centres:
            c2, r2, m2 = evaluate_starts(ev, _local_grid(a, b, n, skd, skt))
            pool += [(float(v), float(x), float(y)) for v, (x, y) in zip(score(objective, r2, m2, refs), c2)
                     if math.isfinite(v)]
    i0 = int(np.argmin(sc))
    first = (float(sc[i0]), float(cand[i0, 0]), float(cand[i0, 1]))
    best = min(pool) if pool else first
    if max_evals > 0 and math.isfinite(best[0]):
        for x0 in [best] + ([first] if from_start and first[1:] != best[1:] and math.isfinite(first[0]) else []):
            v, kd, kt, _ = _nelder_mead(cost, x0[1:], max_evals, xatol, fatol)
            if v < best[0] and cost(kd, kt) is not None:
                best = (v, kd, kt)
    if not ev.lti:  # measure on the real scenario: the LTI part's best few, then a short search per tick
        order = [(a, b) for _, a, b in sorted(pool)][:max(tick_candidates - 1, 0)]
        picks = [best[1:]] + order
        vals = [(cost(kd, kt, per_tick=True), kd, kt) for kd, kt in picks]
        vals = [(v, kd, kt) for v, kd, kt in vals if v is not None]
        best = min(vals) if vals else (math.inf, *best[1:])
        if tick_evals > 0 and math.isfinite(best[0]):
            v, kd, kt, _ = _nelder_mead(lambda a, b: cost(a, b, per_tick=True), best[1:], tick_evals, xatol, fatol)
            if v < best[0] and cost(kd, kt) is not None:
                best = (v, kd, kt)
    rms, mx = ev.metrics([best[1]], [best[2]], per_tick=not ev.lti)
    return {**out, "kd": best[1], "kt": best[2], "score": float(score(objective, rms, mx, refs)[0]),
            "rms_um": rms[0].tolist(), "max_um": mx[0].tolist(), "evaluations": dict(ev.counts)}


def irc_metrics(cfg: Config, sc: Scenario, loads_g: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(RMS, MAX) of the fixed IRC design gains at each load (fast path or per tick)."""
    b = built_for(cfg)
    ev = CellEvaluator(cfg, sc, loads_g)
    r, m = ev.metrics([b.design.kd], [b.design.kt], per_tick=not ev.lti)
    return r[0], m[0]


def robust_gains(cfg: Config, freq_hz: float, loads_g: tuple[float, ...], oracle_rms_um: tuple[float, ...],
                 seeds: tuple[tuple[float, float], ...] = (), safe=None, n_grid: int = 5, max_evals: int = 60,
                 kd_range=(300.0, 15000.0), kt_range=(50.0, 800.0), objective: str = "rms",
                 oracle_max_um: tuple[float, ...] | None = None, irc_rms_um: tuple[float, ...] | None = None,
                 irc_max_um: tuple[float, ...] | None = None, links: tuple = (), local=LOCAL_LEVELS) -> dict:
    """Fixed gains that minimise the worst over ``loads_g`` (one schedule row's cell: the row's load and the
    loads half-way to its neighbours) of the objective's ratio to each load's oracle, stable for all of them
    and inside ``safe``: ``rms`` the worst RMS / RMS*, ``max`` the worst MAX / MAX*, ``balanced`` (``score``)
    no worse than IRC in RMS or MAX at any load, the MAX ``BALANCED_MARGIN`` below IRC's as far as that
    allows, then the worst RMS / RMS*. The RMS surface (Eq. 22 at the
    MAX-optimal delay of Eq. 21) is discontinuous in the gains where k* jumps, so a single load's optimum often
    sits on the edge of a cliff: 10 g off, the same gains cost 1.4x. Minimising the worst ratio keeps the row
    off the cliffs of its whole cell, and normalising by each load's own oracle keeps the heaviest load of the
    cell (largest RMS) from dominating. ``links`` ((load, kd_nb, kt_nb, rms*, max*, irc_rms, irc_max), ...):
    the half-way loads to the neighbouring rows, where the schedule runs the midpoint of this row's and the
    neighbour's gains; they join the worst case, so the row is also chosen to interpolate well. Start: the
    best of ``seeds`` (e.g. the oracle gains of the cell's loads) and a coarse grid (inside ``safe`` when
    given), the batched local grids, then Nelder-Mead in log gains."""
    n = len(loads_g)
    if len(oracle_rms_um) != n or not loads_g:
        raise ValueError("one oracle RMS per load")
    if objective == "max" and (oracle_max_um is None or len(oracle_max_um) != n):
        raise ValueError("objective max needs one oracle MAX per load")
    if objective == "balanced" and not (irc_max_um and irc_rms_um and len(irc_max_um) == len(irc_rms_um) == n):
        raise ValueError("objective balanced needs IRC's RMS and MAX at every load")
    links = tuple(tuple(x) for x in links)
    inf = (math.inf,) * n
    refs = Refs(tuple(oracle_rms_um) + tuple(x[3] for x in links),
                tuple(oracle_max_um or (1.0,) * n) + tuple(x[4] for x in links),
                tuple(irc_rms_um or inf) + tuple(x[5] for x in links),
                tuple(irc_max_um or inf) + tuple(x[6] for x in links))
    cell_refs = Refs(refs.rms[:n], refs.max[:n], refs.irc_rms[:n], refs.irc_max[:n])
    ev = CellEvaluator(cfg, Scenario(controller="irc", load_g=loads_g[0], freq_hz=freq_hz), loads_g, safe,
                       links=tuple(x[:3] for x in links))
    grid = safe_grid(safe, n_grid, n_grid) if safe is not None else _grid(kd_range, kt_range, n_grid)
    starts = [(float(kd), float(kt)) for kd, kt in seeds] + grid
    r = search(ev, objective, refs, starts, max_evals, xatol=0.003, fatol=1e-4, local=local)
    if r["kd"] is None:
        raise ValueError(f"no gains stable for every load of {loads_g} inside the safe set")
    rms, mx = r["rms_um"][:n], r["max_um"][:n]
    ratios = [a / b for a, b in zip(rms, oracle_rms_um)]
    out = {"freq_hz": freq_hz, "loads_g": list(loads_g), "kd": r["kd"], "kt": r["kt"], "objective": objective,
           "score": r["score"], "cell_score": float(score(objective, np.array(rms), np.array(mx), cell_refs)),
           "worst_ratio": max(ratios), "ratios": ratios, "rms_um": rms, "max_um": mx,
           "oracle_rms_um": list(oracle_rms_um), "seeds": [list(x) for x in seeds], "evaluations": r["evaluations"]}
    if oracle_max_um is not None:
        out["oracle_max_um"] = list(oracle_max_um)
        out["max_ratios"] = [a / b for a, b in zip(mx, oracle_max_um)]
        out["worst_max_ratio"] = max(out["max_ratios"])
    if irc_max_um is not None and irc_rms_um is not None:
        out["irc_rms_um"], out["irc_max_um"] = list(irc_rms_um), list(irc_max_um)
        out["max_target_um"] = list(cell_refs.cap)
    if links:
        out["links"] = [{"load_g": x[0], "kd_nb": x[1], "kt_nb": x[2], "rms_um": a, "max_um": b}
                        for x, a, b in zip(links, r["rms_um"][n:], r["max_um"][n:])]
    return out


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
           refine: bool = True, max_evals: int = 60, safe=None, seeds: tuple[tuple[float, float], ...] = (),
           objective: str = "rms", tick_candidates: int = 4, tick_evals: int = 12) -> dict:
    """Best fixed gains for ``sc`` (its controller field is ignored) by ``objective``. With ``safe`` (a SafeSet),
    only gains inside it are considered: the best gains that are also stable for every load of the envelope.
    ``seeds``: gains tried beside the grid (the refinement starts from the best of all). ``balanced`` first
    finds the rms optimum (its normaliser) and IRC's RMS and MAX (its guards and its MAX target)."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    ev = CellEvaluator(cfg, sc, (sc.load_g,), safe)
    starts = _grid(kd_range, kt_range, n_grid) + [(float(a), float(b)) for a, b in seeds]
    kw = dict(max_evals=max_evals if refine else 0, tick_candidates=tick_candidates, tick_evals=tick_evals,
              from_start=True)
    refs, extra = Refs.raw(), {}
    if objective == "balanced":
        base = search(ev, "rms", Refs.raw(), starts, **kw)
        if base["kd"] is None:
            raise ValueError("no stable fixed gains found in the search box")
        irc_r, irc_m = irc_metrics(cfg, sc, (sc.load_g,))
        refs = Refs((base["rms_um"][0],), (1.0,), (float(irc_r[0]),), (float(irc_m[0]),))
        starts = starts + [(base["kd"], base["kt"])]
        extra = {"rms_oracle_um": base["rms_um"][0], "irc_rms_um": float(irc_r[0]), "irc_max_um": float(irc_m[0]),
                 "max_target_um": refs.cap[0]}
    r = search(ev, objective, refs, starts, **kw)
    if r["kd"] is None:
        raise ValueError("no stable fixed gains found in the search box")
    kd, kt = r["kd"], r["kt"]
    k_star = None
    if ev.lti:
        m = ev.lin.run(sc.load_g, kd, kt)
        k_star = int(m["k_star"][0]) if m["status"][0] == OK else None
    c = ev.counts
    return {"load_g": sc.load_g, "freq_hz": sc.freq_hz, "amplitude_um": sc.amplitude_um, "objective": objective,
            "kd": kd, "kt": kt, "rms_um": r["rms_um"][0], "max_um": r["max_um"][0], "k_star": k_star,
            "score": r["score"], **extra, "evaluations": c["fast"] + c["ticks"], "fast_evaluations": c["fast"],
            "tick_evaluations": c["ticks"], "fast_path": ev.lti}


def pareto(points: list[dict]) -> list[dict]:
    """The non-dominated points (smaller MAX and RMS), sorted by MAX."""
    pts = sorted((p for p in points if math.isfinite(p["max_um"]) and math.isfinite(p["rms_um"])),
                 key=lambda p: (p["max_um"], p["rms_um"]))
    out, best = [], math.inf
    for p in pts:
        if p["rms_um"] < best:
            out.append(p)
            best = p["rms_um"]
    return out


def front(cfg: Config, sc: Scenario, safe=None, n_kd: int = 45, n_kt: int = 40, kt_min: float = 50.0,
          optima: bool = True) -> dict:
    """The Pareto front (MAX vs RMS) of fixed gains inside the all-load stable set ``safe`` (default: the
    configured one) for ``sc``: an ``n_kd`` x ``n_kt`` grid over the set (kd log-spaced over its range, kt
    log-spaced from ``kt_min`` to the set's bound at that kd) plus, with ``optima``, the rms, max and
    balanced oracles inside the set. The fast path only (an LTI scenario)."""
    safe = safe if safe is not None else built_for(cfg).limits.safe
    if safe is None:
        raise ValueError("the front needs the all-load stable set (controller.limits.safe_set.enabled)")
    ev = CellEvaluator(cfg, sc, (sc.load_g,), safe)
    if not ev.lti:
        from mrairc_rt.study.fastsim import NotLti  # noqa: PLC0415

        raise NotLti(f"the front is computed by the fast path only: {ev.lin.why_not}")
    grid = np.array(safe_grid(safe, n_kd, n_kt, kt_min))
    ok = ev.feasible(grid[:, 0], grid[:, 1])
    g = grid[ok]
    rms, mx = ev.metrics(g[:, 0], g[:, 1])
    pts = [{"kd": float(a), "kt": float(b), "max_um": float(m), "rms_um": float(r), "source": "grid"}
           for (a, b), r, m in zip(g, rms[:, 0], mx[:, 0])]
    opt = {}
    if optima:
        for obj in OBJECTIVES:
            o = oracle(cfg, sc, safe=safe, objective=obj, seeds=tuple((p["kd"], p["kt"]) for p in pareto(pts)))
            opt[obj] = {k: o[k] for k in ("kd", "kt", "rms_um", "max_um")}
            pts.append({**opt[obj], "source": f"{obj} oracle"})
    b = built_for(cfg)
    irc_r, irc_m = irc_metrics(cfg, sc, (sc.load_g,))
    return {"load_g": sc.load_g, "freq_hz": sc.freq_hz, "amplitude_um": sc.amplitude_um,
            "grid": [n_kd, n_kt], "evaluated": int(len(g)), "front": pareto(pts), "optima": opt,
            "irc": {"kd": b.design.kd, "kt": b.design.kt, "rms_um": float(irc_r[0]), "max_um": float(irc_m[0])}}


# ---- CLI: mrairc-rt oracle -----------------------------------------------------------------------------------------
def add_arguments(p) -> None:
    from mrairc_rt.argtypes import _nonneg, _positive  # noqa: PLC0415

    p.add_argument("--load-g", type=_nonneg("--load-g"), default=1000.0, help="(default %(default)s)")
    p.add_argument("--freq-hz", type=_positive("--freq-hz"), default=10.0, help="(default %(default)s)")
    p.add_argument("--amplitude-um", type=_nonneg("--amplitude-um"), default=2.0, help="(default %(default)s)")
    p.add_argument("--offset-um", type=_nonneg("--offset-um"), default=10.0, help="(default %(default)s)")
    p.add_argument("--duration-s", type=_positive("--duration-s"), default=1.0, help="(default %(default)s)")
    p.add_argument("--objective", choices=OBJECTIVES, default="rms",
                   help="what the best gains minimise: rms, max, or balanced = never worse than IRC, the MAX 12 %% "
                        "below IRC's as far as that allows, then the RMS (default %(default)s)")
    p.add_argument("--safe", action="store_true",
                   help="only gains inside the set that is stable for every load of the envelope")
    p.add_argument("--front", action="store_true",
                   help="print the Pareto front (MAX vs RMS) of fixed gains inside the all-load stable set instead")
    p.add_argument("--json", action="store_true")


def main(args) -> int:
    import time  # noqa: PLC0415

    from mrairc_rt.argtypes import _json  # noqa: PLC0415
    from mrairc_rt.config import load_config  # noqa: PLC0415

    cfg = load_config(args.config)
    sc = Scenario(controller="irc", load_g=args.load_g, freq_hz=args.freq_hz, amplitude_um=args.amplitude_um,
                  offset_um=args.offset_um, scan_s=args.duration_s)
    t0 = time.perf_counter()
    if args.front:
        out = front(cfg, sc)
    else:
        safe = built_for(cfg).limits.safe if args.safe else None
        out = oracle(cfg, sc, seeds=schedule_seeds(cfg, sc), objective=args.objective, safe=safe)
    out["wall_s"] = time.perf_counter() - t0
    if args.json:
        print(_json(out))
    elif args.front:
        print(f"{'MAX (um)':>10} {'RMS (um)':>10} {'kd':>9} {'kt':>8}  source")
        for p in out["front"]:
            print(f"{p['max_um']:10.5f} {p['rms_um']:10.5f} {p['kd']:9.1f} {p['kt']:8.2f}  {p['source']}")
        i = out["irc"]
        print(f"IRC: MAX {i['max_um']:.5f} RMS {i['rms_um']:.5f} um; {out['evaluated']} gains in {out['wall_s']:.2f} s")
    else:
        print("\n".join(f"{k:>16}: {v}" for k, v in out.items()))
    return 0
