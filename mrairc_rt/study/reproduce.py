"""The paper's results in simulation: Fig. 9's grid, Fig. 6's convergence check, Fig. 7's 10 Hz / 1000 g case,
printed beside the paper's numbers as Markdown (written to a file only when asked: ``--out FILE``, or
``--write-docs`` for docs/results.md of a source checkout). Offline code.

The fixed-gain IRC cells and every oracle (``--oracle``) are evaluated by the fast path (``fastsim``: exact,
the loop as an LTI system); the adaptive laws by the per-tick simulation."""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path

import numpy as np

from mrairc_rt.wiring import build
from mrairc_rt.config import Config
from mrairc_rt.study.sim import Scenario, simulate

FREQS_HZ = (5.0, 10.0, 20.0)
LOADS_G = (0.0, 200.0, 400.0, 800.0, 1000.0)
CONTROLLERS = ("irc", "mrairc", "mrairc-mit", "mrairc-paper")

# What the paper reports (um). Simulation: Fig. 7 only. Experiment: Sec. V.C (10 Hz ranges over 0-1000 g,
# 20 Hz / 1000 g maxima); Fig. 9's other bars are not given as numbers in the text.
PAPER_SIM_10HZ_1000G = {"irc": {"max_um": 0.078, "rms_um": 0.047}, "mrairc": {"max_um": 0.048, "rms_um": 0.015}}
PAPER_EXP = {
    "10 Hz, 0-1000 g, IRC": "RMS 0.025-0.080, MAX 0.054-0.171",
    "10 Hz, 0-1000 g, MRAIRC": "RMS 0.025-0.046, MAX 0.059-0.074",
    "20 Hz, 1000 g, IRC": "RMS 0.211, MAX 0.368",
    "20 Hz, 1000 g, MRAIRC": "RMS 0.097, MAX 0.176",
}
#: the paper's reported MRAIRC point at 10 Hz / 1000 g (simulation, Fig. 7): MAX, RMS (um)
PAPER_POINT = (10.0, 1000.0, 0.048, 0.015)
#: the schedules beside the default one (configs/): their MMST runs are reported with --oracle
SCHEDULE_VARIANTS = {"rms": "schedule-rms.yaml", "max": "schedule-max.yaml"}


def checkout_results() -> Path:
    """docs/results.md of the source checkout this package runs from. Raises when the package is installed
    (a wheel: there is no checkout, and site-packages is no place for it)."""
    root = Path(__file__).resolve().parents[2]
    if not ((root / "pyproject.toml").is_file() and (root / "docs" / "method.md").is_file()
            and (root / "mrairc_rt" / "study" / "reproduce.py").resolve() == Path(__file__).resolve()):
        raise ValueError("--write-docs needs a source checkout (this mrairc-rt is installed as a package); "
                         "write the table elsewhere with --out FILE")
    return root / "docs" / "results.md"


def _progress(i: int, n: int, what: str, quiet: bool) -> None:
    if not quiet:
        sys.stderr.write(f"\r[reproduce] {i}/{n} {what:<40}")
        sys.stderr.flush()


def settle_time(t: np.ndarray, x: np.ndarray, target: float, tol: float = 0.02) -> float | None:
    """Last time |x/target - 1| > tol (None if it never settles inside the run)."""
    bad = np.abs(x / target - 1.0) > tol
    if bad[-1]:
        return None
    idx = np.nonzero(bad)[0]
    return float(t[idx[-1] + 1]) if len(idx) else 0.0


@functools.lru_cache(maxsize=8)
def _variant_schedule(path: str):
    from mrairc_rt.config import load_config  # noqa: PLC0415

    return load_config(path).controller.mmst.load_schedule()


def _schedule_variant(cfg: Config, name: str) -> Config | None:
    """``cfg`` with the MMST schedule of ``SCHEDULE_VARIANTS[name]`` (from the configs directory); None if it is
    not there."""
    from mrairc_rt.config import config_dir  # noqa: PLC0415

    p = config_dir() / SCHEDULE_VARIANTS[name]
    if not p.is_file():
        return None
    sch = _variant_schedule(str(p))  # parsed once per process (YAML is slow)
    mm = cfg.controller.mmst.model_copy(update={"schedule": sch})
    return cfg.model_copy(update={"controller": cfg.controller.model_copy(update={"mmst": mm})})


