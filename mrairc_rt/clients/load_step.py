"""Step the (SIL) stage's load in the middle of a raster scan on the running daemon, for IRC and for MRAIRC,
and plot y, the tracking error, kd and kt against time.

    mrairc-load-step [--freq-hz 10] [--amplitude-um 2] [--offset-um 10] [--periods 20]
                     [--from-g 0] [--to-g 1000] [--step-at-s 0.6] [--back-at-s S] [--settle-s 0.1]
                     [--controllers irc,mrairc] [--out load_step.png] [--json]
                     [--hold-s S] [--adapt-reset] [--no-plot] [--no-restore]
                     [--command-endpoint URL] [--telemetry-endpoint URL] [--timeout S]
                     [--client-key FILE --server-key FILE]

(``scripts/load_step.py`` in a checkout is the same program.) The figure goes to ``load_step.png`` in the
current directory unless --out says otherwise. docs/figures/load_step.png was made with the defaults,
--adapt-reset (MRAIRC starts from its initial gains whatever the daemon did before) and
--out docs/figures/load_step.png against a freshly started `mrairc-rt daemon`.

For each controller in turn: ``set_load(from)``, ``set_controller``, ``start_scan``, then, while the scan's
telemetry comes in, ``set_load(to)`` as soon as a received sample is at scan time ``--step-at-s`` (and
``set_load(from)`` again at ``--back-at-s`` when given). Scan time is counted in samples (``seq * ts``, the
plant's time in SIL lockstep; the wall clock is never used): 0 is the first sample of the scan's hold, i.e.
after the approach ramp, so the raster starts at ``hold_s``. Telemetry arrives in blocks (100 samples =
10 ms by default), so the load changes up to about one block after the requested time; the script brackets
the change between the last sample it had seen when it sent ``set_load`` and the daemon's sequence number
right after the reply (``steps`` in the JSON), and the figure marks the bracket.

Tracking error (Eqs. 21-22, ``mrairc_rt.control.metrics.scan_metrics``) is computed from the received samples over
each interval separately: "before" = the raster samples before the first step, "after" = from ``--settle-s``
after the step to the step back (or the end of the scan). ``kd_before``/``kt_before`` are the gains at the
last sample before the step, ``kd_after``/``kt_after`` at the last sample of the "after" interval. The error
panel is delay-compensated with each controller's k* from its "before" interval.

The daemon's load and controller are put back as they were when the script ends (``--no-restore``: don't).
--client-key/--server-key: CURVE keys for a daemon with authentication (an operator key; the control lease
it takes is given back at the end, docs/protocol.md).
--json prints one object: {"params", "steps_requested", "out", "controllers": {name: {"rms_before_um",
"max_before_um", "rms_after_um", "max_after_um", "kd_before", "kd_after", "kt_before", "kt_after", "samples",
"gaps", "missing", "steps", "k_star_before", "k_star_after", "finished", ...}}}.
Exit status: 0 done, 1 a scan aborted / incomplete, 2 daemon unreachable, command refused (e.g. set_load
on a driver without a settable load) or bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from mrairc_rt import protocol as proto
from mrairc_rt.argtypes import RawDefaultsHelpFormatter, _nonneg, _positive
from mrairc_rt.clients.client import (Client, DaemonError,
                                      DaemonTimeout, TelemetrySubscriber)
from mrairc_rt.clients.connection import add_connection_arguments, parse_connected_args
from mrairc_rt.clients.keys import release_quietly
from mrairc_rt.control.metrics import scan_metrics

DEFAULT_OUT = "load_step.png"
CONTROLLERS = ("irc", "mrairc")
COLORS = {"irc": "tab:blue", "mrairc": "tab:red"}  # as in mrairc_rt/plots.py
LABELS = {"irc": "IRC", "mrairc": "MRAIRC"}


class LoadStepError(RuntimeError):
    """Something the user has to fix (message for stderr); exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mrairc-load-step", description=__doc__, formatter_class=RawDefaultsHelpFormatter)
    p.add_argument("--freq-hz", type=_positive("--freq-hz"), default=10.0, help="raster frequency")
    p.add_argument("--amplitude-um", type=_nonneg("--amplitude-um"), default=2.0, help="peak-to-peak")
    p.add_argument("--offset-um", type=_nonneg("--offset-um"), default=10.0, help="scan centre")
    p.add_argument("--periods", type=_positive("--periods"), default=20.0,
                   help="raster periods (long enough for the steps)")
    p.add_argument("--hold-s", type=_nonneg("--hold-s"), default=None,
                   help="hold before the raster (default: the daemon's)")
    p.add_argument("--from-g", type=_nonneg("--from-g"), default=0.0, help="load before the step, g")
    p.add_argument("--to-g", type=_nonneg("--to-g"), default=1000.0, help="load after the step, g")
    p.add_argument("--step-at-s", type=_positive("--step-at-s"), default=0.6,
                   help="scan time of the step (0 = start of the hold)")
    p.add_argument("--back-at-s", type=_positive("--back-at-s"), default=None,
                   help="scan time of the step back to --from-g (default: no step back)")
    p.add_argument("--settle-s", type=_nonneg("--settle-s"), default=0.1,
                   help="left out of the 'after' metrics after each step, s")
    p.add_argument("--controllers", default="irc,mrairc", help="comma-separated, run in this order")
    p.add_argument("--adapt-reset", action="store_true",
                   help="reset the MRAIRC gains to their initial values before its run")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="PNG",
                   help="figure to write (relative to the current directory)")
    p.add_argument("--no-plot", action="store_true", help="don't write the PNG")
    p.add_argument("--no-restore", action="store_true", help="leave the daemon's load and controller as the "
                   "last run left them")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_connection_arguments(p, timeout=5.0)  # endpoints (or --config), --timeout, --client-key/--server-key
    return p


