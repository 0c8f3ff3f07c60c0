"""A live scope of a running daemon in the browser (Bokeh server; the optional ``scope`` extra).

    pip install 'mrairc-rt[scope]'
    mrairc-rt scope [--port 5006] [--command-endpoint URL --telemetry-endpoint URL | --config FILE]
    # then open http://127.0.0.1:5006/ (--show opens it; --address 0.0.0.0 --allow-origin HOST:PORT for others)

The page shows y_d and y, the tracking error, the drive, kd and kt, the load estimate (and the SIL's actual load),
the state, fault and events, and the loop's timing from the stats topic (miss rate, lateness percentiles, stalls),
updated --redraw-hz times a second with min/max decimation (the decimation is shown on the page). Controls start a
scan (frequency, amplitude, offset, periods), stop, move to a setpoint, set the load (only when the driver declares
settable_load), switch the controller and reset a fault, each through the protocol's commands, with the daemon's
reply or error shown.

Prints one JSON line when it serves ({"event": "ready", "url", ...}) and one when it stops; --seconds S stops it
after S seconds (scripts/scope_headless runs it with a headless browser for measurements). Exit status: 0, or 2 for
bad arguments or Bokeh missing.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys

from mrairc_rt.argtypes import RawDefaultsHelpFormatter, _integer, _positive
from mrairc_rt.clients.connection import add_connection_arguments, connection_from_args, free_tcp_port

MISSING_BOKEH = ("mrairc-rt scope needs Bokeh, an optional dependency: pip install 'mrairc-rt[scope]' "
                 "(or pip install 'bokeh>=3.4')")


def _redraw_hz(s: str) -> float:
    v = _positive("--redraw-hz")(s)
    if v > 60:
        raise argparse.ArgumentTypeError(f"--redraw-hz must be <= 60 (a browser redraws at most that often), got {s!r}")
    return v


def _port(s: str) -> int:
    v = _integer("--port")(s)
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"--port must be in 0-65535 (0: any free port), got {s!r}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = RawDefaultsHelpFormatter
    p.description = __doc__
    add_connection_arguments(p)
    p.add_argument("--address", default="127.0.0.1", help="address the page is served on")
    p.add_argument("--port", type=_port, default=5006, help="HTTP port (0: any free port, shown in the ready line)")
    p.add_argument("--allow-origin", action="append", default=[], metavar="HOST:PORT",
                   help="another origin the page may be opened from (repeatable; e.g. the machine's name)")
    p.add_argument("--redraw-hz", type=_redraw_hz, default=10.0, help="page updates per second")
    p.add_argument("--window-s", type=_positive("--window-s"), default=2.0, help="seconds of telemetry shown")
    p.add_argument("--decimate", type=_integer("--decimate"), default=None, metavar="N",
                   help="samples per min/max bucket (default: about 2000 points per trace over the window)")
    p.add_argument("--status-hz", type=_positive("--status-hz"), default=2.0, help="status polls per second")
    p.add_argument("--seconds", type=_positive("--seconds"), default=None, metavar="S",
                   help="stop serving after S seconds (default: until Ctrl-C or SIGTERM)")
    p.add_argument("--show", action="store_true", help="open the page in this machine's browser")


def main(args: argparse.Namespace) -> int:
    if importlib.util.find_spec("bokeh") is None:
        print(MISSING_BOKEH, file=sys.stderr)
        return 2
    if args.decimate is not None and args.decimate < 1:
        print(f"mrairc-rt scope: error: --decimate must be >= 1, got {args.decimate}", file=sys.stderr)
        return 2
    conn = connection_from_args(args)  # ValueError -> exit 2 (mrairc_rt.cli)
    from mrairc_rt.clients.client import DaemonError  # noqa: PLC0415
    from mrairc_rt.clients.scope_app import ScopeOptions, serve  # noqa: PLC0415

    rate = 10000.0
    try:  # the loop's rate sets the decimation; the page starts without it, and says so, if the daemon is not up
        with conn.client() as c:
            rate = float(c.status()["rate_hz"])
    except DaemonError as e:
        print(f"mrairc-rt scope: warning: {e}; assuming a {rate:g} Hz loop until it answers", file=sys.stderr)
    opts = ScopeOptions(redraw_hz=args.redraw_hz, status_hz=args.status_hz, window_s=args.window_s, rate_hz=rate,
                        factor=args.decimate)
    port = args.port or free_tcp_port(args.address)
    return serve(conn, opts, address=args.address, port=port, allow_origin=args.allow_origin, seconds=args.seconds,
                 show=args.show)


def console(argv: list[str] | None = None) -> int:
    """The ``mrairc-scope`` console script (``python -m mrairc_rt.clients.scope``): ``mrairc-rt scope`` without the
    other subcommands' imports."""
    p = argparse.ArgumentParser(prog="mrairc-scope")
    add_arguments(p)
    a = p.parse_args(argv)
    try:
        return main(a)
    except ValueError as e:  # EndpointError, UsageError, a config that does not load
        print(f"mrairc-scope: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(console())
