#!/usr/bin/env python3
"""A coarse MMST gain schedule with the present tuner code (mrairc_rt.study.tune.compute_schedule), for a stage whose
schedule has not been computed yet: fewer rows and scan frequencies than `mrairc-rt tune --schedule compute`
(which uses tune.SCHEDULE_LOADS_G x FREQS_HZ). Resumable (--state). Example (the README's "Your own stage"):

    python scripts/coarse_schedule.py --config configs/example.yaml --loads-g 0,125,250,375,500,750,1000,1250,1500 \\
        --freqs-hz 5,10,20 --out configs/stages/example-schedule.yaml
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mrairc_rt.config import load_config
from mrairc_rt.study import tune


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True)
    ap.add_argument("--loads-g", required=True)
    ap.add_argument("--freqs-hz", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--state", default=None, help="resume file (default OUT.state.jsonl)")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    cfg = load_config(a.config)
    if cfg.hal.sil.stage_file is not None or cfg.hal.sil.resonance_pct or cfg.hal.sil.damping_pct or cfg.hal.sil.gain_pct:
        print("refusing: the config's SIL runs a true stage of its own; a schedule is computed on the belief "
              "(the stage file) only", file=sys.stderr)
        return 2
    loads = tuple(float(x) for x in a.loads_g.split(","))
    freqs = tuple(float(x) for x in a.freqs_hz.split(","))
    out = Path(a.out)
    state = tune.State(Path(a.state) if a.state else out.with_suffix(out.suffix + ".state.jsonl"))
    ex, close = tune.make_executor(None, a.workers)
    t0 = time.perf_counter()
    try:
        _, schedule = tune.compute_schedule(ex, state, cfg.model_dump(mode="json"), loads, freqs, quiet=False)
    finally:
        close()
        state.close()
    schedule["note"] = (f"COARSE schedule ({len(loads)} rows x {len(freqs)} frequencies) by scripts/coarse_schedule.py "
                        f"(the present tuner, {time.perf_counter() - t0:.0f} s on {a.workers} processes); replace by "
                        f"`mrairc-rt tune --schedule compute`. " + schedule["note"])
    tune.write_schedule(out, schedule)
    print(f"wrote {out} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