def _oracle_cell(args):
    """One grid cell's yardsticks, in two parts that run as separate jobs (so that two workers share the grid
    evenly): ``oracles`` — the rms-oracle (any gains stable on the cell's plant; also started from the
    schedules' gains for the cell) and the max-oracle, both by the fast path, and the fixed-gain front inside the
    all-load stable set (for the figure); ``schedules`` — the MMST law run with the rms and max schedules."""
    cfg_dict, f, g, front_grid, part = args
    from mrairc_rt.study.oracle import front, oracle, schedule_seeds  # noqa: PLC0415

    cfg = Config.model_validate(cfg_dict)
    sc = Scenario(controller="irc", load_g=g, freq_hz=f)
    variants = {name: _schedule_variant(cfg, name) for name in SCHEDULE_VARIANTS}
    if part == "schedules":
        out = {}
        for name, c in variants.items():
            if c is not None:
                s, _ = simulate(c, Scenario(controller="mrairc", load_g=g, freq_hz=f))
                out[name] = {k: s[k] for k in ("stable", "max_um", "rms_um", "kd_final", "kt_final")}
        return {"schedules": out}
    # the shipped schedules' own gains for the cell as extra starts: the yardstick is never worse than them
    seeds = schedule_seeds(cfg, sc) + tuple(s for c in variants.values() if c is not None for s in schedule_seeds(c, sc))
    out = oracle(cfg, sc, seeds=seeds)
    mo = oracle(cfg, sc, objective="max", seeds=seeds)
    out["max_oracle"] = {k: mo[k] for k in ("kd", "kt", "rms_um", "max_um")}
    fr = front(cfg, sc, n_kd=front_grid[0], n_kt=front_grid[1], optima=False)
    out["front"] = [{k: p[k] for k in ("kd", "kt", "max_um", "rms_um")} for p in fr["front"]]
    return out


def start_grid_oracle(cfg: Config, workers: int = 2, front_grid=(30, 24)):
    """Submit the oracles (best fixed gains) of every grid cell, the fronts and the schedule variants to
    ``workers`` processes; returns (executor, futures in grid order, a pair per cell). They run while the caller
    goes on."""
    import concurrent.futures as cf

    ex = cf.ProcessPoolExecutor(workers)
    d = cfg.model_dump(mode="json")
    cells = [(f, g) for f in FREQS_HZ for g in LOADS_G]
    # the longer parts first, the short ones last: the two workers then end at about the same time
    oracles = [ex.submit(_oracle_cell, (d, f, g, front_grid, "oracles")) for f, g in cells]
    schedules = [ex.submit(_oracle_cell, (d, f, g, front_grid, "schedules")) for f, g in cells]
    return ex, list(zip(oracles, schedules))


def grid_oracle(cfg: Config, workers: int = 2, quiet: bool = False, front_grid=(30, 24), started=None) -> list[dict]:
    """The oracles of every grid cell (``start_grid_oracle``), in grid order."""
    ex, futs = started or start_grid_oracle(cfg, workers, front_grid)
    out = []
    try:
        for i, (fo, fs) in enumerate(futs):
            r = fo.result()
            r.update(fs.result())
            _progress(i + 1, len(futs), f"oracle {r['freq_hz']:g} Hz {r['load_g']:g} g", quiet)
            out.append(r)
    finally:
        ex.shutdown(cancel_futures=True)
    if not quiet:
        sys.stderr.write("\n")
    return out


def _run(cfg: Config, sc: Scenario, built) -> dict:
    """One grid cell: fixed-gain IRC by the fast path (the per-tick run where it is not LTI), the laws per tick."""
    if sc.controller == "irc":
        from mrairc_rt.study.fastsim import evaluate_or_simulate  # noqa: PLC0415

        return evaluate_or_simulate(cfg, sc, built)
    s, _ = simulate(cfg, sc, built)
    return s


