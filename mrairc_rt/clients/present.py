"""Human-readable views of the daemon's replies and events, shared by ``mrairc-rt ctl`` and ``mrairc-rt scope``:
numbers, two-column tables, a status summary, one line per event. Pure functions of the maps (no sockets)."""

from __future__ import annotations

import math
import time


def num(x, digits: int = 6) -> str:
    """A number as an operator reads it: ``-`` for nil, up to ``digits`` significant digits, ints as ints."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return f"{x:.{digits}g}"
    return str(x)


def value(x) -> str:
    """Any reply value on one line: numbers by ``num``, lists joined by commas, maps as ``k=v`` pairs."""
    if isinstance(x, dict):
        return ", ".join(f"{k}={value(v)}" for k, v in x.items()) or "-"
    if isinstance(x, (list, tuple)):
        return ", ".join(value(v) for v in x) or "-"
    return num(x)


def flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    """Nested maps as (dotted key, leaf value) rows, in the map's order; lists stay leaves."""
    rows: list[tuple[str, object]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            rows += flatten(v, key + ".")
        else:
            rows.append((key, v))
    return rows


def table(rows, sep: str = "  ") -> str:
    """Two columns, the first padded to its widest entry; values through ``value``."""
    rows = [(str(k), v if isinstance(v, str) else value(v)) for k, v in rows]
    if not rows:
        return ""
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}{sep}{v}".rstrip() for k, v in rows)


def reply_rows(reply: dict) -> list[tuple[str, object]]:
    """A command's reply as table rows: its result fields, flattened (without ``ok`` and ``cmd``)."""
    return flatten({k: v for k, v in reply.items() if k not in ("ok", "cmd")})


def pct(x) -> str:
    return "-" if x is None else f"{100.0 * float(x):.3g} %"


def scan_result(last: dict | None) -> str:
    """``status.last_scan`` or a ``scan_finished`` event's outcome on one line."""
    if not last:
        return "-"
    m = last.get("metrics") or {}
    state = last.get("state") or last.get("event", "").replace("scan_", "") or "?"
    s = f"#{last.get('scan_id')} {state}"
    if m.get("rms_um") is not None:
        s += f": MAX {num(m.get('max_um'), 4)} um, RMS {num(m.get('rms_um'), 4)} um"
    elif last.get("metrics_error"):
        s += f": metrics unavailable ({last['metrics_error']})"
    extra = [x for x in (last.get("controller_end"), None if last.get("load_g") is None else
                         f"{num(last.get('load_g'), 5)} g") if x]
    return s + (f" ({', '.join(extra)})" if extra else "")


def timing_rows(t: dict) -> list[tuple[str, str]]:
    """The loop's timing (``status.timing`` or a ``stats`` message) in a few rows."""
    if not t:
        return []
    late = "/".join(num(t.get(k), 4) for k in ("late_p50_us", "late_p99_us", "late_p999_us", "late_max_us"))
    comp = "/".join(num(t.get(k), 4) for k in ("compute_p50_us", "compute_p99_us", "compute_max_us"))
    rows = [("ticks", f"{num(t.get('ticks'))}, missed {num(t.get('missed'))} ({pct(t.get('miss_rate'))})"),
            ("lateness", f"p50/p99/p99.9/max {late} us"),
            ("compute", f"p50/p99/max {comp} us"),
            ("stalls", f"{num(t.get('stalls'))} (> 1 ms; longest {num(t.get('longest_stall_ms'), 4)} ms)")]
    if "interval_ticks" in t:
        it, im = t.get("interval_ticks") or 0, t.get("interval_missed") or 0
        rows.append(("last interval", f"{it} ticks, {im} missed ({pct(im / (it + im) if it + im else None)}), "
                                      f"{num(t.get('interval_stalls'))} stalls"))
    return rows


