"""``mrairc-rt identify``: identification from a sweep through the configured HAL at one or several loads (on the
SIL the load is set through the driver's ``settable_load`` capability), or from measured responses in files
(CSV, npz, mat); writes a stage file (``--out``) and optionally a Bode figure (``--bode``); ``--json``."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from mrairc_rt.argtypes import _band, _floats, _json, _nonneg, _positive, _set_overrides


def _file_spec(s: str) -> tuple[float, str]:
    load, sep, path = s.partition(":")
    try:
        if not sep:
            raise ValueError
        return float(load), path
    except ValueError:
        raise argparse.ArgumentTypeError(f"--file takes LOAD_G:PATH, e.g. 200:meas_200g.mat; got {s!r}") from None


def add_arguments(p) -> None:
    src = p.add_argument_group("source (a sweep on the configured HAL unless --file is given)")
    src.add_argument("--loads-g", type=_floats("--loads-g"), default=None,
                     help="sweep at these loads (comma-separated; default: the configured stage's preset loads on a "
                          "driver that can set the load, else --load-g)")
    src.add_argument("--load-g", type=_nonneg("--load-g"), default=None,
                     help="the stage's present load (a driver that cannot set it: one load per run, with --append)")
    src.add_argument("--file", type=_file_spec, action="append", default=[], metavar="LOAD_G:PATH",
                     help="a measured response at that load (.csv, .npz, .mat; repeatable)")
    src.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="config override, e.g. --set hal.sil.noise_nm_rms=3 --set hal.sil.quantize=true "
                          "--set ident.excitation.kind=sweep")
    ex = p.add_argument_group("excitation (defaults: the config's ident section)")
    ex.add_argument("--excitation", choices=("multisine", "sweep"), default=None)
    ex.add_argument("--amplitude-v", type=_positive("--amplitude-v"), default=None, help="peak deviation, V")
    ex.add_argument("--f-lo-hz", type=_positive("--f-lo-hz"), default=None)
    ex.add_argument("--f-hi-hz", type=_positive("--f-hi-hz"), default=None)
    ex.add_argument("--duration-s", type=_positive("--duration-s"), default=None)
    ex.add_argument("--u0-v", type=_nonneg("--u0-v"), default=None, help="operating point drive, V")
    ex.add_argument("--offset-um", type=_nonneg("--offset-um"), default=None,
                    help="operating point displacement on the prior model, um")
    ex.add_argument("--closed-loop", action="store_true", default=None,
                    help="with a low-gain IRC (the reference as instrument)")
    fi = p.add_argument_group("files")
    fi.add_argument("--format", choices=("csv", "npz", "mat"), default=None)
    for v, what in (("freq", "the frequency vector"), ("resp", "the complex response"), ("mag", "the magnitude"),
                    ("phase", "the phase"), ("re", "the real part"), ("im", "the imaginary part"),
                    ("struct", "(mat) the struct holding them")):
        fi.add_argument(f"--{v}-var", default=None, metavar="NAME", help=f"variable/column of {what}")
    fi.add_argument("--columns", default=None, help="CSV without a header: column names, e.g. f_hz,re,im")
    fi.add_argument("--freq-unit", choices=("hz", "rad/s"), default=None)
    fi.add_argument("--mag-unit", choices=("db", "linear"), default=None)
    fi.add_argument("--phase-unit", choices=("deg", "rad"), default=None)
    fi.add_argument("--ts-s", type=_positive("--ts-s"), default=None,
                    help="the file was measured through a zero-order hold at this period (the fit models it)")
    fi.add_argument("--delay-samples", type=int, default=0, help="with --ts-s: the loop's compute delay")
    ft = p.add_argument_group("fit")
    ft.add_argument("--band", type=_band, default=None, metavar="LO:HI", help="fit band in Hz (default: automatic)")
    ft.add_argument("--no-residual", action="store_true", help="no static term for the modes above the band")
    ft.add_argument("--modes", type=int, default=None, help="modes of the modal fit (0/1: none; default 4)")
    ft.add_argument("--coherence-min", type=float, default=None)
    out = p.add_argument_group("output")
    out.add_argument("--out", default=None, metavar="STAGE.yaml", help="write the stage file")
    out.add_argument("--append", action="store_true", help="merge into an existing --out (a load measured again "
                                                            "is replaced)")
    out.add_argument("--name", default=None, help="the stage's name (default: the file's stem)")
    out.add_argument("--description", default="")
    out.add_argument("--nominal-load-g", type=_nonneg("--nominal-load-g"), default=None)
    out.add_argument("--bode", default=None, metavar="FIG.png", help="Bode figure of measured vs fitted")
    out.add_argument("--frf-out", default=None, metavar="DIR", help="write each measured response (npz) here")
    out.add_argument("--json", action="store_true")
    out.add_argument("--quiet", action="store_true")


def _ident_overrides(args) -> dict:
    o: dict = {}
    exc = {k: v for k, v in (("kind", args.excitation), ("amplitude_v", args.amplitude_v), ("f_lo_hz", args.f_lo_hz),
                             ("f_hi_hz", args.f_hi_hz), ("duration_s", args.duration_s)) if v is not None}
    if exc:
        o["excitation"] = exc
    for k, v in (("u0_v", args.u0_v), ("offset_um", args.offset_um), ("closed_loop", args.closed_loop),
                 ("coherence_min", args.coherence_min)):
        if v is not None:
            o[k] = v
    fit = {}
    if args.band is not None:
        fit["band_hz"] = list(args.band)
    if args.no_residual:
        fit["residual"] = False
    if args.modes is not None:
        fit["max_modes"] = args.modes
    if fit:
        o["fit"] = fit
    return o


def main(args) -> int:
    from mrairc_rt.config import _merge, load_config  # noqa: PLC0415
    from mrairc_rt.ident import identify as idf  # noqa: PLC0415
    from mrairc_rt.plant.stagefile import load_stage_file, write_stage_file  # noqa: PLC0415

    over = _set_overrides(args.set)
    io = _ident_overrides(args)
    if io:
        over = _merge(over, {"ident": io})
    cfg = load_config(args.config, over)
    t0 = time.perf_counter()
    log = (lambda *a: None) if (args.quiet or args.json) else (lambda *a: print(*a, file=sys.stderr))
    if args.file:
        opts = {k: getattr(args, k) for k in ("freq_var", "resp_var", "mag_var", "phase_var", "re_var", "im_var",
                                               "freq_unit", "mag_unit", "phase_unit") if getattr(args, k)}
        if args.format:
            opts["fmt"] = args.format
        if args.columns:
            opts["columns"] = args.columns
        if args.struct_var:
            opts["struct_var"] = args.struct_var
        if args.ts_s:
            opts.update(ts_s=args.ts_s, delay_samples=args.delay_samples)
        results = idf.identify_files([(g, path, opts) for g, path in args.file], cfg.ident)
        source = {"method": "file", "files": [f"{g:g} g: {path}" for g, path in args.file]}
    else:
        from hal.base import CAP_SETTABLE_LOAD, CAP_TRUE_LOAD  # noqa: PLC0415
        from mrairc_rt.wiring import build_hal, true_stage  # noqa: PLC0415

        hal = build_hal(cfg, load_g=args.load_g if args.load_g is not None else cfg.hal.sil.load_g)
        loads = args.loads_g
        if loads is None:
            if args.load_g is not None:
                loads = [args.load_g]
            elif CAP_SETTABLE_LOAD in hal.capabilities:
                loads = cfg.stage.preset_loads()
            else:
                raise ValueError(f"driver {cfg.hal.driver} cannot set the load: give --load-g (the stage's present "
                                 f"load) and --append each load's run to the stage file")
        # an emulated stage (SIL, emulated board) knows its truth: the fits are reported against it
        truth = true_stage(cfg)[0] if CAP_TRUE_LOAD in hal.capabilities else None
        hal.configure()
        hal.activate()
        try:
            results = idf.identify_sweeps(cfg, loads, hal=hal, truth_for=truth,
                                          progress=lambda r: log(f"[identify] {r.load_g:g} g: fn "
                                                                 f"{r.fit.model.wn_rad_s / 2 / math.pi:.2f} Hz, xi "
                                                                 f"{r.fit.model.xi:.4f}, fit {r.fit.fit_percent:.2f} %"
                                                                 f" ({r.stage_time_s:.1f} s stage time)"))
        finally:
            hal.deactivate()
            hal.close()
        e = cfg.ident.excitation
        source = {"method": "sweep", "driver": cfg.hal.driver, "excitation": e.kind,
                  "band_hz": [e.f_lo_hz, e.f_hi_hz], "amplitude_v": e.amplitude_v, "duration_s": e.duration_s,
                  "closed_loop": cfg.ident.closed_loop, "loads_g": loads}
        if cfg.hal.driver in ("sil", "dspace"):
            s = cfg.hal.sil
            source["sil"] = {"noise_nm_rms": s.noise_nm_rms, "quantize": s.quantize or cfg.hal.driver == "dspace",
                             "seed": s.seed, "stage_file": s.stage_file, "resonance_pct": s.resonance_pct,
                             "damping_pct": s.damping_pct, "gain_pct": s.gain_pct,
                             "extra_modes": len(s.extra_modes), "hysteresis": s.hysteresis is not None}
    wall = time.perf_counter() - t0
    report = {"loads": [r.as_dict() for r in results], "wall_s": wall,
              "stage_time_s": sum(r.stage_time_s or 0.0 for r in results)}
    if args.frf_out:
        from mrairc_rt.ident.importers import write_frf  # noqa: PLC0415

        d = Path(args.frf_out)
        d.mkdir(parents=True, exist_ok=True)
        report["frf_files"] = [str(write_frf(d / f"frf_{r.load_g:g}g.npz", r.frf)) for r in results]
    if args.out:
        outp = Path(args.out)
        base = load_stage_file(outp) if args.append and outp.exists() else None
        name = args.name or (base.name if base is not None else outp.stem)
        sf = idf.stage_file(results, name, cfg.ident, args.description, args.nominal_load_g, base,
                            provenance={"identify": source, "command": "mrairc-rt " + " ".join(sys.argv[1:])})
        write_stage_file(outp, sf, header=f"Stage file written by `mrairc-rt identify` "
                                          f"({len(sf.loads)} loads). Validated by mrairc_rt.plant.stagefile.StageFile.")
        report["stage_file"] = str(outp)
    if args.bode:
        report["bode"] = str(idf.bode_figure(results, args.bode))
    if args.json:
        print(_json(report))
    else:
        print(f"{'load_g':>7} {'fn_hz':>9} {'xi':>8} {'dc_gain':>8} {'peak_hz':>8} {'peak_db':>8} {'fit_%':>7} "
              f"{'band_hz':>13}")
        for r in report["loads"]:
            print(f"{r['load_g']:7g} {r['fn_hz']:9.3f} {r['xi']:8.5f} {r['dc_gain']:8.5f} {r['peak_hz']:8.2f} "
                  f"{r['peak_db']:8.3f} {r['fit_percent']:7.2f} {r['band_hz'][0]:6.1f}-{r['band_hz'][1]:<6.1f}")
        if "stage_file" in report:
            print(f"wrote {report['stage_file']}")
        if "bode" in report:
            print(f"wrote {report['bode']}")
    return 0