def reproduce(cfg: Config, quiet: bool = False, scan_s: float = 1.0, with_oracle: bool = False) -> dict:
    started = start_grid_oracle(cfg) if with_oracle else None  # the oracles run while the grid is simulated
    try:
        return _reproduce(cfg, quiet, scan_s, started)
    finally:
        if started is not None:
            started[0].shutdown(cancel_futures=True)


def _reproduce(cfg: Config, quiet: bool, scan_s: float, started) -> dict:
    t0 = time.perf_counter()
    with_oracle = started is not None
    built = build(cfg)
    grid_jobs = [(f, g, c) for f in FREQS_HZ for g in LOADS_G for c in CONTROLLERS]
    n = len(grid_jobs) + 4
    grid = []
    for i, (f, g, c) in enumerate(grid_jobs):
        _progress(i, n, f"grid {f:g} Hz {g:g} g {c}", quiet)
        s = _run(cfg, Scenario(controller=c, load_g=g, freq_hz=f, scan_s=scan_s), built)
        grid.append({k: s[k] for k in ("controller", "load_g", "freq_hz", "stable", "max_um", "rms_um",
                                        "k_star", "kd_final", "kt_final", "kd_min", "kd_max", "kt_min",
                                        "kt_max")})
    # Fig. 6: nominal plant, gains started 50 % below and above the design, a 10 Hz raster from t = 0
    # (the leading hold carries no excitation, so it is left out here), settling to within 2 %.
    fig6 = []
    des = built.design
    # the envelope of this check is the nominal plant alone: its stable set admits the x1.5 start, which lies
    # outside the set that is stable for every load 0-1500 g
    lc = cfg.controller.limits
    cfg6 = cfg.model_copy(update={"controller": cfg.controller.model_copy(update={"limits": lc.model_copy(
        update={"safe_set": lc.safe_set.model_copy(update={"loads_g": (0.0,)})})})})
    built6 = build(cfg6)
    for j, start in enumerate((0.5, 1.5)):
        for law in ("mrairc-mit", "mrairc-paper"):
            _progress(len(grid_jobs) + j, n, f"fig6 start x{start} {law}", quiet)
            sc = Scenario(controller=law, load_g=0.0, freq_hz=10.0, hold_s=0.0, scan_s=1.0,
                          kd0=des.kd * start, kt0=des.kt * start)
            s, log = simulate(cfg6, sc, built6)
            t = log.t_s
            fig6.append({"controller": law, "start": start, "kd0": des.kd * start, "kt0": des.kt * start,
                         "stable": s["stable"], "kd_final": s["kd_final"], "kt_final": s["kt_final"],
                         "kd_settle_s": settle_time(t, log.kd, des.kd) if s["stable"] else None,
                         "kt_settle_s": settle_time(t, log.kt, des.kt) if s["stable"] else None})
    _progress(n, n, "done", quiet)
    if not quiet:
        sys.stderr.write("\n")
    cell = {(r["freq_hz"], r["load_g"], r["controller"]): r for r in grid}
    fig7 = {c: {"max_um": cell[(10.0, 1000.0, c)]["max_um"], "rms_um": cell[(10.0, 1000.0, c)]["rms_um"],
                "paper": PAPER_SIM_10HZ_1000G.get(c)} for c in CONTROLLERS}
    loaded = [(f, g) for f in FREQS_HZ for g in LOADS_G if g > 0]
    better = [(f, g) for f, g in loaded if cell[(f, g, "mrairc")]["rms_um"] < cell[(f, g, "irc")]["rms_um"]]
    better_mit = [(f, g) for f, g in loaded
                  if cell[(f, g, "mrairc-mit")]["rms_um"] < cell[(f, g, "irc")]["rms_um"]]
    checks = {
        "irc_10hz_1000g_within_20pct": all(
            abs(fig7["irc"][k] / PAPER_SIM_10HZ_1000G["irc"][k] - 1) <= 0.2 for k in ("max_um", "rms_um")),
        "mrairc_10hz_1000g_rms_le_0.015": fig7["mrairc"]["rms_um"] <= 0.015,
        "mrairc_10hz_1000g_max_le_0.048": fig7["mrairc"]["max_um"] <= 0.048,
        "mrairc_rms_below_irc_loaded_cells": f"{len(better)}/{len(loaded)}",
        "mrairc_loaded_cells_not_better": [f"{f:g} Hz / {g:g} g" for f, g in loaded if (f, g) not in better],
        "mrairc_mit_rms_below_irc_loaded_cells": f"{len(better_mit)}/{len(loaded)}",
        "no_default_cell_diverges": all(r["stable"] for r in grid if r["controller"] != "mrairc-paper"),
        "mrairc_10hz_1000g": {k: fig7["mrairc"][k] for k in ("max_um", "rms_um")},
        "paper_literal_cells_diverged": [f"{r['freq_hz']:g} Hz / {r['load_g']:g} g" for r in grid
                                         if r["controller"] == "mrairc-paper" and not r["stable"]],
        "fig6_settle_within_0.5s": all(
            r["kd_settle_s"] is not None and r["kt_settle_s"] is not None and max(r["kd_settle_s"],
                                                                                r["kt_settle_s"]) <= 0.5
            for r in fig6 if r["controller"] == "mrairc-mit"),
    }
    max_ok = [(f, g) for f, g in loaded if cell[(f, g, "mrairc")]["max_um"] <= cell[(f, g, "irc")]["max_um"]]
    checks["mrairc_10hz_1000g_max_le_0.062"] = fig7["mrairc"]["max_um"] <= 0.062
    checks["mrairc_max_no_worse_than_irc_loaded_cells"] = f"{len(max_ok)}/{len(loaded)}"
    checks["mrairc_loaded_cells_max_worse"] = [f"{f:g} Hz / {g:g} g" for f, g in loaded if (f, g) not in max_ok]
    out = {"design": {"kd": des.kd, "kt": des.kt, "d": des.d}, "grid": grid, "fig6": fig6, "fig7": fig7,
            "paper_experiment": PAPER_EXP, "checks": checks, "wall_s": time.perf_counter() - t0,
            "scan_s": scan_s}
    if with_oracle:
        out["oracle"] = grid_oracle(cfg, quiet=quiet, started=started)
        ratios = [cell[(o["freq_hz"], o["load_g"], "mrairc")]["rms_um"] / o["rms_um"] for o in out["oracle"]]
        mratios = [cell[(o["freq_hz"], o["load_g"], "mrairc")]["max_um"] / o["max_oracle"]["max_um"]
                   for o in out["oracle"]]
        out["checks"]["mrairc_over_oracle_worst"] = max(ratios)
        out["checks"]["mrairc_over_oracle_cells_le_1.25"] = f"{sum(r <= 1.25 for r in ratios)}/{len(ratios)}"
        out["checks"]["mrairc_max_over_max_oracle_worst"] = max(mratios)
        out["wall_s"] = time.perf_counter() - t0
    return out


