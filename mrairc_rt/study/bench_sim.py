"""``mrairc-rt bench sim``: cost of one tick of the simulation in CPython -- the daemon's cycle (read, reference,
fault checks, controller update, write, telemetry row) against the SIL emulator, run by ``sim.run`` exactly as
the simulation runs it -- and the wall time of the whole paper reproduction. IRC and MRAIRC are timed
interleaved, in the same process, ``repeats`` times each; medians are reported (the machine is shared and
noisy)."""

from __future__ import annotations

import statistics
import time

from mrairc_rt.config import Config
from mrairc_rt.control.references import raster


def _one(cfg: Config, built, controller: str, ticks: int) -> float:
    from mrairc_rt.wiring import build_hal
    from mrairc_rt.study.sim import Scenario, make_controller

    from mrairc_rt.study.sim import run
    from mrairc_rt.wiring import fault_monitor

    hal = build_hal(cfg, load_g=1000.0)
    hal.configure()
    hal.activate()
    ctrl = make_controller(cfg, built, Scenario(controller=controller))
    ctrl.reset(hal.read(), 0.0, 0.0)
    yd = raster(cfg.ts_s, 10.0, 2.0, 10.0, 1e3, 0.0)[:ticks]
    mon = fault_monitor(cfg)
    t0 = time.perf_counter_ns()
    log = run(ctrl, hal, yd, diverge_um=1e9, faults=mon)
    dt = time.perf_counter_ns() - t0
    if not log.stable or len(log.y) != len(yd):
        raise RuntimeError(f"bench sim: the {controller} run stopped early ({log.extra})")
    return dt / len(yd) / 1e3


def bench_sim(cfg: Config, repeats: int = 7, ticks: int = 20000, with_reproduce: bool = True) -> dict:
    from mrairc_rt.wiring import build

    built = build(cfg)
    irc, mr = [], []
    for _ in range(repeats):
        irc.append(_one(cfg, built, "irc", ticks))
        mr.append(_one(cfg, built, "mrairc", ticks))
    out = {"irc_us_per_tick": statistics.median(irc), "mrairc_us_per_tick": statistics.median(mr),
           "irc_us_per_tick_all": [round(x, 3) for x in irc], "mrairc_us_per_tick_all": [round(x, 3) for x in mr],
           "ticks_per_run": ticks, "repeats": repeats,
           "realtime_factor_mrairc": (cfg.ts_s * 1e6) / statistics.median(mr)}
    if with_reproduce:
        from mrairc_rt.study.reproduce import reproduce

        t0 = time.perf_counter()
        reproduce(cfg, quiet=True)
        out["reproduce_wall_s"] = time.perf_counter() - t0
    return out


# ---- CLI: mrairc-rt bench sim --------------------------------------------------------------------------------------
def add_arguments(p) -> None:
    p.add_argument("--json", action="store_true")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--ticks", type=int, default=20000)
    p.add_argument("--no-reproduce", action="store_true")


def main(args) -> int:
    from mrairc_rt.argtypes import _json  # noqa: PLC0415
    from mrairc_rt.config import load_config  # noqa: PLC0415

    out = bench_sim(load_config(args.config), repeats=args.repeats, ticks=args.ticks,
                    with_reproduce=not args.no_reproduce)
    print(_json(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0
