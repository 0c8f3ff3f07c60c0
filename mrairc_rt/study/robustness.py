"""``mrairc-rt robustness``: the default law (MMST) against IRC when the emulated stage is NOT the one the controller
was designed from: the SIL's main mode perturbed off the identified family (resonance, damping, gain) or Bouc-Wen
hysteresis on, while design, safe set, load bank and schedule keep the configured (identified) stage. Every case is
a faster-than-real-time simulation (``study.sim.simulate``) of the same scenario for IRC and for MMST.
Offline code; docs/method.md section 6 has the measured table."""

from __future__ import annotations

import concurrent.futures as cf
import time

#: (name, hal.sil overrides): the issue's mismatch cases
CASES = (
    ("identified", {}),
    ("resonance +5 %", {"resonance_pct": 5.0}),
    ("resonance -5 %", {"resonance_pct": -5.0}),
    ("damping +30 %", {"damping_pct": 30.0}),
    ("damping -30 %", {"damping_pct": -30.0}),
    ("gain +10 %", {"gain_pct": 10.0}),
    ("gain -10 %", {"gain_pct": -10.0}),
    ("Bouc-Wen", {"hysteresis": {}}),
)


def _job(cfg_dict: dict, sil_over: dict, load_g: float, freq_hz: float, noise_nm: float, seed: int) -> dict:
    from mrairc_rt.config import Config, _merge  # noqa: PLC0415
    from mrairc_rt.study.sim import Scenario, simulate  # noqa: PLC0415

    cfg = Config.model_validate(_merge(cfg_dict, {"hal": {"sil": sil_over}}))
    row = {}
    for ctrl in ("irc", "mrairc"):
        s, _ = simulate(cfg, Scenario(controller=ctrl, load_g=load_g, freq_hz=freq_hz, noise_nm=noise_nm or None,
                                      quantize=bool(noise_nm) or None, seed=seed))
        row[ctrl] = {"stable": s["stable"], "max_um": s["max_um"], "rms_um": s["rms_um"]}
        if ctrl == "mrairc":
            row["load_est_g"] = s.get("load_est_g")
    return row


def robustness(cfg, loads_g, freqs_hz, cases=CASES, noise_nm: float = 0.0, seed: int = 1, workers: int = 2) -> dict:
    base = cfg.model_dump(mode="json")
    jobs = [(name, over, g, f) for name, over in cases for g in loads_g for f in freqs_hz]
    t0 = time.perf_counter()
    with cf.ProcessPoolExecutor(max_workers=workers) as ex:
        futs = [ex.submit(_job, base, over, g, f, noise_nm, seed) for _, over, g, f in jobs]
        res = [fu.result() for fu in futs]
    rows = []
    for (name, _, g, f), r in zip(jobs, res):
        i, m = r["irc"], r["mrairc"]
        rows.append({"case": name, "load_g": g, "freq_hz": f, "irc_max_um": i["max_um"], "irc_rms_um": i["rms_um"],
                     "mmst_max_um": m["max_um"], "mmst_rms_um": m["rms_um"], "load_est_g": r["load_est_g"],
                     "stable": i["stable"] and m["stable"], "rms_ratio": m["rms_um"] / i["rms_um"],
                     "max_ratio": m["max_um"] / i["max_um"]})
    worse = [r for r in rows if r["rms_ratio"] > 1.0]
    return {"rows": rows, "all_stable": all(r["stable"] for r in rows), "worst_rms_ratio": max(r["rms_ratio"] for r in rows),
            "worst_max_ratio": max(r["max_ratio"] for r in rows), "rms_worse_than_irc": len(worse),
            "cases": len(rows), "wall_s": time.perf_counter() - t0, "noise_nm": noise_nm}


def markdown(res: dict) -> str:
    lines = ["| case | load g | f Hz | IRC MAX / RMS um | MMST MAX / RMS um | RMS ratio | MAX ratio | load est. g |",
             "|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['case']} | {r['load_g']:g} | {r['freq_hz']:g} | {r['irc_max_um']:.4f} / {r['irc_rms_um']:.4f} "
                     f"| {r['mmst_max_um']:.4f} / {r['mmst_rms_um']:.4f} | {r['rms_ratio']:.3f} | {r['max_ratio']:.3f} "
                     f"| {r['load_est_g']:.0f} |" + ("" if r["stable"] else " UNSTABLE"))
    return "\n".join(lines)


def add_arguments(p) -> None:
    from mrairc_rt.argtypes import _floats, _nonneg  # noqa: PLC0415

    p.add_argument("--loads-g", type=_floats("--loads-g"), default=None,
                   help="default: the configured stage's preset (identified) loads")
    p.add_argument("--freqs-hz", type=_floats("--freqs-hz"), default=[5.0, 10.0, 20.0])
    p.add_argument("--noise-nm", type=_nonneg("--noise-nm"), default=0.0, help="sensor noise (and quantisation)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--markdown", action="store_true", help="print the table as markdown")
    p.add_argument("--json", action="store_true")


def main(args) -> int:
    from mrairc_rt.argtypes import _json  # noqa: PLC0415
    from mrairc_rt.config import load_config  # noqa: PLC0415

    cfg = load_config(args.config)
    loads = args.loads_g or cfg.stage.preset_loads()
    res = robustness(cfg, loads, args.freqs_hz, noise_nm=args.noise_nm, seed=args.seed, workers=args.workers)
    if args.json:
        print(_json(res))
    else:
        print(markdown(res))
        print(f"\n{res['cases']} cases in {res['wall_s']:.0f} s: all stable {res['all_stable']}; MMST RMS worse than "
              f"IRC in {res['rms_worse_than_irc']}; worst RMS ratio {res['worst_rms_ratio']:.3f}, worst MAX ratio "
              f"{res['worst_max_ratio']:.3f}")
    return 0 if res["all_stable"] else 3