def status_rows(st: dict) -> list[tuple[str, str]]:
    """The operator's summary of a ``status`` reply (``--json`` has all of it)."""
    hal = st.get("hal") or {}
    fault = st.get("fault")
    scan = st.get("scan")
    ctrl = f"{st.get('controller')}"
    if st.get("controller") == "mrairc" or st.get("adapting") is not None:
        ctrl += f" (law {st.get('law')}, adaptation {'running' if st.get('adapting') else 'frozen'})"
    load = f"actual {num(st.get('load_g'), 5)} g" if st.get("load_g") is not None else "actual -"
    if st.get("load_est_g") is not None:
        load = f"estimate {num(st.get('load_est_g'), 5)} g, " + load
    rows = [("state", f"{st.get('state')} ({st.get('mode')})"),
            ("fault", "-" if not fault else f"{fault.get('reason')} (y {num(fault.get('y_um'), 5)} um at "
                                             f"t {num(fault.get('t_s'), 6)} s)"),
            ("controller", ctrl),
            ("position", f"y {num(st.get('y_um'), 6)} um, y_d {num(st.get('y_d_um'), 6)} um"),
            ("drive", f"u {num(st.get('u_v'), 5)} V{' (saturated)' if st.get('saturated') else ''}"),
            ("gains", f"kd {num(st.get('kd'))}, kt {num(st.get('kt'))}, gamma_d {num(st.get('gamma_d'))}, "
                      f"gamma_t {num(st.get('gamma_t'))}"),
            ("load", load),
            ("scan", "-" if not scan else f"#{scan.get('scan_id')} {scan.get('state')} "
                                          f"({value(scan.get('params') or {})})"),
            ("last scan", scan_result(st.get("last_scan"))),
            ("driver", f"{st.get('driver')} ({hal.get('state', '?')}"
                       + (f", timing {hal['timing']}" if hal.get("timing") else "")
                       + f"; capabilities: {value(hal.get('capabilities') or [])})"),
            ("rate", f"{num(st.get('rate_hz'))} Hz")]
    rows += timing_rows(st.get("timing") or {})
    c = st.get("commands") or {}
    rows.append(("commands", f"{num(c.get('handled'))} handled, {num(c.get('errors'))} refused"))
    te = st.get("telemetry") or {}
    rows.append(("telemetry", f"{num(te.get('blocks_sent'))} blocks, {num(te.get('events_sent'))} events, "
                              f"{num(te.get('send_errors'))} send errors"))
    ep = st.get("endpoints") or {}
    if ep:
        rows.append(("endpoints", value(ep)))
    for w in st.get("warnings") or []:
        rows.append(("warning", str(w)))
    return rows


def describe_event(ev: dict) -> str:
    """One ``evt`` message on one line (its ``event`` name first)."""
    name = ev.get("event", "?")
    if name == "scan_finished":
        m = ev.get("metrics") or {}
        res = (f"MAX {num(m.get('max_um'), 4)} um, RMS {num(m.get('rms_um'), 4)} um" if m.get("rms_um") is not None
               else f"metrics unavailable ({ev.get('metrics_error', '?')})")
        p = ev.get("params") or {}
        return (f"scan_finished #{ev.get('scan_id')}: {res}; {num(p.get('freq_hz'))} Hz, "
                f"{num(p.get('amplitude_um'))} um p-p at {num(p.get('offset_um'))} um; "
                f"{ev.get('controller_end')}, kd {num(ev.get('kd_start'))}->{num(ev.get('kd_end'))}, "
                f"load {num(ev.get('load_g'), 5)} g, {num(ev.get('missed_total'))} missed")
    if name == "scan_aborted":
        return f"scan_aborted #{ev.get('scan_id')}: {ev.get('reason')}"
    if name in ("stopping", "exit"):
        return f"{name}: {ev.get('reason')}" + (f", u {num(ev.get('u_v'), 5)} V" if "u_v" in ev else "")
    rest = {k: v for k, v in ev.items() if k != "event"}
    return f"{name}: {value(rest)}" if rest else name


def clock(t: float | None = None) -> str:
    """Local wall-clock time with milliseconds, for event lines."""
    t = time.time() if t is None else t
    return time.strftime("%H:%M:%S", time.localtime(t)) + f".{int((t % 1) * 1000):03d}"
