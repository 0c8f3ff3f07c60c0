"""A command line for a running daemon (docs/protocol.md): one subcommand per command, a live tail of its events.

    mrairc-rt ctl status                       # the daemon's state, gains, load, scan, timing
    mrairc-rt ctl scan --freq-hz 10 --amplitude-um 2 --periods 5   # waits for scan_finished: MAX / RMS
    mrairc-rt ctl setpoint 20 --ramp-um-s 100
    mrairc-rt ctl load 1000                    # SIL (a driver with the settable_load capability)
    mrairc-rt ctl gains [--kd 1074 --kt 299 --gamma-d G --gamma-t G]   # no flag: show them
    mrairc-rt ctl adapt run|freeze|reset
    mrairc-rt ctl controller irc|mrairc
    mrairc-rt ctl stop | reset-fault | reset-stats | shutdown | lease | release
    mrairc-rt ctl identify [--load-g G]        # the live identification: waits for the fit
    mrairc-rt ctl config [loop.rate_hz]        # the daemon's validated configuration, or one key of it
    mrairc-rt ctl events [--count N] [--seconds S]   # live tail of the evt topic, until Ctrl-C

(``mrairc-ctl`` is the same program.) Human-readable tables by default; --json prints the daemon's reply as JSON
(``events --json``: one JSON object per line). The connection flags (--command-endpoint, --telemetry-endpoint,
--config, --timeout, --client-key/--server-key, --json) go before or after the subcommand. Every wait is bounded:
--timeout for each reply; ``scan`` waits at most --timeout + twice the scan's duration + 10 s for its event;
``events`` first asks ``status`` (an unreachable daemon is exit 4, not a silent tail) and ends with exit 4 when the
daemon falls silent (no stats for --idle-s).

Exit status:
  0    done (the daemon accepted the command; events: --count reached, --seconds elapsed, Ctrl-C or the daemon's exit)
  1    accepted but not achieved: the scan was aborted, or fewer events than --count arrived within --seconds
  2    usage: bad arguments, a malformed endpoint, key files missing, no such config key
  3    refused by the daemon (ok: false; its message on stderr, the reply on stdout with --json)
  4    unreachable or timed out: no reply within --timeout, no telemetry where the events are published, silence
  130  interrupted (Ctrl-C) while waiting for a reply or a scan
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from dataclasses import dataclass

from mrairc_rt.argtypes import RawDefaultsHelpFormatter, _integer, _json, _nonneg, _number, _positive
from mrairc_rt.clients import present
from mrairc_rt.clients.client import DaemonError, DaemonTimeout
from mrairc_rt.clients.connection import Connection, add_connection_arguments, connection_from_args

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_REFUSED, EXIT_UNREACHABLE, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130
PROG = "mrairc-rt ctl"


class NoTelemetry(TimeoutError):
    """The daemon answers commands but nothing arrives on the telemetry endpoint."""


class UsageProblem(ValueError):
    """The arguments are well-formed but ask for something that is not there (exit 2)."""


def exit_code(exc: BaseException) -> int:
    """What an exception raised while talking to the daemon means for the exit status."""
    if isinstance(exc, (DaemonTimeout, TimeoutError)):  # DaemonTimeout is a DaemonError too: first
        return EXIT_UNREACHABLE
    if isinstance(exc, DaemonError):
        return EXIT_REFUSED
    if isinstance(exc, (ValueError, FileNotFoundError)):  # EndpointError, UsageError, config errors
        return EXIT_USAGE
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    raise exc


@dataclass
class Out:
    """Where a subcommand writes: ``out`` (tables or JSON), ``err`` (diagnostics)."""

    out: object = None
    err: object = None
    json: bool = False

    def __post_init__(self) -> None:
        self.out = self.out or sys.stdout
        self.err = self.err or sys.stderr

    def emit(self, data, text: str) -> None:
        print(_json(data) if self.json else text, file=self.out, flush=True)

    def line(self, data, text: str) -> None:
        """One record of a stream: a compact JSON line, or the text."""
        print(_json(data, indent=None) if self.json else text, file=self.out, flush=True)

    def note(self, text: str) -> None:
        print(text, file=self.err, flush=True)


# ---- subcommands: each (args, conn, out) -> exit code ------------------------------------------------------------
def _reply(o: Out, r: dict, title: str | None = None) -> int:
    text = present.table(present.reply_rows(r))
    o.emit(r, f"{title}\n{text}" if title and text else (title or text or f"{r.get('cmd')}: ok"))
    return EXIT_OK


def cmd_status(a, conn: Connection, o: Out) -> int:
    with conn.client() as c:
        st = c.request("status", fresh=True if a.fresh else None, stall_log=True if a.stall_log else None)
    rows = present.status_rows(st)
    if a.stall_log and st.get("stall_log"):
        sl = st["stall_log"]
        rows.append(("stall log", f"{len(sl.get('episodes', []))} episodes (dropped {sl.get('dropped', 0)}), "
                                  f"{sl.get('clock')}"))
    o.emit(st, present.table(rows))
    return EXIT_OK


def cmd_simple(method: str, *names: str):
    """A subcommand that sends one command with the positional/flag values ``names`` and shows the reply."""
    def run(a, conn: Connection, o: Out) -> int:
        with conn.client() as c:
            r = getattr(c, method)(**{n: getattr(a, n) for n in names})
        return _reply(o, r)
    return run


def cmd_gains(a, conn: Connection, o: Out) -> int:
    g = {k: getattr(a, k) for k in ("kd", "kt", "gamma_d", "gamma_t") if getattr(a, k) is not None}
    with conn.client() as c:
        if g:
            return _reply(o, c.set_gains(**g))
        st = c.status()
    shown = {k: st.get(k) for k in ("controller", "kd", "kt", "gamma_d", "gamma_t", "adapting", "law", "load_est_g")}
    o.emit(shown, present.table(list(shown.items())))
    return EXIT_OK


def cmd_config(a, conn: Connection, o: Out) -> int:
    with conn.client() as c:
        cfg = c.request("config")["config"]
    sel = cfg
    if a.key:
        for i, part in enumerate(a.key.split(".")):
            if not isinstance(sel, dict) or part not in sel:
                where = ".".join(a.key.split(".")[:i]) or "the configuration"
                keys = ", ".join(sel) if isinstance(sel, dict) else "none: it is a value"
                raise UsageProblem(f"no key {part!r} in {where} (keys: {keys})")
            sel = sel[part]
    if isinstance(sel, dict):
        o.emit(sel, present.table(present.flatten(sel, f"{a.key}." if a.key else "")))
    else:
        o.emit(sel, present.value(sel))
    return EXIT_OK


def _event_subscriber(conn: Connection, timeout: float):
    """A subscriber to ``evt`` that is known to be connected: it also subscribes to ``tel`` until the first block
    arrives (the slow-joiner check: an event published after that is not lost), then drops ``tel``."""
    import zmq  # noqa: PLC0415

    from mrairc_rt.protocol import TOPIC_EVT, TOPIC_STATS, TOPIC_TEL  # noqa: PLC0415

    sub = conn.subscriber((TOPIC_TEL, TOPIC_EVT, TOPIC_STATS))  # stats (about 1/s): the daemon is still there
    try:
        sub.wait_connected(timeout=timeout)
        sub.sock.setsockopt(zmq.UNSUBSCRIBE, TOPIC_TEL)
    except TimeoutError as e:
        sub.close()
        raise NoTelemetry(f"{e}: the daemon answers on {conn.command_endpoint} but nothing arrives from "
                          f"{conn.telemetry_endpoint}; check --telemetry-endpoint") from None
    except BaseException:
        sub.close()
        raise
    return sub


def cmd_scan(a, conn: Connection, o: Out) -> int:
    params = {k: getattr(a, k) for k in ("freq_hz", "amplitude_um", "offset_um", "periods", "hold_s", "ramp_um_s")}
    with conn.client() as c:
        if a.no_wait:
            return _reply(o, c.start_scan(**params), None)
        c.status()  # reachable at all? (exit 4 before any subscription)
        with _event_subscriber(conn, max(a.timeout, 2.0)) as sub:
            r = c.start_scan(**params)
            sid, dur = int(r["scan_id"]), float(r["duration_s"])
            if not o.json:
                p = r.get("params") or {}
                o.emit(r, f"scan #{sid} started: {present.num(p.get('freq_hz'))} Hz, "
                          f"{present.num(p.get('amplitude_um'))} um p-p at {present.num(p.get('offset_um'))} um, "
                          f"{present.num(p.get('periods'))} periods, {present.num(dur, 4)} s; waiting for its event")
            limit = a.timeout + 2.0 * dur + 10.0
            t_end = time.monotonic() + limit
            ev = None
            while ev is None and time.monotonic() < t_end:
                got = sub.recv(min(0.5, max(0.0, t_end - time.monotonic())))
                if got and got[0] == "evt" and got[1].get("scan_id") == sid and \
                        got[1].get("event") in ("scan_finished", "scan_aborted"):
                    ev = got[1]
        if ev is None:  # the event lost (PUB drops for a slow subscriber)? the daemon still knows the outcome
            last = c.status().get("last_scan") or {}
            if last.get("scan_id") != sid:
                raise DaemonTimeout(f"no scan_finished event for scan #{sid} within {limit:g} s", "start_scan")
            ev = dict(last, event="scan_finished" if last.get("state") == "finished" else "scan_aborted",
                      from_status=True)
    finished = ev.get("event") == "scan_finished"
    text = present.describe_event(ev) if not ev.get("from_status") else f"scan {present.scan_result(ev)}"
    o.emit({"reply": r, "event": ev, "finished": finished}, text)
    return EXIT_OK if finished else EXIT_FAILED


def cmd_events(a, conn: Connection, o: Out) -> int:
    with conn.client() as c:
        c.status()  # an unreachable daemon is exit 4, not an endless silent tail
    n, daemon_exited = 0, False
    t_end = None if a.seconds is None else time.monotonic() + a.seconds
    with _event_subscriber(conn, max(a.timeout, 2.0)) as sub:
        if not o.json:
            o.note(f"# events from {conn.telemetry_endpoint}"
                   + (f", {a.count} at most" if a.count else "") + (f", for {a.seconds:g} s" if a.seconds else "")
                   + " (Ctrl-C to stop)")
        last_heard = time.monotonic()
        try:
            while (a.count is None or n < a.count) and (t_end is None or time.monotonic() < t_end):
                wait = 0.5 if t_end is None else min(0.5, max(0.0, t_end - time.monotonic()))
                got = sub.recv(wait)
                if got:
                    last_heard = time.monotonic()
                elif time.monotonic() - last_heard > a.idle_s:
                    raise DaemonTimeout(f"nothing from {conn.telemetry_endpoint} for {a.idle_s:g} s (not even its "
                                        "stats, sent about once a second): the daemon has gone", "events")
                if not got or got[0] != "evt":
                    continue
                ev, now = got[1], time.time()
                n += 1
                o.line(dict(ev, received_unix_s=now), f"{present.clock(now)}  {present.describe_event(ev)}")
                if ev.get("event") == "exit":
                    o.note("# the daemon has exited")
                    daemon_exited = True
                    break
        except KeyboardInterrupt:
            return EXIT_OK
    if a.count is not None and n < a.count and not daemon_exited:
        o.note(f"{PROG} events: {n} of {a.count} events within {a.seconds:g} s")
        return EXIT_FAILED
    return EXIT_OK


def cmd_request(cmd: str, *names: str, extra_timeout_s: float = 0.0):
    """A subcommand that sends ``cmd`` with the values ``names`` through ``Client.request`` (commands without a
    method of their own); ``extra_timeout_s``: how much longer than --timeout its reply may take."""
    def run(a, conn: Connection, o: Out) -> int:
        with conn.client() as c:
            r = c.request(cmd, timeout=conn.timeout + extra_timeout_s, **{n: getattr(a, n) for n in names})
        return _reply(o, r)
    return run


# ---- the parser ---------------------------------------------------------------------------------------------------
def _common(p: argparse.ArgumentParser, suppress: bool) -> None:
    add_connection_arguments(p, suppress=suppress)
    p.add_argument("--json", action="store_true", default=argparse.SUPPRESS if suppress else False,
                   help="print the daemon's reply as JSON (events: one object per line)")


def _scan_args(p):
    p.add_argument("--freq-hz", type=_positive("--freq-hz"), help="raster frequency (default: the daemon's)")
    p.add_argument("--amplitude-um", type=_nonneg("--amplitude-um"), help="peak-to-peak (default: the daemon's)")
    p.add_argument("--offset-um", type=_number("--offset-um"), help="scan centre (default: the daemon's)")
    p.add_argument("--periods", type=_positive("--periods"), help="raster periods (default: the daemon's)")
    p.add_argument("--hold-s", type=_nonneg("--hold-s"), help="hold at the offset first (default: the daemon's)")
    p.add_argument("--ramp-um-s", type=_positive("--ramp-um-s"), help="approach ramp rate (default: the daemon's)")
    p.add_argument("--no-wait", action="store_true", help="return with the daemon's reply, not the scan's result")


def _status_args(p):
    p.add_argument("--fresh", action="store_true", help="timing percentiles recomputed for this reply")
    p.add_argument("--stall-log", action="store_true", help="also the stall episodes since reset-stats")


def _setpoint_args(p):
    p.add_argument("y_um", type=_number("Y_UM"), metavar="Y_UM", help="target position, um")
    p.add_argument("--ramp-um-s", type=_positive("--ramp-um-s"), help="peak velocity (default: the daemon's)")


def _gains_args(p):
    for name, h in (("kd", "damping gain, > 0"), ("kt", "tracking gain, > 0"), ("gamma-d", "MRAIRC adaptation gain"),
                    ("gamma-t", "MRAIRC adaptation gain")):
        p.add_argument(f"--{name}", type=_number(f"--{name}"), help=h)


def _events_args(p):
    p.add_argument("--count", type=_integer("--count"), help="stop after N events")
    p.add_argument("--seconds", type=_positive("--seconds"), help="stop after S seconds")
    p.add_argument("--idle-s", type=_positive("--idle-s"), default=10.0, metavar="S",
                   help="end with exit 4 when nothing at all (not even stats) arrives for S seconds")


#: what argparse takes for a negative number rather than an option (its own pattern knows no exponent before 3.13)
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

#: (name, help, add its arguments, run)
SUBCOMMANDS = (
    ("status", "the daemon's state: mode, controller, gains, load, scan, timing", _status_args, cmd_status),
    ("scan", "start a raster scan and wait for its result (MAX/RMS)", _scan_args, cmd_scan),
    ("setpoint", "move smoothly to a position", _setpoint_args, cmd_simple("set_setpoint", "y_um", "ramp_um_s")),
    ("load", "set the emulated stage's load (drivers with settable_load)",
     lambda p: p.add_argument("load_g", type=_nonneg("LOAD_G"), metavar="LOAD_G", help="g"),
     cmd_simple("set_load", "load_g")),
    ("gains", "show the gains, or set kd/kt (active controller) and gamma_d/gamma_t", _gains_args, cmd_gains),
    ("adapt", "MRAIRC adaptation: run, freeze, or reset to the initial gains",
     lambda p: p.add_argument("mode", choices=("run", "freeze", "reset")), cmd_simple("adapt", "mode")),
    ("controller", "switch the controller (bumpless)",
     lambda p: p.add_argument("controller", choices=("irc", "mrairc")), cmd_simple("set_controller", "controller")),
    ("stop", "abort a scan or move where it is", None, cmd_simple("stop")),
    ("reset-fault", "leave the fault state (the measurement must be back in range)", None, cmd_simple("reset_fault")),
    ("reset-stats", "zero the timing histograms and counters", None, cmd_simple("reset_stats")),
    ("shutdown", "ramp to safe and stop the daemon", None, cmd_simple("shutdown")),
    ("identify", "identify the stage where it is (the live Step 1; waits for the fit, about 10 s)",
     lambda p: p.add_argument("--load-g", type=_nonneg("--load-g"), help="the load it carries (default: the "
                              "daemon's knowledge of it)"), cmd_request("identify", "load_g", extra_timeout_s=120.0)),
    ("lease", "with authentication: take or renew the control lease", None, cmd_request("lease")),
    ("release", "with authentication: give the control lease back", None, cmd_request("release")),
    ("config", "the daemon's validated configuration, or one dotted key of it",
     lambda p: p.add_argument("key", nargs="?", help="e.g. loop.rate_hz or hal"), cmd_config),
    ("events", "live tail of the daemon's events until Ctrl-C, --count or --seconds", _events_args, cmd_events),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = RawDefaultsHelpFormatter
    p.description = __doc__
    _common(p, suppress=False)
    sub = p.add_subparsers(dest="ctl_cmd", required=True, metavar="SUBCOMMAND")
    for name, help_, add, run in SUBCOMMANDS:
        sp = sub.add_parser(name, help=help_, description=help_, formatter_class=RawDefaultsHelpFormatter,
                            epilog=__doc__[__doc__.index("Exit status:"):])
        sp._negative_number_matcher = _NEGATIVE_NUMBER  # `--gamma-t -1.2e9`: a value, not an option
        if add is not None:
            add(sp)
        _common(sp, suppress=True)
        sp.set_defaults(ctl_fn=run)


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog)
    add_arguments(p)
    return p


def run(a: argparse.Namespace, conn: Connection, out=None, err=None) -> int:
    """Run the parsed subcommand against ``conn``; the exit status (never raises for the daemon's answers)."""
    o = Out(out, err, bool(a.json))
    try:
        return a.ctl_fn(a, conn, o)
    except (DaemonError, TimeoutError, ValueError, FileNotFoundError, KeyboardInterrupt) as e:
        code = exit_code(e)
        what = {EXIT_REFUSED: "refused by the daemon", EXIT_UNREACHABLE: "unreachable",
                EXIT_USAGE: "error", EXIT_INTERRUPTED: "interrupted"}[code]
        msg = str(e) or type(e).__name__
        if code == EXIT_UNREACHABLE and isinstance(e, DaemonTimeout):
            msg += " (is the daemon running there? --command-endpoint, --config)"
        o.note(f"{PROG} {a.ctl_cmd}: {what}: {msg}")
        if o.json and code in (EXIT_REFUSED, EXIT_UNREACHABLE):
            reply = getattr(e, "reply", None) or {"ok": False, "cmd": getattr(e, "cmd", None), "error": str(e)}
            o.emit(dict(reply, exit=code), "")
        return code


def main(args: argparse.Namespace) -> int:
    """``mrairc-rt ctl`` (mrairc_rt.cli)."""
    try:
        conn = connection_from_args(args)
    except (ValueError, FileNotFoundError) as e:  # EndpointError, UsageError, a config that does not load
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    return run(args, conn)


def console(argv: list[str] | None = None) -> int:
    """The ``mrairc-ctl`` console script."""
    a = build_parser("mrairc-ctl").parse_args(argv)
    return main(a)


if __name__ == "__main__":
    sys.exit(console())
