"""``mrairc-rt``: one subcommand per tool. Each command lives in its own module, which defines
``add_arguments(parser)`` and ``main(args) -> exit code``; this file only lists them (``COMMANDS``)."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

#: (name, module, help, "add_arguments" name, "main" name); ``bench`` subcommands in ``BENCH``
COMMANDS = (
    ("design", "mrairc_rt.study.inspect", "analytical IRC design and reference models (Eqs. 3-9)",
     "add_design_arguments", "design_main"),
    ("presets", "mrairc_rt.study.inspect", "the stage's load presets, with peaks measured on their frequency "
                                           "response", "add_presets_arguments", "presets_main"),
    ("identify", "mrairc_rt.ident.cli", "identify the stage from a sweep on the HAL or from measured responses; "
                                        "writes a stage file", "add_arguments", "main"),
    ("simulate", "mrairc_rt.study.sim", "one faster-than-real-time scenario", "add_arguments", "main"),
    ("robustness", "mrairc_rt.study.robustness", "MMST vs IRC when the emulated stage is off the identified one "
                                                 "(resonance, damping, gain, Bouc-Wen)", "add_arguments", "main"),
    ("oracle", "mrairc_rt.study.oracle", "best fixed-gain IRC for a scenario (numerical search)", "add_arguments",
     "main"),
    ("reproduce", "mrairc_rt.study.reproduce", "the paper's Figs. 6, 7, 9 in simulation", "add_arguments", "main"),
    ("tune", "mrairc_rt.study.tune", "choose the adaptation's free parameters by search over envelope scenarios",
     "add_arguments", "main"),
    ("daemon", "mrairc_rt.service.daemon", "the 10 kHz controller daemon", "add_arguments", "main"),
    ("emulator", "mrairc_rt.service.emulator", "the emulated DAC/ADC board in a process of its own (registers in "
                                               "shared memory, output watchdog) for hal.dspace.board: shm",
     "add_arguments", "main"),
    ("record", "mrairc_rt.clients.recorder", "record the telemetry stream", "add_arguments", "main"),
    ("export", "mrairc_rt.clients.export", "convert a recording to HDF5 (NeXus-like), NPZ or CSV, streaming",
     "add_arguments", "main"),
    ("keys", "mrairc_rt.clients.keys", "make CURVE key pairs for the daemon and its clients (secrets mode 0600)",
     "add_arguments", "main"),
    ("probe", "mrairc_rt.clients.probe", "one status request with a short timeout: exit 0 when the loop runs "
                                         "(a health check)", "add_arguments", "main"),
    ("ctl", "mrairc_rt.clients.ctl", "command line for a running daemon: status, scan, setpoint, load, gains, ..., "
                                    "events", "add_arguments", "main"),
    ("scope", "mrairc_rt.clients.scope", "live scope of a running daemon in the browser (Bokeh server: the scope extra)",
     "add_arguments", "main"),
)
BENCH = (
    ("sim", "mrairc_rt.study.bench_sim", "controller + emulator cost per tick, and the reproduction's wall time"),
    ("loop", "mrairc_rt.study.bench_loop", "the 10 kHz loop vs cyclictest"),
)


def _delegate(module: str, fn: str):
    def run(args) -> int:
        return getattr(importlib.import_module(module), fn)(args)
    return run


def _add(sub, name: str, module: str, help_: str, add: str = "add_arguments", main: str = "main") -> None:
    from mrairc_rt.argtypes import DefaultsHelpFormatter  # noqa: PLC0415

    # every option's default is shown in --help (DefaultsHelpFormatter: unless None/False or already said)
    p = sub.add_parser(name, help=help_, description=help_, formatter_class=DefaultsHelpFormatter)
    getattr(importlib.import_module(module), add)(p)
    if "--config" not in p._option_string_actions:
        p.add_argument("--config", default=None, metavar="FILE",
                       help="YAML config: a path, or the name of a file in the configs directory, e.g. "
                            "dspace-emulated.yaml (default: default.yaml there)")
    p.set_defaults(fn=_delegate(module, main))


def build_parser() -> argparse.ArgumentParser:
    from mrairc_rt import __version__  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="mrairc-rt", description="Real-time MRAIRC controller service for a piezo "
                                 "nanopositioning stage: design, simulation, the 10 kHz daemon and its tools.")
    ap.add_argument("--version", action="version", version=f"mrairc-rt {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    for name, module, help_, add, main_ in COMMANDS:
        _add(sub, name, module, help_, add, main_)
    pb = sub.add_parser("bench", help="benchmarks (timing is measured here, never asserted in tests)")
    bsub = pb.add_subparsers(dest="bench", required=True)
    for name, module, help_ in BENCH:
        _add(bsub, name, module, help_)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"mrairc-rt {args.cmd}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mrairc-rt {args.cmd}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `mrairc-rt simulate --json | head`: the reader has gone, not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's final flush does not fail again
        return 0


if __name__ == "__main__":
    sys.exit(main())
