"""``mrairc-rt design`` and ``mrairc-rt presets``: the analytical design of the configured nominal stage (Eqs. 3-9,
with where the paper's printed numbers disagree with its equations) and the stage's load presets. ``--stage FILE``
selects a stage file (``mrairc-rt identify``) instead of the configured stage."""

from __future__ import annotations

import math

from mrairc_rt.argtypes import _json, _nonneg
from mrairc_rt.config import load_config


def _stage_arg(p) -> None:
    p.add_argument("--stage", default=None, metavar="FILE",
                   help="a stage file (mrairc-rt identify) instead of the configured stage")


def add_design_arguments(p) -> None:
    p.add_argument("--json", action="store_true")
    _stage_arg(p)


def design_main(args) -> int:
    from mrairc_rt.wiring import build_design
    from mrairc_rt.control.design import paper_discrepancies
    from mrairc_rt.plant.models import EQ1

    cfg = load_config(args.config, stage_file=getattr(args, "stage", None))
    des = build_design(cfg)
    if args.json:
        print(_json(des.as_dict()))
        return 0
    if cfg.stage.identified is not None:
        print(f"Stage file: {cfg.stage.file} ({cfg.stage.identified.name}, nominal load "
              f"{cfg.stage.identified.nominal_load_g:g} g)")
    g = des.model
    print(f"Nominal model: sigma^2 = {g.sigma2:.6g}, xi = {g.xi:.5f}, wn = {g.wn_rad_s:.2f} rad/s "
          f"({g.wn_rad_s / 2 / math.pi:.1f} Hz), DC gain {g.dc_gain:.4f} um/V")
    print(f"Eq. 3  d      = {des.d:.4f}")
    print(f"Eq. 5  xi_max = {des.xi_max:.4f}")
    print(f"Eq. 6  kd     = {des.kd:.1f}")
    print(f"Eq. 7  kt*kd  < {des.kt_kd_max:.4g}  ->  kt < {des.kt_max:.1f} at this kd; chosen kt = {des.kt:g}")
    print("Eq. 8  M_damp  den = [" + ", ".join(f"{x:.5g}" for x in des.m_damp_den) + "]")
    print("Eq. 9  M_track den = [" + ", ".join(f"{x:.5g}" for x in des.m_track_den) + "]")
    if des.model != EQ1:
        return 0
    print("\nWhere the paper's printed numbers disagree with its equations:")
    for d in paper_discrepancies(des):
        print(f"  - {d['what']}: paper {d['paper']:.6g}, equations {d['equations']:.6g} "
              f"({d['rel_diff'] * 100:+.2f} %). {d['note']}")
    return 0


def add_presets_arguments(p) -> None:
    p.add_argument("--json", action="store_true")
    p.add_argument("--load-g", type=_nonneg("--load-g"), default=None, help="one load instead of the presets")
    _stage_arg(p)


def presets_main(args) -> int:
    from mrairc_rt.plant.models import measure_peak

    cfg = load_config(args.config, stage_file=getattr(args, "stage", None))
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