def _f(x) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return "∞" if x == float("inf") else f"{x:.4f}"
    return str(x)


def to_markdown(res: dict) -> str:
    cell = {(r["freq_hz"], r["load_g"], r["controller"]): r for r in res["grid"]}
    lines = ["# Reproduction of the paper's simulations", "",
             "Generated by `mrairc-rt reproduce" + (" --oracle" if res.get("oracle") else "") + " --write-docs` "
             "(do not edit by hand). Every figure below is simulated by the project's own controller and SIL-stage "
             "code (10 kHz, one-sample compute delay, ideal converters), "
             f"a {res['scan_s']:g} s raster (at least 5 periods) of 2 um peak-to-peak after the paper's 0.2 s hold; "
             "MAX/RMS are Eqs. 21-22 over the last two periods. `mrairc-paper` is Eqs. 15-16 with Eq. 20's gains "
             "taken literally (no normalisation, no projection); `mrairc` is the project's default law "
             "(docs/method.md). IRC (fixed gains) is evaluated by the fast path (the loop as an exact LTI system, "
             "equal to the per-tick simulation to 1e-9 um), the adaptive laws tick by tick. ∞ = the run diverged.",
             "", "## Fig. 7: 10 Hz raster, 1000 g", "",
             "| controller | MAX (um) | RMS (um) | paper MAX | paper RMS |", "|---|---|---|---|---|"]
    for c, v in res["fig7"].items():
        p = v["paper"] or {}
        lines.append(f"| {c} | {_f(v['max_um'])} | {_f(v['rms_um'])} | {_f(p.get('max_um'))} | "
                     f"{_f(p.get('rms_um'))} |")
    lines += ["", "## Fig. 9 grid (simulation)", "",
              "RMS (MAX) in um. `mrairc` = the default MMST law (the balanced schedule); `mrairc-mit` = MIT rule "
              "with normalisation and projection; `literal` = Eqs. 15-16 with Eq. 20's gains as printed.", "",
              "| f (Hz) | load (g) | IRC | mrairc | mrairc-mit | literal | mrairc/IRC RMS | mrairc/IRC MAX "
              "| mrairc kd, kt |", "|---|---|---|---|---|---|---|---|---|"]
    for f in FREQS_HZ:
        for g in LOADS_G:
            i, m, mit, p = (cell[(f, g, c)] for c in CONTROLLERS)
            lines.append(f"| {f:g} | {g:g} | {_f(i['rms_um'])} ({_f(i['max_um'])}) | {_f(m['rms_um'])} "
                         f"({_f(m['max_um'])}) | {_f(mit['rms_um'])} ({_f(mit['max_um'])}) | {_f(p['rms_um'])} "
                         f"({_f(p['max_um'])}) | {m['rms_um'] / i['rms_um']:.2f} | {m['max_um'] / i['max_um']:.2f} "
                         f"| {m['kd_final']:.0f}, {m['kt_final']:.0f} |")
    ora = {(o["freq_hz"], o["load_g"]): o for o in res.get("oracle", [])}
    if ora:
        names = [n for n in SCHEDULE_VARIANTS if any(n in o.get("schedules", {}) for o in ora.values())]
        lines += ["", "## Against the best fixed gains (oracles)", "",
                  "RMS (MAX) in um. `rms-oracle` = the fixed gains of smallest RMS for the cell (numerical search "
                  "by the fast path over any gains stable on the cell's plant: a 12 x 12 grid and the three shipped "
                  "schedules' gains for the cell, local grids around the best, then Nelder-Mead); `max-oracle` = "
                  "the same "
                  "search for the smallest MAX. The figure fig9_fronts.png shows, per cell, the front of a 30 x 24 "
                  "grid of fixed gains inside the all-load stable set with these points. "
                  "`mrairc` is the default (balanced) schedule; "
                  + ", ".join(f"`{n} sched.` the MMST law with configs/{SCHEDULE_VARIANTS[n]}" for n in names)
                  + ". RMS ratio = mrairc's RMS / the rms-oracle's, MAX ratio = mrairc's MAX / the max-oracle's.", "",
                  "| f (Hz) | load (g) | rms-oracle | max-oracle | mrairc | RMS ratio | MAX ratio |"
                  + "".join(f" {n} sched. |" for n in names), "|---|---|---|---|---|---|---|" + "---|" * len(names)]
        for f in FREQS_HZ:
            for g in LOADS_G:
                o, m = ora[(f, g)], cell[(f, g, "mrairc")]
                mo = o["max_oracle"]
                row = (f"| {f:g} | {g:g} | {_f(o['rms_um'])} ({_f(o['max_um'])}) | {_f(mo['rms_um'])} "
                       f"({_f(mo['max_um'])}) | {_f(m['rms_um'])} ({_f(m['max_um'])}) | "
                       f"{m['rms_um'] / o['rms_um']:.2f} | {m['max_um'] / mo['max_um']:.2f} |")
                for n in names:
                    v = o["schedules"].get(n)
                    row += f" {_f(v['rms_um'])} ({_f(v['max_um'])}) |" if v else " — |"
                lines.append(row)
    lines += ["", "Paper, experiment (Sec. V.C; Fig. 9's bars are not given as numbers):", ""]
    lines += [f"- {k}: {v}" for k, v in res["paper_experiment"].items()]
    lines += ["", "## Fig. 6: convergence on the nominal plant (10 Hz raster from t = 0)", "",
              "| law | start | kd final | kt final | kd within 2 % after (s) | kt within 2 % after (s) |",
              "|---|---|---|---|---|---|"]
    for r in res["fig6"]:
        lines.append(f"| {r['controller']} | x{r['start']:g} | {r['kd_final']:.1f} | {r['kt_final']:.2f} | "
                     f"{_f(r['kd_settle_s'])} | {_f(r['kt_settle_s'])} |")
    lines += ["", f"Design: kd = {res['design']['kd']:.1f}, kt = {res['design']['kt']:g}.", "", "## Checks", ""]
    lines += [f"- {k}: {v}" for k, v in res["checks"].items()]
    return "\n".join(lines) + "\n"