def parse_args(argv=None) -> argparse.Namespace:
    p = build_parser()
    a = parse_connected_args(p, argv)
    a.controllers = [c.strip() for c in a.controllers.split(",") if c.strip()]
    bad = [c for c in a.controllers if c not in CONTROLLERS]
    if not a.controllers or bad or len(set(a.controllers)) != len(a.controllers):
        p.error(f"--controllers: a comma-separated list of distinct names from {', '.join(CONTROLLERS)}, "
                f"got {','.join(a.controllers) or 'nothing'!r}")
    if not a.no_plot:
        import importlib.util  # noqa: PLC0415

        if importlib.util.find_spec("matplotlib") is None:
            p.error("the figure needs matplotlib, an optional dependency: pip install 'mrairc-rt[plots]' "
                    "(or pass --no-plot)")
    if a.back_at_s is not None and not a.back_at_s > a.step_at_s + a.settle_s:
        p.error(f"--back-at-s must be later than --step-at-s + --settle-s ({a.step_at_s + a.settle_s:g} s)")
    return a


def _f(x):
    return float(x) if x is not None and math.isfinite(float(x)) else None


# ---- one run ----------------------------------------------------------------------------------------------------
def _set_load(c: Client, load_g: float, hal: dict) -> dict:
    try:
        return c.set_load(load_g)
    except DaemonTimeout:
        raise
    except DaemonError as e:
        hint = "" if "settable_load" in hal.get("capabilities", ()) else (
            f"\na load step needs a driver with a settable load (the SIL stage, an emulated board); this daemon "
            f"runs driver {hal.get('driver', '?')!r}")
        raise LoadStepError(f"the daemon refused set_load(load_g={load_g:g}): {e}{hint}") from e


