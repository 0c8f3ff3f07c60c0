"""``mrairc-rt emulator``: the emulated DAC/ADC board in a process of its own, its registers in shared memory
(``hal/shm.py``), so that it outlives the daemon as real hardware does: when the daemon dies, the board's output
watchdog puts the output at the safe value.

    mrairc-rt emulator --config dspace-shm.yaml            # serves /dev/shm/<hal.dspace.shm_name>
    mrairc-rt daemon --config dspace-shm.yaml              # the dSPACE driver on board 'shm'

The stage is the configuration's emulated one (``hal.sil``: load, noise, hysteresis, extra modes, seed; the stage
family), built here by ``mrairc_rt.wiring.make_plant``; the board (``hal.shm.BoardEmulator``) wakes every
``--period-us`` (default: the loop period) on CLOCK_MONOTONIC deadlines, steps the plant by the whole periods that
elapsed with the DAC code it finds, samples the ADC and runs the watchdog. It never waits for the daemon.

stdout: one JSON line ``{"event": "ready", "pid", "path", "period_ns", "ts_s", ...}`` when the registers are up,
and ``{"event": "exit", ...}`` (wake-ups, late ones, watchdog expiries) when it stops (SIGINT / SIGTERM, or
``--seconds``); the registers' file is removed then. Exit code 2: bad configuration, or another emulator is
serving the same name.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="YAML config: the stage (hal.sil), the converter chain, the safe "
                                                    "value, the board's name (hal.dspace.shm_name)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, e.g. --set hal.sil.load_g=1000")
    p.add_argument("--shm-name", metavar="NAME", help="registers' name or absolute path (default: hal.dspace.shm_name)")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until a signal)")
    p.add_argument("--period-us", type=float, default=None,
                   help="wake-up period, us (default: the loop period; the plant always steps at the loop period)")
    p.add_argument("--cpu", type=int, default=None, help="pin the emulator to this CPU (default: not pinned)")
    p.add_argument("--fifo-priority", type=int, default=0, help="SCHED_FIFO priority (0: the normal scheduler)")


def main(args: argparse.Namespace) -> int:
    from hal.shm import BoardEmulator, BoardError, board_path  # noqa: PLC0415
    from mrairc_rt.config import load_config  # noqa: PLC0415
    from mrairc_rt.service import rt  # noqa: PLC0415
    from mrairc_rt.service.daemon import _parse_set  # noqa: PLC0415
    from mrairc_rt.wiring import make_plant  # noqa: PLC0415

    try:
        cfg = load_config(args.config, _parse_set(args.set))
    except Exception as e:  # noqa: BLE001 - report config errors cleanly
        print(f"mrairc-rt emulator: bad configuration: {e}", file=sys.stderr)
        return 2
    if args.seconds is not None and not args.seconds > 0:
        print("mrairc-rt emulator: --seconds must be > 0", file=sys.stderr)
        return 2
    if args.period_us is not None and not 1.0 <= args.period_us <= 1e6:
        print("mrairc-rt emulator: --period-us must be in [1, 1e6]", file=sys.stderr)
        return 2
    try:
        path = board_path(args.shm_name or cfg.hal.dspace.shm_name)
        emu = BoardEmulator(path, make_plant(cfg), cfg.ts_s, chain=cfg.hal.chain.spec(),
                            period_ns=None if args.period_us is None else int(round(args.period_us * 1e3)),
                            initial_u_v=cfg.hal.sil.initial_u_v, safe_u_v=cfg.hal.safe_u_v)
    except (BoardError, ValueError, OSError) as e:
        print(f"mrairc-rt emulator: {e}", file=sys.stderr)
        return 2
    steps = [rt.set_timerslack(1)]
    if args.cpu is not None:
        steps.append(rt.pin_cpu(args.cpu))
    if args.fifo_priority:
        steps.append(rt.set_fifo(args.fifo_priority))
    warnings = [s.warning for s in steps if s.warning]
    for w in warnings:
        print(f"mrairc-rt emulator: warning: {w}", file=sys.stderr)

    def on_signal(signum, frame) -> None:
        emu.stop_requested = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(json.dumps({"event": "ready", "pid": os.getpid(), "path": str(emu.path), "period_ns": emu.period_ns,
                      "ts_s": cfg.ts_s, "load_g": cfg.hal.sil.load_g, "safe_u_v": cfg.hal.safe_u_v,
                      "warnings": warnings}), flush=True)
    try:
        emu.run(args.seconds)
    finally:
        stats = emu.stats()
        emu.close(unlink=True)
    print(json.dumps({"event": "exit", "path": str(path), **stats}), flush=True)
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="mrairc-rt emulator", description=__doc__.split("\n")[0])
    add_arguments(_p)
    sys.exit(main(_p.parse_args()))