def print_table(res: dict, out=None) -> None:
    out = out or sys.stdout  # looked up now: the stream may have been replaced since import
    out.write(to_markdown(res))
    out.write(f"\n(wall time {res['wall_s']:.1f} s)\n")


# ---- CLI: mrairc-rt reproduce --------------------------------------------------------------------------------------
def add_arguments(p) -> None:
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--out", default=None, metavar="FILE", help="also write the Markdown table to FILE")
    p.add_argument("--write-docs", action="store_true",
                   help="write docs/results.md of the source checkout (refused from an installed package)")
    p.add_argument("--no-write", action="store_true", help="(the default now: nothing is written unless asked)")
    p.add_argument("--oracle", action="store_true", help="also search the best fixed gains of every grid cell "
                                                         "(rms and max oracles, fronts, the rms/max schedules)")
    p.add_argument("--plots", default=None, metavar="DIR", help="write the figures as PNGs into DIR "
                                                                "(needs matplotlib: pip install 'mrairc-rt[plots]')")


def _writable_dir(path: Path, what: str) -> None:
    """Fail now, not after the reproduction: ``path`` must be (or become) a directory this process can write."""
    import tempfile  # noqa: PLC0415

    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".mrairc-write-test-"):
            pass
    except OSError as e:
        raise ValueError(f"{what} {str(path)!r} is not a writable directory: {e.strerror or e}") from None