def run_one(c: Client, sub: TelemetrySubscriber, ctrl: str, a: argparse.Namespace, hal: dict) -> dict:
    """One scan with the load step(s) for controller ``ctrl``: the scan's samples and what was sent when."""
    _set_load(c, a.from_g, hal)
    c.set_controller(ctrl)
    if a.adapt_reset and ctrl == "mrairc":
        c.adapt("reset")
    try:
        sub.wait_connected()
    except TimeoutError as e:
        raise LoadStepError(f"{e}: the daemon answers on {a.command_endpoint} but publishes no telemetry on "
                            f"{a.telemetry_endpoint}; check --telemetry-endpoint") from e
    gaps0, missing0 = sub.gaps, sub.missing
    reply = c.start_scan(freq_hz=a.freq_hz, amplitude_um=a.amplitude_um, offset_um=a.offset_um,
                         periods=a.periods, hold_s=a.hold_s)
    sid, n_ramp = int(reply["scan_id"]), int(reply["n_ramp"])
    params = reply.get("params", {})
    ts = float(reply["duration_s"]) / max(1, int(reply["samples"]))
    scan_s = (int(reply["n_hold"]) + int(reply["n_scan"])) * ts  # hold + raster, in scan time
    pending = [(a.step_at_s, a.to_g)] + ([(a.back_at_s, a.from_g)] if a.back_at_s is not None else [])
    if pending[-1][0] >= scan_s:
        c.stop()
        raise LoadStepError(f"the scan lasts {scan_s:g} s (hold {params.get('hold_s')} s + {a.periods:g} periods "
                            f"at {a.freq_hz:g} Hz) but a step is asked at {pending[-1][0]:g} s: "
                            f"use more --periods or an earlier step")
    parts: dict[str, list] = {k: [] for k in ("seq",) + proto.COLUMNS}
    seq_hold = None  # first sample of the hold: scan time 0
    last_seq = None
    steps: list[dict] = []
    event = None
    t_end = time.monotonic() + 10.0 + 5.0 * float(reply["duration_s"])
    try:
        while time.monotonic() < t_end:
            r = sub.recv(0.5)
            if r is None:
                continue
            topic, msg = r
            if topic == "evt" and msg.get("scan_id") == sid and msg.get("event") in ("scan_finished", "scan_aborted"):
                event = msg
                break
            if topic != "tel":
                continue
            ts = float(msg["ts_s"])
            idx = np.nonzero(np.asarray(msg["scan"]) == sid)[0]
            if not len(idx):
                continue
            parts["seq"].append(msg["seq0"] + idx)
            for k in proto.COLUMNS:
                parts[k].append(np.asarray(msg[k])[idx])
            if seq_hold is None:
                seq_hold = int(msg["seq0"] + idx[0]) + n_ramp
            last_seq = int(msg["seq0"] + idx[-1])
            while pending and (last_seq - seq_hold) * ts >= pending[0][0]:
                at_s, load = pending.pop(0)
                _set_load(c, load, hal)
                st = c.status()  # seq = next sample the daemon will produce: the new load is in effect by then
                steps.append({"at_s": at_s, "load_g": load, "sent_after_seq": last_seq, "applied_by_seq": int(st["seq"]),
                              "sent_after_s": (last_seq - seq_hold) * ts,
                              "applied_by_s": (int(st["seq"]) - seq_hold) * ts, "load_g_status": st.get("load_g")})
    except BaseException:  # a refused step, Ctrl-C, ...: don't leave the scan running
        try:
            c.stop()
        except DaemonError:
            pass
        raise
    cols = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in parts.items()}
    return {"controller": ctrl, "scan_id": sid, "reply": reply, "params": params, "event": event, "cols": cols,
            "ts_s": ts, "seq_hold": seq_hold, "steps": steps, "pending": pending,
            "gaps": sub.gaps - gaps0, "missing": sub.missing - missing0}


# ---- analysis ---------------------------------------------------------------------------------------------------
def _interval_metrics(run: dict, lo_seq: int, hi_seq: int, freq_hz: float):
    """Eqs. 21-22 over the raster samples with lo_seq <= seq < hi_seq; the hold/raster samples before them are
    the delay search's history."""
    c = run["cols"]
    seq, seg = c["seq"], c["seg"]
    m = (seg == proto.SEG_SCAN_HOLD) | (seg == proto.SEG_RASTER)
    hist = m & (seq < hi_seq)
    win = hist & (seg == proto.SEG_RASTER) & (seq >= lo_seq)
    n_win = int(np.count_nonzero(win))
    if n_win < 2:
        return None
    ts = run["ts_s"]
    return scan_metrics(c["y_d"][hist], c["y"][hist], ts, freq_hz, periods=n_win * ts * freq_hz)


def _gain_at(run: dict, key: str, seq_max: int):
    c = run["cols"]
    i = np.nonzero(c["seq"] <= seq_max)[0]
    return float(c[key][i[-1]]) if len(i) else None


