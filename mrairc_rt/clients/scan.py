"""Run one raster scan on the running daemon and print its tracking error (Eqs. 21-22).

    mrairc-scan --freq-hz 10 --amplitude-um 2 --periods 5 [--offset-um 10] [--controller mrairc]
                [--load-g 1000] [--json] [--command-endpoint URL] [--telemetry-endpoint URL] [--timeout S]
                [--client-key FILE --server-key FILE]

(``scripts/scan.py`` in a checkout is the same program.)

Sets the controller and the (SIL) load first when given, starts the scan, collects the scan's telemetry
and computes MAX and RMS with mrairc_rt.control.metrics from what it received (the daemon's own figures, from
its scan_finished event, are printed alongside). --json prints one object:
{"max_um", "rms_um", "samples", "gaps", "controller", "load_g", ..., "daemon": {...}}.
--timeout bounds every command and the wait for the daemon's first reply: a daemon that does not answer is
reported after that long ("no reply from URL within 1 s"), exit status 2.
--client-key/--server-key: CURVE keys for a daemon with authentication (an operator key; the control lease
it takes is given back at the end, docs/protocol.md).
Exit status: 0 done, 1 scan aborted / incomplete, 2 daemon error, timeout or bad arguments, 130 interrupted
(Ctrl-C stops the scan on the daemon).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from mrairc_rt.argtypes import RawDefaultsHelpFormatter, _nonneg, _positive
from mrairc_rt.clients.client import (Client, DaemonError,
                                      DaemonTimeout, TelemetrySubscriber, run_scan)
from mrairc_rt.clients.connection import add_connection_arguments, parse_connected_args
from mrairc_rt.clients.keys import release_quietly


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mrairc-scan", description=__doc__, formatter_class=RawDefaultsHelpFormatter)
    p.add_argument("--freq-hz", type=_positive("--freq-hz"), default=10.0, help="raster frequency")
    p.add_argument("--amplitude-um", type=_nonneg("--amplitude-um"), default=2.0, help="peak-to-peak")
    p.add_argument("--periods", type=_positive("--periods"), default=5.0, help="raster periods")
    p.add_argument("--offset-um", type=_nonneg("--offset-um"), default=None,
                   help="scan centre (default: the daemon's)")
    p.add_argument("--hold-s", type=_nonneg("--hold-s"), default=None,
                   help="hold before the raster (default: the daemon's)")
    p.add_argument("--controller", choices=("irc", "mrairc"), default=None,
                   help="switch to this controller first (default: leave the daemon's)")
    p.add_argument("--load-g", type=_nonneg("--load-g"), default=None, help="set the SIL stage's load first")
    p.add_argument("--adapt-reset", action="store_true", help="reset the MRAIRC gains to their initial values first")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_connection_arguments(p, timeout=5.0)  # endpoints (or --config), --timeout, --client-key/--server-key
    return p


def parse_args(argv=None) -> argparse.Namespace:
    p = build_parser()
    a = parse_connected_args(p, argv)
    return a


def _finite(x):
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def main(argv=None) -> int:
    a = parse_args(argv)
    with Client(a.command_endpoint, a.timeout, curve=a.curve) as c, \
            TelemetrySubscriber(a.telemetry_endpoint, curve=a.curve) as sub:
        try:
            c.wait_ready(timeout=a.timeout)
            if a.controller:
                c.set_controller(a.controller)
            if a.load_g is not None:
                c.set_load(a.load_g)
            if a.adapt_reset:
                c.adapt("reset")
            rec = run_scan(c, sub, freq_hz=a.freq_hz, amplitude_um=a.amplitude_um, periods=a.periods,
                           offset_um=a.offset_um, hold_s=a.hold_s)
            release_quietly(c)
        except DaemonTimeout as e:
            hint = ("; is a daemon running there? (`mrairc-rt daemon`, or pass --command-endpoint)"
                    if e.cmd == "status" else "")
            print(f"scan: {e}{hint}", file=sys.stderr)
            return 2
        except (DaemonError, TimeoutError) as e:
            print(f"scan: {e}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:  # Ctrl-C: the scan is stopped on the daemon (where it is), no traceback
            try:
                c.stop()
                note = "the scan was stopped"
            except DaemonError:
                note = "the daemon did not confirm the stop"
            print(f"scan: interrupted; {note}", file=sys.stderr)
            return 130
    ev = rec.event or {}
    out = {"scan_id": rec.scan_id, "params": rec.params, "samples": rec.samples, "gaps": rec.gaps,
           "missing": rec.missing, "controller": ev.get("controller_end", a.controller),
           "load_g": ev.get("load_g", a.load_g), "finished": rec.finished}
    try:
        m = rec.metrics()
        out.update(max_um=m.max_um, rms_um=m.rms_um, k_star=m.k_star)
    except (ValueError, KeyError) as e:
        out.update(max_um=None, rms_um=None, metrics_error=str(e))
    dm = ev.get("metrics")
    out["daemon"] = {"max_um": dm.get("max_um"), "rms_um": dm.get("rms_um"), "k_star": dm.get("k_star"),
                     "kd_end": ev.get("kd_end"), "kt_end": ev.get("kt_end")} if dm else None
    if a.json:
        print(json.dumps(out))
    else:
        p = rec.params
        print(f"scan {rec.scan_id}: {p['freq_hz']:g} Hz, {p['amplitude_um']:g} um p-p about {p['offset_um']:g} um, "
              f"{p['periods']:g} periods; controller {out['controller']}, load {out['load_g']} g")
        print(f"received {rec.samples} samples, {rec.gaps} gaps ({rec.missing} samples missing)")
        if out.get("rms_um") is not None:
            print(f"MAX = {out['max_um']:.5f} um   RMS = {out['rms_um']:.5f} um   (Eqs. 21-22, last 2 periods, "
                  f"k* = {out['k_star']})")
        else:
            print(f"metrics unavailable: {out.get('metrics_error')}")
        if dm:
            print(f"daemon: MAX = {dm['max_um']:.5f} um   RMS = {dm['rms_um']:.5f} um   "
                  f"(kd {ev.get('kd_end'):.6g}, kt {ev.get('kt_end'):.6g} at the end)")
        if not rec.finished:
            print(f"scan did not finish: {ev.get('reason', 'no scan_finished event')}", file=sys.stderr)
    return 0 if rec.finished and _finite(out.get("rms_um")) is not None else 1


if __name__ == "__main__":
    sys.exit(main())
