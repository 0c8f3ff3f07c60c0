"""``mrairc-rt`` command line: design, presets, simulate, reproduce, bench, daemon, record."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import time

from mrairc_rt.config import load_config


def _json(obj) -> str:
    def fix(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
        if isinstance(x, dict):
            return {k: fix(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [fix(v) for v in x]
        return x
    return json.dumps(fix(obj), indent=2)


def _positive(name):
    def conv(s):
        v = float(s)
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {s!r}")
        return v
    return conv


def _nonneg(name):
    def conv(s):
        v = float(s)
        if not (math.isfinite(v) and v >= 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number >= 0, got {s!r}")
        return v
    return conv


def _load_step(s: str) -> tuple[float, float]:
    try:
        t, g = s.split(":")
        return float(t), float(g)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--load-step takes T_S:LOAD_G, e.g. 0.6:1000; got {s!r}") from None


# ---- design ---------------------------------------------------------------------------------------------------
def cmd_design(args) -> int:
    from mrairc_rt.wiring import build_design
    from mrairc_rt.control.design import paper_discrepancies

    cfg = load_config(args.config)
    des = build_design(cfg)
    if args.json:
        print(_json(des.as_dict()))
        return 0
    g = des.model
    print(f"Nominal model: sigma^2 = {g.sigma2:.6g}, xi = {g.xi:.5f}, wn = {g.wn_rad_s:.2f} rad/s "
          f"({g.wn_rad_s / 2 / math.pi:.1f} Hz), DC gain {g.dc_gain:.4f} um/V")
    print(f"Eq. 3  d      = {des.d:.4f}")
    print(f"Eq. 5  xi_max = {des.xi_max:.4f}")
    print(f"Eq. 6  kd     = {des.kd:.1f}")
    print(f"Eq. 7  kt*kd  < {des.kt_kd_max:.4g}  ->  kt < {des.kt_max:.1f} at this kd; chosen kt = {des.kt:g}")
    print("Eq. 8  M_damp  den = [" + ", ".join(f"{x:.5g}" for x in des.m_damp_den) + "]")
    print("Eq. 9  M_track den = [" + ", ".join(f"{x:.5g}" for x in des.m_track_den) + "]")
    print("\nWhere the paper's printed numbers disagree with its equations:")
    for d in paper_discrepancies(des):
        print(f"  - {d['what']}: paper {d['paper']:.6g}, equations {d['equations']:.6g} "
              f"({d['rel_diff'] * 100:+.2f} %). {d['note']}")
    return 0


# ---- presets ----------------------------------------------------------------------------------------------------
def cmd_presets(args) -> int:
    from mrairc_rt.plant.models import measure_peak

    cfg = load_config(args.config)
    loads = cfg.stage.preset_loads() if args.load_g is None else [args.load_g]
    rows = []
    for load in loads:
        m = cfg.stage.model_for(load)
        f, db = measure_peak(m)
        rows.append({"load_g": load, "sigma2": m.sigma2, "xi": m.xi, "wn_rad_s": m.wn_rad_s,
                     "dc_gain": m.dc_gain, "peak_hz": f, "peak_db": db})
    if args.json:
        print(_json(rows))
    else:
        print(f"{'load_g':>7} {'sigma2':>11} {'xi':>8} {'wn_rad_s':>9} {'dc_gain':>8} {'peak_hz':>8} {'peak_db':>8}")
        for r in rows:
            print(f"{r['load_g']:7.0f} {r['sigma2']:11.5g} {r['xi']:8.4f} {r['wn_rad_s']:9.2f} {r['dc_gain']:8.4f} "
                  f"{r['peak_hz']:8.2f} {r['peak_db']:8.2f}")
    return 0


# ---- simulate ---------------------------------------------------------------------------------------------------
def _scenario_args(p: argparse.ArgumentParser) -> None:
    from mrairc_rt.study.sim import CONTROLLERS  # noqa: PLC0415

    p.add_argument("--controller", choices=CONTROLLERS, default="mrairc",
                   help="mrairc = the configured adaptive law (default MMST); mrairc-mit = the MIT-rule law with "
                        "normalisation and projection; mrairc-paper = Eqs. 15-16 as printed")
    p.add_argument("--load-g", type=_nonneg("--load-g"), default=1000.0)
    p.add_argument("--freq-hz", type=_positive("--freq-hz"), default=10.0)
    p.add_argument("--amplitude-um", type=_nonneg("--amplitude-um"), default=2.0, help="peak-to-peak")
    p.add_argument("--offset-um", type=_nonneg("--offset-um"), default=10.0)
    p.add_argument("--hold-s", type=_nonneg("--hold-s"), default=0.2)
    p.add_argument("--duration-s", type=_positive("--duration-s"), default=1.0, help="raster duration")
    p.add_argument("--kd0", type=_positive("--kd0"), default=None, help="initial kd (default Eq. 6)")
    p.add_argument("--kt0", type=_positive("--kt0"), default=None, help="initial kt (default config, 258)")
    p.add_argument("--gamma-d", type=float, default=None)
    p.add_argument("--gamma-t", type=float, default=None)
    p.add_argument("--noise-nm", type=_nonneg("--noise-nm"), default=None, help="sensor noise, nm RMS")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--quantize", action="store_true", default=None, help="16-bit DAC/ADC quantisation on")
    p.add_argument("--load-step", type=_load_step, action="append", default=[], metavar="T_S:LOAD_G",
                   help="a live load change at T_S seconds (repeatable)")
    p.add_argument("--second-mode-hz", type=_positive("--second-mode-hz"), default=None,
                   help="add an unmodelled second resonance to the stage at this frequency")


def cmd_simulate(args) -> int:
    from mrairc_rt.study.sim import Scenario, simulate

    cfg = load_config(args.config)
    sc = Scenario(controller=args.controller, load_g=args.load_g, freq_hz=args.freq_hz,
                  amplitude_um=args.amplitude_um, offset_um=args.offset_um, hold_s=args.hold_s,
                  scan_s=args.duration_s, kd0=args.kd0, kt0=args.kt0, gamma_d=args.gamma_d, gamma_t=args.gamma_t,
                  noise_nm=args.noise_nm, seed=args.seed, quantize=args.quantize,
                  load_steps=tuple(args.load_step), second_mode_hz=args.second_mode_hz)
    t0 = time.perf_counter()
    out, _ = simulate(cfg, sc)
    out["wall_s"] = time.perf_counter() - t0
    if args.json:
        print(_json(out))
    else:
        for k, v in out.items():
            print(f"{k:>16}: {v}")
    return 0 if out["stable"] else 3


# ---- oracle -----------------------------------------------------------------------------------------------------
def cmd_oracle(args) -> int:
    from mrairc_rt.study.oracle import oracle, schedule_seeds
    from mrairc_rt.study.sim import Scenario

    cfg = load_config(args.config)
    sc = Scenario(controller="irc", load_g=args.load_g, freq_hz=args.freq_hz, amplitude_um=args.amplitude_um,
                  offset_um=args.offset_um, scan_s=args.duration_s)
    t0 = time.perf_counter()
    out = oracle(cfg, sc, seeds=schedule_seeds(cfg, sc))
    out["wall_s"] = time.perf_counter() - t0
    print(_json(out) if args.json else "\n".join(f"{k:>12}: {v}" for k, v in out.items()))
    return 0


# ---- reproduce --------------------------------------------------------------------------------------------------
def cmd_reproduce(args) -> int:
    from mrairc_rt.study.reproduce import DOCS_RESULTS, print_table, reproduce, to_markdown

    cfg = load_config(args.config)
    res = reproduce(cfg, quiet=args.quiet, with_oracle=args.oracle)
    if not args.no_write:
        DOCS_RESULTS.parent.mkdir(parents=True, exist_ok=True)
        DOCS_RESULTS.write_text(to_markdown(res))
        sys.stderr.write(f"[reproduce] table written to {DOCS_RESULTS}\n")
    if args.plots:
        from mrairc_rt.study.plots import write_plots

        for path in write_plots(cfg, res, args.plots):
            sys.stderr.write(f"[reproduce] wrote {path}\n")
    if args.json:
        print(_json(res))
    else:
        print_table(res)
    return 0


# ---- bench ------------------------------------------------------------------------------------------------------
def cmd_bench_sim(args) -> int:
    from mrairc_rt.study.bench_sim import bench_sim

    out = bench_sim(load_config(args.config), repeats=args.repeats, ticks=args.ticks,
                    with_reproduce=not args.no_reproduce)
    print(_json(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


def _delegate(module: str):
    def run(args) -> int:
        return importlib.import_module(module).main(args)
    return run


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mrairc-rt", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def add(name, fn, help_):
        p = sub.add_parser(name, help=help_)
        p.add_argument("--config", default=None, help="YAML config (default configs/default.yaml)")
        p.set_defaults(fn=fn)
        return p

    p = add("design", cmd_design, "analytical IRC design and reference models (Eqs. 3-9)")
    p.add_argument("--json", action="store_true")
    p = add("presets", cmd_presets, "the stage's load presets, with peaks measured on their frequency response")
    p.add_argument("--json", action="store_true")
    p.add_argument("--load-g", type=_nonneg("--load-g"), default=None, help="one load instead of the presets")
    p = add("simulate", cmd_simulate, "one faster-than-real-time scenario")
    _scenario_args(p)
    p.add_argument("--json", action="store_true")
    p = add("oracle", cmd_oracle, "best fixed-gain IRC for a scenario (numerical search)")
    p.add_argument("--load-g", type=_nonneg("--load-g"), default=1000.0)
    p.add_argument("--freq-hz", type=_positive("--freq-hz"), default=10.0)
    p.add_argument("--amplitude-um", type=_nonneg("--amplitude-um"), default=2.0)
    p.add_argument("--offset-um", type=_nonneg("--offset-um"), default=10.0)
    p.add_argument("--duration-s", type=_positive("--duration-s"), default=1.0)
    p.add_argument("--json", action="store_true")
    p = add("reproduce", cmd_reproduce, "the paper's Figs. 6, 7, 9 in simulation")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--no-write", action="store_true", help="don't write docs/results.md")
    p.add_argument("--oracle", action="store_true", help="also search the best fixed gains of every grid cell "
                                                         "(the yardstick; ~2 min on 2 cores)")
    p.add_argument("--plots", default=None, metavar="DIR", help="write the figures as PNGs into DIR "
                                                                "(needs matplotlib: pip install 'mrairc-rt[plots]')")

    pb = sub.add_parser("bench", help="benchmarks (timing is measured here, never asserted in tests)")
    bsub = pb.add_subparsers(dest="bench", required=True)
    p = bsub.add_parser("sim", help="controller + emulator cost per tick, and the reproduction's wall time")
    p.add_argument("--config", default=None)
    p.add_argument("--json", action="store_true")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--ticks", type=int, default=20000)
    p.add_argument("--no-reproduce", action="store_true")
    p.set_defaults(fn=cmd_bench_sim)
    for name, module, help_, parent in (("loop", "mrairc_rt.study.bench_loop", "the 10 kHz loop vs cyclictest", bsub),
                                        ("tune", "mrairc_rt.study.tune", "choose the adaptation's free parameters by "
                                                                   "search over envelope scenarios", sub),
                                        ("daemon", "mrairc_rt.service.daemon", "the 10 kHz controller daemon", sub),
                                        ("record", "mrairc_rt.clients.recorder", "record the telemetry stream", sub)):
        p = parent.add_parser(name, help=help_)
        try:
            importlib.import_module(module).add_arguments(p)
        except ModuleNotFoundError as e:  # pragma: no cover - only while a module is missing
            p.set_defaults(fn=lambda a, e=e: (print(f"not available: {e}", file=sys.stderr), 2)[1])
            continue
        if "--config" not in p._option_string_actions:
            p.add_argument("--config", default=None, help="YAML config (default configs/default.yaml)")
        p.set_defaults(fn=_delegate(module))
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"mrairc-rt {args.cmd}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