def analyse(run: dict, a: argparse.Namespace) -> dict:
    c, ts = run["cols"], run["ts_s"]
    ev = run["event"] or {}
    seq = c["seq"]
    out = {"controller": run["controller"], "scan_id": run["scan_id"], "samples": int(len(seq)),
           "samples_expected": int(run["reply"]["samples"]), "gaps": int(run["gaps"]),
           "missing": int(run["missing"]), "finished": ev.get("event") == "scan_finished",
           "load_g_end": ev.get("load_g"), "steps": [{k: v for k, v in s.items()} for s in run["steps"]]}
    if len(seq):
        contiguous = bool(np.all(np.diff(seq) == 1))
        out["contiguous"] = contiguous
    if not run["steps"]:
        out["error"] = ev.get("reason", "the scan ended before the step was sent")
        return out
    s1 = run["steps"][0]
    end_seq = run["steps"][1]["sent_after_seq"] + 1 if len(run["steps"]) > 1 else (int(seq[-1]) + 1)
    settle = int(round(a.settle_s / ts))
    mb = _interval_metrics(run, 0, s1["sent_after_seq"] + 1, a.freq_hz)
    ma = _interval_metrics(run, s1["applied_by_seq"] + settle, end_seq, a.freq_hz)
    out.update(rms_before_um=mb and mb.rms_um, max_before_um=mb and mb.max_um, k_star_before=mb and mb.k_star,
               rms_after_um=ma and ma.rms_um, max_after_um=ma and ma.max_um, k_star_after=ma and ma.k_star,
               kd_before=_gain_at(run, "kd", s1["sent_after_seq"]), kt_before=_gain_at(run, "kt", s1["sent_after_seq"]),
               kd_after=_gain_at(run, "kd", end_seq - 1), kt_after=_gain_at(run, "kt", end_seq - 1),
               after_window_s=[(s1["applied_by_seq"] + settle - run["seq_hold"]) * ts,
                               (end_seq - run["seq_hold"]) * ts])
    if len(run["steps"]) > 1:
        s2 = run["steps"][1]
        mback = _interval_metrics(run, s2["applied_by_seq"] + settle, int(seq[-1]) + 1, a.freq_hz)
        out.update(rms_back_um=mback and mback.rms_um, max_back_um=mback and mback.max_um,
                   k_star_back=mback and mback.k_star,
                   kd_back=_gain_at(run, "kd", int(seq[-1])), kt_back=_gain_at(run, "kt", int(seq[-1])))
    dm = ev.get("metrics")
    out["daemon"] = {"max_um": dm.get("max_um"), "rms_um": dm.get("rms_um"), "kd_end": ev.get("kd_end"),
                     "kt_end": ev.get("kt_end"), "load_g_start": ev.get("load_g_start"),
                     "load_g": ev.get("load_g")} if dm else None
    return out


