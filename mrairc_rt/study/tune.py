"""``mrairc-rt tune``: the adaptation's free parameters chosen by search instead of the paper's trial and
error (its Step 4). Offline code.

Stage 1, the gain schedule (``--schedule compute``, ``--objective rms|max|balanced``): at every schedule row's
load and half-way between rows, the rms- and max-oracles (best fixed IRC gains, restricted to the gain set that
is stable for EVERY load of the envelope) and the fixed IRC design's MAX; then for each (row, scan frequency)
the gains that minimise the objective's worst ratio over the row's cell, and a smoothing pass in which every
odd row also counts the gains the schedule interpolates half-way to its two neighbours. Every fixed-gain
evaluation here is the fast path (``fastsim``: exact, batched). That table is what the MMST law switches to;
``--schedule-only`` stops there.
Stage 2, the free parameters of the law (estimator time constant, switching hysteresis, gain slew): each
candidate runs on a scenario set drawn from the envelope (the paper's grid plus seeded random scenarios:
load 0-1500 g, 1-50 Hz, 0.2-10 um, offsets inside the stroke, noise up to 3 nm, quantisation, an unmodelled
second mode, live load steps); the winner minimises the worst RMS ratio to each scenario's own oracle,
subject to stability in every scenario. Those runs are adaptive: per tick. The oracles of the noisy or
quantised scenarios are searched on their LTI part and measured per tick (``oracle.search``).

Every job goes through one ``concurrent.futures.Executor``: local processes by default, or a Dask
distributed cluster (``--scheduler ADDRESS``, ``client.get_executor()``): the same code path. Each finished
job is appended to a JSONL state file at once, so an interrupted run resumes without redoing it;
results are keyed by their inputs, so the outcome is deterministic for a seed whatever the completion order.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import itertools
import json
import math
import re
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from mrairc_rt.config import Config

FREQS_HZ = (2.0, 5.0, 10.0, 20.0, 50.0)
# rows every 25 g where the best gains change fastest with load (and the RMS valley is narrowest), every 50 g to
# 1000 g, every 100 g above (where the loads hardly differ)
SCHEDULE_LOADS_G = tuple(float(x) for x in (*range(0, 300, 25), *range(300, 1000, 50), *range(1000, 1501, 100)))
PAPER_GRID = tuple((f, g) for f in (5.0, 10.0, 20.0) for g in (0.0, 200.0, 400.0, 800.0, 1000.0))
# the bank's band-pass low edge decides how much a DC-gain mismatch (an unmodelled mode's static gain, creep)
# can pull the estimate at slow scans, against how much of a slow scan's excitation the bank sees
CANDIDATES = {"tau_s": (0.1, 0.2, 0.4), "gain_slew_s": (0.01, 0.05), "hysteresis": (0.05, 0.2),
              "prefilter_hz": ((5.0, 300.0), (10.0, 300.0))}


# ---- jobs (top-level functions: they run in worker processes) ----------------------------------------------
def _cfg(cfg_dict: dict) -> Config:
    return Config.model_validate(cfg_dict)


#: the point oracles' local grids (``oracle.LOCAL_LEVELS``): one centre per level (the rows use two)
POINT_LOCAL = ((5, 0.25, 0.06, 1), (5, 0.06, 0.015, 1))


def job_point_oracle(cfg_dict: dict, freq_hz: float, load_g: float, n_grid: int, max_evals: int) -> dict:
    """At one load, inside the all-load stable set: the rms-oracle (kd, kt, rms_um), the max-oracle (max_kd,
    max_kt, max_um) and the fixed IRC design's RMS and MAX (the balanced objective's cap)."""
    from mrairc_rt.study.oracle import CellEvaluator, Refs, evaluate_starts, irc_metrics, safe_grid, search
    from mrairc_rt.study.sim import Scenario
    from mrairc_rt.study.fastsim import built_for

    cfg = _cfg(cfg_dict)
    sc = Scenario(controller="irc", load_g=load_g, freq_hz=freq_hz)
    safe = built_for(cfg).limits.safe
    ev = CellEvaluator(cfg, sc, (load_g,), safe)
    starts = evaluate_starts(ev, safe_grid(safe, n_grid, n_grid))  # one batch for both searches
    r = search(ev, "rms", Refs.raw(), starts, max_evals, local=POINT_LOCAL)
    m = search(ev, "max", Refs.raw(), starts, max_evals, local=POINT_LOCAL)
    irc_r, irc_m = irc_metrics(cfg, sc, (load_g,))
    return {"freq_hz": freq_hz, "load_g": load_g, "kd": r["kd"], "kt": r["kt"], "rms_um": r["rms_um"][0],
            "max_kd": m["kd"], "max_kt": m["kt"], "max_um": m["max_um"][0], "irc_rms_um": float(irc_r[0]),
            "irc_max_um": float(irc_m[0])}


def job_point_polish(cfg_dict: dict, freq_hz: float, load_g: float, seeds_rms: list, seeds_max: list,
                     max_evals: int) -> dict:
    """Both oracles at one load restarted from the given gains (the neighbouring loads' optima)."""
    from mrairc_rt.study.oracle import CellEvaluator, Refs, search
    from mrairc_rt.study.sim import Scenario
    from mrairc_rt.study.fastsim import built_for

    cfg = _cfg(cfg_dict)
    ev = CellEvaluator(cfg, Scenario(controller="irc", load_g=load_g, freq_hz=freq_hz), (load_g,),
                       built_for(cfg).limits.safe)
    r = search(ev, "rms", Refs.raw(), seeds_rms, max_evals, xatol=0.003, fatol=1e-6, local=())
    m = search(ev, "max", Refs.raw(), seeds_max, max_evals, xatol=0.003, fatol=1e-6, local=())
    return {"kd": r["kd"], "kt": r["kt"], "rms_um": r["rms_um"][0] if r["kd"] is not None else math.inf,
            "max_kd": m["kd"], "max_kt": m["kt"], "max_um": m["max_um"][0] if m["kd"] is not None else math.inf}


def job_schedule_row(cfg_dict: dict, freq_hz: float, loads_g: list[float], oracle_rms_um: list[float],
                     seeds: list[list[float]], n_grid: int, max_evals: int, objective: str = "rms",
                     oracle_max_um: list[float] | None = None, irc_rms_um: list[float] | None = None,
                     irc_max_um: list[float] | None = None, links: list | None = None) -> dict:
    from mrairc_rt.study.fastsim import built_for
    from mrairc_rt.study.oracle import LOCAL_LEVELS, robust_gains

    cfg = _cfg(cfg_dict)
    return robust_gains(cfg, freq_hz, tuple(loads_g), tuple(oracle_rms_um), tuple(map(tuple, seeds)),
                        safe=built_for(cfg).limits.safe, n_grid=n_grid, max_evals=max_evals, objective=objective,
                        oracle_max_um=None if oracle_max_um is None else tuple(oracle_max_um),
                        irc_rms_um=None if irc_rms_um is None else tuple(irc_rms_um),
                        irc_max_um=None if irc_max_um is None else tuple(irc_max_um),
                        links=tuple(map(tuple, links or ())), local=() if links else LOCAL_LEVELS)


def job_oracle(cfg_dict: dict, scenario: dict, n_grid: int, max_evals: int) -> dict:
    from mrairc_rt.study.oracle import oracle
    from mrairc_rt.study.sim import Scenario

    sc = Scenario(**_scenario_args(scenario))
    r = oracle(_cfg(cfg_dict), sc, n_grid=n_grid, max_evals=max_evals)
    return {"kd": r["kd"], "kt": r["kt"], "rms_um": r["rms_um"]}


def job_candidate(cfg_dict: dict, scenario: dict) -> dict:
    from mrairc_rt.study.sim import Scenario, simulate

    s, _ = simulate(_cfg(cfg_dict), Scenario(**_scenario_args(scenario)))
    return {"stable": s["stable"], "rms_um": s["rms_um"], "kd_min": s["kd_min"], "kd_max": s["kd_max"],
            "kt_min": s["kt_min"], "kt_max": s["kt_max"]}


def _scenario_args(d: dict) -> dict:
    d = dict(d)
    d["load_steps"] = tuple(tuple(x) for x in d.get("load_steps", ()))
    return d


# ---- the scenario set -----------------------------------------------------------------------------------------
def scenario_set(n_random: int, seed: int, controller: str = "mrairc", grid=PAPER_GRID) -> list[dict]:
    """The paper's grid plus ``n_random`` seeded draws from the envelope."""
    out = [dict(controller=controller, load_g=g, freq_hz=f) for f, g in grid]
    rng = np.random.default_rng(seed)
    for i in range(n_random):
        amp = float(np.exp(rng.uniform(np.log(0.2), np.log(10.0))))
        f = float(np.exp(rng.uniform(np.log(1.0), np.log(50.0))))
        off_lo, off_hi = amp / 2 + 1.0, 65.0 - amp / 2  # inside the reachable stroke (0.716 um/V x 100 V)
        sc = dict(controller=controller, load_g=round(float(rng.uniform(0, 1500)), 1), freq_hz=round(f, 3),
                  amplitude_um=round(amp, 3), offset_um=round(float(rng.uniform(off_lo, off_hi)), 2),
                  noise_nm=round(float(rng.uniform(0, 3.0)), 2), seed=int(rng.integers(1 << 30)),
                  quantize=bool(rng.random() < 0.5), scan_s=max(1.0, 5.0 / f))
        if i % 5 == 3:
            sc["second_mode_hz"] = round(float(rng.uniform(900, 1500)), 1)
        if i % 5 == 4:
            t = round(0.2 + 0.4 * sc["scan_s"], 3)
            sc["load_steps"] = [(t, round(float(rng.uniform(0, 1500)), 1))]
        out.append(sc)
    return out


# ---- machinery ----------------------------------------------------------------------------------------------
def _key(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:20]


class State:
    """Append-only JSONL of finished jobs: survives an interrupt (a torn last line is ignored)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.done: dict[str, dict] = {}
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                    self.done[rec["key"]] = rec["result"]
                except (json.JSONDecodeError, KeyError, TypeError):
                    continue  # a line torn by an interrupt
        self._fh = path.open("a")

    def put(self, key: str, result: dict) -> None:
        self.done[key] = result
        self._fh.write(json.dumps({"key": key, "result": result}) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


class Progress:
    def __init__(self, label: str, total: int, quiet: bool) -> None:
        self.label, self.total, self.quiet, self.n, self.t0 = label, total, quiet, 0, time.perf_counter()

    def tick(self, k: int = 1) -> None:
        self.n += k
        if self.quiet:
            return
        w = 30
        fill = int(w * self.n / max(self.total, 1))
        sys.stderr.write(f"\r[tune] {self.label:<22} [{'#' * fill}{'.' * (w - fill)}] {self.n}/{self.total} "
                         f"{time.perf_counter() - self.t0:6.1f} s")
        if self.n >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run_jobs(ex: cf.Executor, state: State, jobs: list[tuple[str, callable, tuple]], label: str,
             quiet: bool) -> dict[str, dict]:
    """Submit the jobs not already in ``state``; record each as it completes."""
    todo = [(k, fn, args) for k, fn, args in jobs if k not in state.done]
    prog = Progress(label, len(jobs), quiet)
    prog.tick(len(jobs) - len(todo))
    futs = {ex.submit(fn, *args): k for k, fn, args in todo}
    for fut in cf.as_completed(futs):
        state.put(futs[fut], fut.result())
        prog.tick()
    return {k: state.done[k] for k, _, _ in jobs}


#: how long ``--scheduler`` may take to answer before the tuner gives up (exit 4)
SCHEDULER_TIMEOUT_S = 10.0
_SCHEDULER = re.compile(r"^(?:(?:tcp|tls|ucx)://)?(?:\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):\d{1,5}$")


class SchedulerUnreachable(RuntimeError):
    """``--scheduler`` named an address where no Dask scheduler answered."""


def check_scheduler(address: str) -> str:
    """``address`` if it has the form of a Dask scheduler address (``tcp://host:8786``, ``host:8786``), else a
    ValueError saying so (before any connection is tried)."""
    if not _SCHEDULER.match(address or "") or not 0 < int(address.rsplit(":", 1)[1]) < 65536:
        raise ValueError(f"--scheduler must be a Dask scheduler address such as tcp://127.0.0.1:8786, got {address!r}")
    return address


def make_executor(scheduler: str | None, workers: int):
    """(executor, closer): a Dask cluster's executor when ``scheduler`` is given, else local processes."""
    if scheduler:
        try:
            from dask.distributed import Client
        except ImportError as e:
            raise RuntimeError("--scheduler needs dask[distributed]: pip install 'mrairc-rt[tune]'") from e
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
        except (OSError, TimeoutError) as e:  # distributed raises OSError("Timed out trying to connect ...")
            raise SchedulerUnreachable(f"--scheduler {scheduler}: no Dask scheduler answered within "
                                       f"{SCHEDULER_TIMEOUT_S:g} s ({type(e).__name__}: {e}); is `dask scheduler` "
                                       f"running there?") from None
        return client.get_executor(), client.close
    ex = cf.ProcessPoolExecutor(max_workers=workers)
    return ex, lambda: ex.shutdown(cancel_futures=True)


# ---- the tuner ------------------------------------------------------------------------------------------------
def schedule_cells(loads_g) -> list[tuple[float, ...]]:
    """Each row's cell: the loads half-way to its neighbouring rows, and the row's own load."""
    L = [float(x) for x in loads_g]
    cells = []
    for i, g in enumerate(L):
        lo = 0.5 * (L[i - 1] + g) if i > 0 else g
        hi = 0.5 * (g + L[i + 1]) if i < len(L) - 1 else g
        cells.append(tuple(sorted({lo, g, hi})))
    return cells


OBJECTIVE_NOTES = {
    "rms": "the gains inside the all-load stable set with the smallest worst RMS ratio to the rms-oracle over the "
           "row's cell",
    "max": "the gains inside the all-load stable set with the smallest worst MAX ratio to the max-oracle over the "
           "row's cell",
    "balanced": "the gains inside the all-load stable set that are, over the row's cell and in this order, no "
                "worse than the fixed IRC design in RMS or MAX at any load, 12 % below IRC's MAX as far as that "
                "allows, of the smallest worst RMS ratio to the rms-oracle",
}


def compute_points(ex: cf.Executor, state: State, base: dict, loads_g, freqs_hz, quiet: bool,
                   point_search: tuple[int, int] = (9, 30), polish_passes: int = 1,
                   polish_evals: int = 30) -> dict:
    """The oracles of every row's load and every half-way load between rows (rms and max, inside the all-load
    stable set, by the fast path), polished by restarts from the neighbouring loads' optima, and the fixed IRC
    design's RMS and MAX there. Keyed by (freq, load)."""
    fix = (base["stage"], base["controller"]["limits"], base["loop"], base["loop"]["compute_delay_samples"])
    cells = schedule_cells(loads_g)
    points = sorted({(f, g) for f in freqs_hz for c in cells for g in c})
    pjobs = [(_key("point-v5", *fix, f, g, *point_search), job_point_oracle, (base, f, g, *point_search))
             for f, g in points]
    pts = dict(zip(points, run_jobs(ex, state, pjobs, "schedule: oracles per load", quiet).values()))
    pts = {k: dict(v) for k, v in pts.items()}
    # the RMS valley is narrow: an independent search at one load often misses the basin its neighbour found
    # (5 Hz: 0.00237 um at 187.5 g, 0.00286 at 200 g). Polish passes: each load restarts from the best of its
    # own and its neighbours' gains (+-2 loads), keeping whichever is better
    for k in range(polish_passes):
        pjobs, order = [], []
        for f in freqs_hz:
            col = [g for ff, g in points if ff == f]
            for i, g in enumerate(col):
                near = col[max(0, i - 2):i + 3]
                sr = [[pts[(f, h)]["kd"], pts[(f, h)]["kt"]] for h in near]
                sm = [[pts[(f, h)]["max_kd"], pts[(f, h)]["max_kt"]] for h in near]
                pjobs.append((_key("polish-v5", *fix, f, g, sr, sm, polish_evals), job_point_polish,
                              (base, f, g, sr, sm, polish_evals)))
                order.append((f, g))
        res = run_jobs(ex, state, pjobs, f"schedule: polish {k + 1}/{polish_passes}", quiet).values()
        for key, r in zip(order, res):
            p = pts[key]
            if r["rms_um"] < p["rms_um"]:
                p.update(kd=r["kd"], kt=r["kt"], rms_um=r["rms_um"])
            if r["max_um"] < p["max_um"]:
                p.update(max_kd=r["max_kd"], max_kt=r["max_kt"], max_um=r["max_um"])
    return pts


def compute_rows(ex: cf.Executor, state: State, base: dict, loads_g, freqs_hz, pts: dict, objective: str,
                 quiet: bool, row_search: tuple[int, int] = (5, 50), smooth_passes: int = 1,
                 smooth_evals: int = 30) -> tuple[list[dict], dict]:
    """Per (row, scan frequency), the gains that minimise ``objective`` over the row's cell
    (``oracle.robust_gains``): the load estimate may be anywhere in the cell. Then ``smooth_passes`` passes,
    the odd rows then the even ones, in which a row is searched again (from its gains, its neighbours' and
    their midpoints) with the two half-way loads to its neighbours added to its worst case, run at the midpoint
    of its gains and the neighbour's (fixed during the pass): what the schedule interpolates there. With one
    pass (the default) the even rows keep the gains that are best for their cells (the paper's grid loads 0,
    200, 400, 800 and 1000 g are all even rows) and every half-way point between rows is optimised, by the odd
    row it joins, with both final rows. Returns (the row results, frequency-major; the schedule as
    ``ScheduleConfig`` fields)."""
    from mrairc_rt.study.oracle import OBJECTIVES  # noqa: PLC0415

    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    fix = (base["stage"], base["controller"]["limits"], base["loop"], base["loop"]["compute_delay_samples"])
    cells = schedule_cells(loads_g)
    L = [float(x) for x in loads_g]
    n_f, n_l = len(freqs_hz), len(L)

    def refs(f, cell):
        return tuple([pts[(f, g)][k] for g in cell] for k in ("rms_um", "max_um", "irc_rms_um", "irc_max_um"))

    rjobs = []
    for f in freqs_hz:
        for i, cell in enumerate(cells):
            near = sorted({g for c in cells[max(0, i - 1):i + 2] for g in c})
            seeds = [[pts[(f, g)]["kd"], pts[(f, g)]["kt"]] for g in near]
            if objective != "rms":
                seeds += [[pts[(f, g)]["max_kd"], pts[(f, g)]["max_kt"]] for g in near]
            ora, oma, ira, ima = refs(f, cell)
            rjobs.append((_key("row-v6", *fix, f, cell, objective, ora, oma, ira, ima, seeds, *row_search),
                          job_schedule_row, (base, f, list(cell), ora, seeds, *row_search, objective, oma, ira, ima)))
    rows = list(run_jobs(ex, state, rjobs, f"schedule: {objective} rows", quiet).values())
    # red-black, odd rows first: each pass moves every other row with its neighbours fixed, so that every
    # half-way link is optimised last by the row it joins, with the neighbour's final gains
    for k in range(smooth_passes):
        sjobs, order = [], []
        for j, f in enumerate(freqs_hz):
            for i, cell in enumerate(cells):
                if i % 2 != (k + 1) % 2:
                    continue
                me = rows[j * n_l + i]
                links, seeds = [], [[me["kd"], me["kt"]]]
                for nb in (i - 1, i + 1):
                    if 0 <= nb < n_l:
                        o = rows[j * n_l + nb]
                        h = 0.5 * (L[i] + L[nb])
                        p = pts[(f, h)]
                        links.append([h, o["kd"], o["kt"], p["rms_um"], p["max_um"], p["irc_rms_um"], p["irc_max_um"]])
                        seeds += [[o["kd"], o["kt"]], [0.5 * (me["kd"] + o["kd"]), 0.5 * (me["kt"] + o["kt"])]]
                ora, oma, ira, ima = refs(f, cell)
                sjobs.append((_key("smooth-v6", *fix, f, cell, objective, ora, oma, ira, ima, seeds, links,
                                   smooth_evals), job_schedule_row,
                              (base, f, list(cell), ora, seeds, 0, smooth_evals, objective, oma, ira, ima, links)))
                order.append(j * n_l + i)
        done = run_jobs(ex, state, sjobs, f"schedule: smooth {'odd even'.split()[k % 2]} rows", quiet).values()
        for idx, r in zip(order, done):
            rows[idx] = r
    at = lambda i, j: rows[j * n_l + i]  # noqa: E731
    return rows, {"loads_g": L, "freqs_hz": [float(x) for x in freqs_hz],
                  "kd": [[at(i, j)["kd"] for j in range(n_f)] for i in range(n_l)],
                  "kt": [[at(i, j)["kt"] for j in range(n_f)] for i in range(n_l)],
                  "worst_ratio": [[at(i, j)["worst_ratio"] for j in range(n_f)] for i in range(n_l)],
                  "note": f"mrairc-rt tune --objective {objective}: per row, {OBJECTIVE_NOTES[objective]} (its "
                          "load and the loads half-way to its neighbours, where the interpolated gains count "
                          "too), 2 um raster, 10 um offset; worst_ratio = the worst RMS ratio to the rms-oracle "
                          "over the cell"}


def compute_schedule(ex: cf.Executor, state: State, base: dict, loads_g, freqs_hz, quiet: bool,
                     point_search: tuple[int, int] = (9, 30), row_search: tuple[int, int] = (5, 50),
                     polish_passes: int = 1, polish_evals: int = 30, objective: str = "balanced",
                     smooth_passes: int = 1, smooth_evals: int = 30) -> tuple:
    """Stage 1: the oracles per load (``compute_points``), then the rows (``compute_rows``) for ``objective``.
    Jobs in parallel; rows are independent. ``point_search`` and ``row_search`` are (grid points per axis,
    Nelder-Mead evaluations) of the two searches. Returns (the row results, frequency-major; the schedule)."""
    pts = compute_points(ex, state, base, loads_g, freqs_hz, quiet, point_search, polish_passes, polish_evals)
    return compute_rows(ex, state, base, loads_g, freqs_hz, pts, objective, quiet, row_search, smooth_passes,
                        smooth_evals)


def schedule_smoothness(cfg: Config, schedule: dict, pts: dict, rows: list[dict], objective: str) -> dict:
    """How well a schedule interpolates: per scan frequency the largest jump of kd and kt between neighbouring
    rows, and at every half-way load between two rows (an edge of both cells) whether the gains the schedule
    interpolates there are stable for that load and inside the all-load stable set, and whether their
    objective there is within the cell's tolerance: no worse than the larger of the two rows' worst scores
    over their cells. Fast path only."""
    from mrairc_rt.control.laws.mmst import GainSchedule  # noqa: PLC0415
    from mrairc_rt.study.oracle import CellEvaluator, Refs, score  # noqa: PLC0415
    from mrairc_rt.study.sim import Scenario  # noqa: PLC0415
    from mrairc_rt.study.fastsim import built_for  # noqa: PLC0415

    safe = built_for(cfg).limits.safe
    sch = GainSchedule(schedule["loads_g"], schedule["freqs_hz"], schedule["kd"], schedule["kt"])
    L, F = schedule["loads_g"], schedule["freqs_hz"]
    n_l = len(L)
    out = {"objective": objective, "per_freq": []}
    for j, f in enumerate(F):
        kd = np.array([r[j] for r in schedule["kd"]])
        kt = np.array([r[j] for r in schedule["kt"]])
        jd, jt = np.abs(np.diff(kd)), np.abs(np.diff(kt))
        rd, rt = jd / np.minimum(kd[:-1], kd[1:]), jt / np.minimum(kt[:-1], kt[1:])
        ev = None
        checks = []
        for i in range(n_l - 1):
            h = 0.5 * (L[i] + L[i + 1])
            a, b = sch.lookup(h, f)
            if ev is None or ev.loads != (h,):
                ev = CellEvaluator(cfg, Scenario(controller="irc", load_g=h, freq_hz=f), (h,))
            stable = bool(ev.feasible([a], [b])[0])
            p = pts[(f, h)]
            refs = Refs((p["rms_um"],), (p["max_um"],), (p["irc_rms_um"],), (p["irc_max_um"],))
            r, m = ev.metrics([a], [b])
            sc = float(score(objective, r, m, refs)[0])
            tol = max(rows[j * n_l + i]["cell_score"], rows[j * n_l + i + 1]["cell_score"])
            checks.append({"load_g": h, "kd": a, "kt": b, "stable": stable, "in_safe_set": safe.contains(a, b),
                           "score": sc, "tolerance": tol, "within": bool(sc <= tol * (1 + 1e-9)),
                           "rms_ratio": float(r[0, 0] / p["rms_um"]), "max_ratio": float(m[0, 0] / p["max_um"])})
        out["per_freq"].append({
            "freq_hz": f, "max_kd_jump": float(jd.max()), "max_kd_jump_rel": float(rd.max()),
            "max_kd_jump_at_g": [L[int(np.argmax(rd))], L[int(np.argmax(rd)) + 1]],
            "max_kt_jump": float(jt.max()), "max_kt_jump_rel": float(rt.max()),
            "max_kt_jump_at_g": [L[int(np.argmax(rt))], L[int(np.argmax(rt)) + 1]],
            "halfway_stable": sum(c["stable"] for c in checks), "halfway_in_safe_set": sum(c["in_safe_set"] for c in checks),
            "halfway_within_tolerance": sum(c["within"] for c in checks), "halfway": len(checks),
            "worst_excess": max(c["score"] / c["tolerance"] for c in checks), "checks": checks})
    return out


def write_schedule(path: Path, schedule: dict, objective: str = "balanced") -> None:
    """The schedule as a config overlay (``controller.mmst.schedule``): loadable on its own or as
    ``controller.mmst.schedule_file``."""
    sch = {k: ([[round(v, 6) for v in r] for r in val] if k in ("kd", "kt", "worst_ratio") else val)
           for k, val in schedule.items()}
    import textwrap  # noqa: PLC0415

    text = (f"Gain schedule of the MMST law (controller.adaptation.law: mmst), written by `mrairc-rt tune "
            f"--schedule compute --objective {objective} --schedule-out`: per load row and scan frequency, "
            f"{OBJECTIVE_NOTES[objective]} (its load and the loads half-way to its neighbours, where the "
            f"interpolated gains count too). A valid config on its own.")
    head = "".join(f"# {line}\n" for line in textwrap.wrap(text, 110))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(head + yaml.safe_dump({"controller": {"mmst": {"schedule": sch}}}, sort_keys=False,
                                          default_flow_style=None, width=200))


DEFAULT_OUT = Path("out") / "tuned.yaml"


def tune(cfg: Config, out: Path, n_random: int = 40, seed: int = 0, scheduler: str | None = None,
         workers: int = 2, state_path: Path | None = None, quiet: bool = False, oracle_grid: int = 8,
         oracle_evals: int = 40, candidates: dict | None = None, loads_g: tuple[float, ...] | None = None,
         freqs_hz: tuple[float, ...] = FREQS_HZ, schedule_mode: str = "reuse", grid=PAPER_GRID,
         schedule_out: Path | None = None, objective: str = "balanced", schedule_only: bool = False) -> dict:
    """Stage 1 (``schedule_mode="compute"``) recomputes the gain schedule for ``objective`` (also written to
    ``schedule_out`` if given), ``"reuse"`` takes the configured one (configs/schedule.yaml); stage 2 runs
    unless ``schedule_only``."""
    from mrairc_rt.study.oracle import OBJECTIVES  # noqa: PLC0415

    if schedule_mode not in ("reuse", "compute"):
        raise ValueError(f"schedule_mode must be 'reuse' or 'compute', got {schedule_mode!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    if schedule_only and schedule_mode != "compute":
        raise ValueError("schedule_only needs schedule_mode='compute'")
    t0 = time.perf_counter()
    candidates = candidates or CANDIDATES
    base = cfg.model_dump(mode="json")
    loads_g = tuple(loads_g or SCHEDULE_LOADS_G)
    state_path = state_path or out.with_suffix(out.suffix + ".state.jsonl")
    state_path.parent.mkdir(parents=True, exist_ok=True)
    state = State(state_path)
    ex, close = make_executor(scheduler, workers)
    smooth, t_stage1 = None, None
    try:
        if schedule_mode == "reuse":
            from mrairc_rt.wiring import load_schedule  # noqa: PLC0415

            schedule = load_schedule(cfg).model_dump(mode="json")
        else:
            pts = compute_points(ex, state, base, loads_g, freqs_hz, quiet)
            rows, schedule = compute_rows(ex, state, base, loads_g, freqs_hz, pts, objective, quiet)
            t_stage1 = time.perf_counter() - t0
            if schedule_out is not None:
                write_schedule(schedule_out, schedule, objective)
            smooth = schedule_smoothness(cfg, schedule, pts, rows, objective)
            if schedule_only:
                return {"out": None, "schedule_out": None if schedule_out is None else str(schedule_out),
                        "objective": objective, "schedule": schedule, "rows": rows, "smoothness": smooth,
                        "stage1_wall_s": t_stage1, "wall_s": time.perf_counter() - t0,
                        "scheduler": scheduler or f"local processes x{workers}"}
        # stage 2: oracle per scenario, then the candidates
        scen = scenario_set(n_random, seed, grid=grid)
        ojobs = [(_key("oracle-v2", base["stage"], base["loop"], s, oracle_grid, oracle_evals), job_oracle,
                  (base, s, oracle_grid, oracle_evals)) for s in scen]
        oracles = list(run_jobs(ex, state, ojobs, "oracle per scenario", quiet).values())
        names = list(candidates)
        combos = [dict(zip(names, v)) for v in itertools.product(*(candidates[n] for n in names))]
        cjobs, cfgs = [], []
        for c in combos:
            d = json.loads(json.dumps(base))
            d["controller"]["adaptation"]["law"] = "mmst"
            d["controller"]["mmst"].update(c)
            d["controller"]["mmst"]["schedule"] = schedule
            cfgs.append(d)
            for s in scen:
                cjobs.append((_key("cand", d["controller"], d["stage"], d["loop"], s), job_candidate, (d, s)))
        res = list(run_jobs(ex, state, cjobs, "candidates x scenarios", quiet).values())
    finally:
        close()
        state.close()
    n = len(scen)
    table = []
    for i, c in enumerate(combos):
        rs = res[i * n:(i + 1) * n]
        stable = all(r["stable"] for r in rs)
        ratios = [r["rms_um"] / o["rms_um"] if r["stable"] else math.inf for r, o in zip(rs, oracles)]
        grid_r = ratios[:len(grid)]
        table.append({"params": c, "stable_all": stable, "worst_ratio": max(ratios), "worst_grid_ratio": max(grid_r),
                      "median_ratio": float(np.median(ratios))})
    # deterministic choice: worst ratio, then median, then the candidate order
    best_i = min(range(len(table)), key=lambda i: (not table[i]["stable_all"], table[i]["worst_ratio"],
                                                   table[i]["median_ratio"], i))
    best = table[best_i]
    tuned = json.loads(json.dumps(cfgs[best_i]))
    doc = {"controller": {"adaptation": {"law": "mmst"}, "mmst": tuned["controller"]["mmst"]}}
    header = (f"# Written by `mrairc-rt tune` (seed {seed}, {n} scenarios: the paper's grid + {n_random} random "
              f"envelope scenarios).\n# Worst RMS ratio to the oracle {best['worst_ratio']:.3f} "
              f"(paper grid {best['worst_grid_ratio']:.3f}), stable in every scenario: {best['stable_all']}.\n")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(header + yaml.safe_dump(doc, sort_keys=False))
    per_scenario = [{**s, "oracle_rms_um": o["rms_um"], "rms_um": r["rms_um"], "stable": r["stable"],
                     "ratio": (r["rms_um"] / o["rms_um"]) if r["stable"] else math.inf,
                     "kd_min": r["kd_min"], "kd_max": r["kd_max"], "kt_min": r["kt_min"], "kt_max": r["kt_max"]}
                    for s, o, r in zip(scen, oracles, res[best_i * n:(best_i + 1) * n])]
    return {"out": str(out), "scenarios": n, "candidates": len(combos), "best": best, "table": table,
            "schedule": schedule, "per_scenario": per_scenario, "wall_s": time.perf_counter() - t0,
            "stage1_wall_s": t_stage1, "smoothness": smooth, "objective": objective,
            "scheduler": scheduler or f"local processes x{workers}", "seed": seed}


def add_arguments(p) -> None:
    from mrairc_rt.study.oracle import OBJECTIVES  # noqa: PLC0415

    p.add_argument("--out", default=str(DEFAULT_OUT),
                   help="YAML config written (the daemon loads it); default %(default)s, relative to the current "
                        "directory (configs/tuned.yaml in a checkout is the committed one: overwrite it on purpose)")
    p.add_argument("--scenarios", type=int, default=40,
                   help="random envelope scenarios beside the paper grid (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="(default %(default)s)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:8786); default: local "
                                                     "processes")
    p.add_argument("--workers", type=int, default=2, help="local worker processes (default %(default)s)")
    p.add_argument("--state", default=None, help="resume file (default OUT.state.jsonl, beside --out)")
    p.add_argument("--schedule", choices=("reuse", "compute"), default="reuse",
                   help="reuse the configured gain schedule or recompute it (stage 1: minutes on 2 cores, by the "
                        "fast path); default %(default)s")
    p.add_argument("--objective", choices=OBJECTIVES, default="balanced",
                   help="with --schedule compute: what each row minimises over its cell: rms, max, or balanced = "
                        "never worse than IRC, the MAX 12 %% below IRC's as far as that allows, then the RMS "
                        "(docs/method.md); default %(default)s")
    p.add_argument("--schedule-out", default=None,
                   help="with --schedule compute: also write the schedule alone (e.g. configs/schedule.yaml)")
    p.add_argument("--schedule-only", action="store_true",
                   help="with --schedule compute: stop after stage 1 (write --schedule-out, print its smoothness)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true")


def _smooth_lines(sm: dict) -> list[str]:
    lines = [f"schedule ({sm['objective']}) smoothness per scan frequency:"]
    for r in sm["per_freq"]:
        lines.append(f"  {r['freq_hz']:g} Hz: largest jump kd {r['max_kd_jump']:.0f} ({100 * r['max_kd_jump_rel']:.0f} %, "
                     f"{r['max_kd_jump_at_g'][0]:g}-{r['max_kd_jump_at_g'][1]:g} g), kt {r['max_kt_jump']:.1f} "
                     f"({100 * r['max_kt_jump_rel']:.0f} %); half-way gains stable {r['halfway_stable']}/{r['halfway']}, "
                     f"in the all-load set {r['halfway_in_safe_set']}/{r['halfway']}, within the cells' tolerance "
                     f"{r['halfway_within_tolerance']}/{r['halfway']} (worst {r['worst_excess']:.3f}x)")
    return lines


def main(args) -> int:
    from mrairc_rt.config import load_config

    if args.scenarios < 0 or args.workers < 1:
        raise ValueError("--scenarios must be >= 0 and --workers >= 1")
    if args.schedule != "compute" and (args.schedule_out or args.schedule_only):
        raise ValueError("--schedule-out and --schedule-only need --schedule compute")
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    cfg = load_config(args.config)
    out = Path(args.out)
    try:
        res = tune(cfg, out, n_random=args.scenarios, seed=args.seed, scheduler=args.scheduler, workers=args.workers,
                   state_path=Path(args.state) if args.state else None, quiet=args.quiet,
                   schedule_mode=args.schedule, schedule_out=Path(args.schedule_out) if args.schedule_out else None,
                   objective=args.objective, schedule_only=args.schedule_only)
    except SchedulerUnreachable as e:
        print(f"mrairc-rt tune: error: {e}", file=sys.stderr)
        return 4
    return _report(args, res, out)


def _report(args, res: dict, out: Path) -> int:
    """Print what ``tune`` did (JSON with --json)."""
    if args.schedule_only:
        if args.json:
            from mrairc_rt.argtypes import _json

            print(_json({k: res[k] for k in ("schedule_out", "objective", "stage1_wall_s", "wall_s", "scheduler",
                                             "smoothness", "rows")}))
        else:
            print(f"schedule ({res['objective']}) in {res['stage1_wall_s']:.0f} s on {res['scheduler']}"
                  + (f", wrote {res['schedule_out']}" if res["schedule_out"] else " (not written: no --schedule-out)"))
            print("\n".join(_smooth_lines(res["smoothness"])))
        return 0
    summary = {k: res[k] for k in ("out", "scenarios", "candidates", "best", "wall_s", "stage1_wall_s", "scheduler",
                                   "seed")}
    if args.json:
        from mrairc_rt.argtypes import _json

        print(_json({**summary, "table": res["table"], "per_scenario": res["per_scenario"],
                     "smoothness": res["smoothness"]}))
    else:
        b = res["best"]
        print(f"wrote {out}: {summary['scenarios']} scenarios x {summary['candidates']} candidates in "
              f"{summary['wall_s']:.0f} s on {summary['scheduler']}")
        print(f"best {b['params']}: worst ratio to oracle {b['worst_ratio']:.3f} (paper grid "
              f"{b['worst_grid_ratio']:.3f}), median {b['median_ratio']:.3f}, stable everywhere: {b['stable_all']}")
        if res["smoothness"]:
            print("\n".join(_smooth_lines(res["smoothness"])))
    return 0