def main(args) -> int:
    from mrairc_rt.argtypes import _json  # noqa: PLC0415
    from mrairc_rt.config import load_config  # noqa: PLC0415

    cfg = load_config(args.config)
    targets = []
    if args.out:
        targets.append(Path(args.out))
    if args.write_docs:
        targets.append(checkout_results())
    for t in targets:  # every output is checked before the reproduction runs
        _writable_dir(t.parent, "--out/--write-docs: the folder")
        if t.exists() and not t.is_file():
            raise ValueError(f"{t} exists and is not a file")
    if args.plots:
        from mrairc_rt.study.plots import _matplotlib  # noqa: PLC0415

        try:
            _matplotlib()
        except RuntimeError as e:
            raise ValueError(f"--plots: {e}") from None
        _writable_dir(Path(args.plots), "--plots:")
    res = reproduce(cfg, quiet=args.quiet, with_oracle=args.oracle)
    text = to_markdown(res)
    for t in targets:
        t.write_text(text)
        sys.stderr.write(f"[reproduce] table written to {t}\n")
    if args.plots:
        from mrairc_rt.study.plots import write_plots

        for path in write_plots(cfg, res, args.plots):
            sys.stderr.write(f"[reproduce] wrote {path}\n")
    if args.json:
        print(_json(res))
    else:
        print_table(res)
    return 0