# ---- figure -----------------------------------------------------------------------------------------------------
def plot(runs: list[dict], results: dict, a: argparse.Namespace, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415

    fig = Figure(figsize=(10.0, 9.0), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(4, 1, sharex=True, gridspec_kw={"height_ratios": [1.3, 1.2, 1.0, 1.0]})
    ref_drawn = False
    for run in runs:
        name, c, ts = run["controller"], run["cols"], run["ts_s"]
        if not len(c["seq"]):
            continue
        t = (c["seq"] - run["seq_hold"]) * ts
        keep = t >= 0  # the approach ramp (if any) is not plotted
        col, lab = COLORS[name], LABELS[name]
        res = results[name]
        if not ref_drawn:
            axs[0].plot(t[keep], c["y_d"][keep], color="black", lw=1.0, ls="--", label="$y_d$ (reference)",
                        zorder=3)
            ref_drawn = True
        axs[0].plot(t[keep], c["y"][keep], color=col, lw=1.0, label=f"$y$, {lab}")
        # delay-compensated error, each interval with its own k* (the lag changes with the load)
        ks = [int(res.get(key) or 0) for key in ("k_star_before", "k_star_after", "k_star_back")
              if key in res][:len(run["steps"]) + 1] or [0]
        bounds = [s["applied_by_seq"] for s in run["steps"]][:len(ks) - 1]
        piece = np.searchsorted(np.asarray(bounds, dtype=np.int64), c["seq"], side="right")
        j = np.arange(len(t)) - np.asarray(ks)[piece]
        e = np.where(j >= 0, c["y_d"][np.maximum(j, 0)] - c["y"], np.nan)
        axs[1].plot(t[keep], 1e3 * e[keep], color=col, lw=0.8,
                    label=f"{lab} ($k^*$ = {' → '.join(str(k) for k in ks)} samples)")
        axs[2].plot(t[keep], c["kd"][keep], color=col, lw=1.2, label=lab)
        axs[3].plot(t[keep], c["kt"][keep], color=col, lw=1.2, label=lab)
        for s in run["steps"]:
            for ax in axs:
                ax.axvspan(s["sent_after_s"], s["applied_by_s"], color=col, alpha=0.25, lw=0)
    # the steps and the settling windows left out of the metrics
    hold = runs[0]["params"].get("hold_s")
    steps = [(a.step_at_s, a.from_g, a.to_g)] + ([(a.back_at_s, a.to_g, a.from_g)] if a.back_at_s is not None
                                                 else [])
    for i, (at, g0, g1) in enumerate(steps):
        for ax in axs:
            ax.axvline(at, color="0.2", lw=1.0, ls=":", zorder=4)
            ax.axvspan(at, at + a.settle_s, color="0.85", alpha=0.5, lw=0, zorder=0)
        axs[0].annotate(f"load {g0:g} g → {g1:g} g", xy=(at, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(0, 3), textcoords="offset points", fontsize=8.5, color="0.15", ha="center",
                        va="bottom")
    if hold:
        for ax in axs:
            ax.axvline(hold, color="0.6", lw=0.8, ls="-.", zorder=1)
        axs[3].annotate("raster starts", xy=(hold, 0.0), xycoords=("data", "axes fraction"), xytext=(4, 4),
                        textcoords="offset points", fontsize=8, color="0.4")
    axs[0].set_ylabel("position (µm)")
    axs[1].set_ylabel(r"$y_d(t - k^* t_s) - y(t)$ (nm)")
    axs[2].set_ylabel("damping gain $k_d$\n(V µm$^{-1}$ s$^{-1}$)")
    axs[3].set_ylabel("tracking gain $k_t$ (s$^{-1}$)")
    axs[3].set_xlabel("scan time (s), counted in samples from the start of the hold\n"
                      "dotted: load step asked;  coloured band: the load changed within it;  "
                      "grey: settling window, left out of the metrics", fontsize=9)
    for i, ax in enumerate(axs):
        ax.grid(True, alpha=0.3)
        if i < 2:  # dense traces: make room for the legend above them
            lo, hi = ax.get_ylim()
            ax.set_ylim(lo, hi + 0.3 * (hi - lo))
            ax.legend(loc="upper right", fontsize=8, ncol=3, framealpha=0.9)
        else:
            ax.legend(loc="best", fontsize=8, ncol=2, framealpha=0.9)
    axs[1].axhline(0.0, color="0.5", lw=0.6)
    parts = []
    for name in results:
        r = results[name]
        rms = [r.get(k) for k in ("rms_before_um", "rms_after_um", "rms_back_um") if k in r]
        if rms and all(x is not None for x in rms):
            parts.append(f"{LABELS[name]}: RMS " + " → ".join(f"{1e3 * x:.1f}" for x in rms) + " nm")
    back = f", back at {a.back_at_s:g} s" if a.back_at_s is not None else ""
    fig.suptitle(f"Load step {a.from_g:g} g → {a.to_g:g} g at {a.step_at_s:g} s{back} during a {a.freq_hz:g} Hz, "
                 f"{a.amplitude_um:g} µm p-p raster about {a.offset_um:g} µm (mrairc-rt daemon, SIL stage)\n"
                 + "; ".join(parts) + f"   (Eq. 22 before → after the step; 'after' from {a.settle_s:g} s "
                 "past it)",
                 fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(str(path))


# ---- main -------------------------------------------------------------------------------------------------------
def _fmt(x, scale=1.0, spec=".2f"):
    return "—" if x is None else format(scale * x, spec)


def print_table(results: dict, a: argparse.Namespace) -> None:
    print(f"load step {a.from_g:g} g -> {a.to_g:g} g at {a.step_at_s:g} s"
          + (f", back at {a.back_at_s:g} s" if a.back_at_s is not None else "")
          + f"; {a.freq_hz:g} Hz, {a.amplitude_um:g} um p-p about {a.offset_um:g} um, {a.periods:g} periods; "
          f"'after' from {a.settle_s:g} s past the step")
    hdr = (f"{'controller':<10} {'samples':>8} {'gaps':>5} {'RMS before':>11} {'RMS after':>10} {'MAX after':>10}"
           f" {'kd before':>10} {'kd after':>10} {'kt before':>10} {'kt after':>10}")
    back = a.back_at_s is not None
    print(hdr + (f" {'RMS back':>9} {'kd back':>8}" if back else ""))
    print(f"{'':<10} {'':>8} {'':>5} {'(nm)':>11} {'(nm)':>10} {'(nm)':>10}" + (f" {'':>43} {'(nm)':>9}" if back else ""))
    for name, r in results.items():
        print(f"{name:<10} {r['samples']:>8d} {r['gaps']:>5d} {_fmt(r.get('rms_before_um'), 1e3):>11} "
              f"{_fmt(r.get('rms_after_um'), 1e3):>10} {_fmt(r.get('max_after_um'), 1e3):>10} "
              f"{_fmt(r.get('kd_before'), spec='.1f'):>10} {_fmt(r.get('kd_after'), spec='.1f'):>10} "
              f"{_fmt(r.get('kt_before'), spec='.1f'):>10} {_fmt(r.get('kt_after'), spec='.1f'):>10}"
              + (f" {_fmt(r.get('rms_back_um'), 1e3):>9} {_fmt(r.get('kd_back'), spec='.1f'):>8}" if back else ""))
        for s in r.get("steps", []):
            print(f"{'':<10}   load {s['load_g']:g} g asked at {s['at_s']:g} s, in effect between "
                  f"{s['sent_after_s']:.4f} s and {s['applied_by_s']:.4f} s")
        if not r["finished"]:
            print(f"{'':<10}   scan did not finish: {r.get('error', 'no scan_finished event')}")


def main(argv=None) -> int:
    a = parse_args(argv)
    runs: list[dict] = []
    with Client(a.command_endpoint, a.timeout, curve=a.curve) as c, \
            TelemetrySubscriber(a.telemetry_endpoint, curve=a.curve) as sub:
        try:
            try:
                st0 = c.wait_ready(timeout=a.timeout)
            except DaemonTimeout as e:
                raise LoadStepError(f"no daemon answers on {a.command_endpoint} ({e}); start one with "
                                    f"`mrairc-rt daemon` or pass --command-endpoint") from e
            hal = st0.get("hal", {})
            try:
                for ctrl in a.controllers:
                    runs.append(run_one(c, sub, ctrl, a, hal))
            finally:
                if not a.no_restore and st0.get("state") == "run":
                    try:
                        if st0.get("load_g") is not None:
                            c.set_load(st0["load_g"])
                        c.set_controller(st0["controller"])
                    except DaemonError:
                        pass
                release_quietly(c)
        except LoadStepError as e:
            print(f"load_step: {e}", file=sys.stderr)
            return 2
        except DaemonError as e:  # includes DaemonTimeout
            print(f"load_step: {e.cmd or 'command'}: {e}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:  # Ctrl-C: the running scan was stopped (run_one), load and controller restored
            print("load_step: interrupted", file=sys.stderr)
            return 130
    results = {r["controller"]: analyse(r, a) for r in runs}
    ok = all(r["finished"] and r.get("rms_after_um") is not None for r in results.values())
    if not a.no_plot:
        plot(runs, results, a, Path(a.out))
    if a.json:
        print(json.dumps({"params": runs[0]["params"] if runs else {}, "from_g": a.from_g, "to_g": a.to_g,
                          "step_at_s": a.step_at_s, "back_at_s": a.back_at_s, "settle_s": a.settle_s,
                          "out": None if a.no_plot else str(a.out), "controllers": results}))
    else:
        print_table(results, a)
        if not a.no_plot:
            print(f"figure: {a.out}")
    if not ok:
        print("load_step: a scan did not finish or had too few samples after the step", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
