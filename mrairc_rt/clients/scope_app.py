"""The Bokeh server application behind ``mrairc-rt scope`` (needs the ``scope`` extra: ``pip install
'mrairc-rt[scope]'``; mrairc_rt.clients.scope is the command line and imports this only when Bokeh is there).

One ``ScopeSession`` per browser page: its own ``TelemetrySubscriber``, drained without blocking (``recv(0)``) by a
Bokeh periodic callback at the redraw rate, decimated (scope_data.MinMax) and streamed to the page's data sources;
and its own ``Client``, used only from one worker thread, so that neither a command nor a status poll (up to
--timeout when the daemon does not answer) ever blocks the server's event loop. Replies come back to the page with
``doc.add_next_tick_callback`` (the only Document method that is safe from another thread).
"""

from __future__ import annotations

import html
import json
import math
import sys
import time
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

from bokeh.application import Application
from bokeh.application.handlers.function import FunctionHandler
from bokeh.layouts import column, row
from bokeh.models import (Button, ColumnDataSource, DataRange1d, Div, LinearAxis, NumericInput, PrintfTickFormatter,
                          Select)
from bokeh.plotting import figure

from mrairc_rt.clients import present
from mrairc_rt.clients.client import DaemonError, DaemonTimeout
from mrairc_rt.clients.connection import Connection
from mrairc_rt.clients.scope_data import TRACES, ScopeData, auto_factor

CAP_SETTABLE_LOAD = "settable_load"  # hal.base.CAP_SETTABLE_LOAD (the clients do not import hal)


@dataclass
class ScopeOptions:
    redraw_hz: float = 10.0
    status_hz: float = 2.0
    window_s: float = 2.0
    rate_hz: float = 10000.0  # the daemon's loop rate (from its status at start-up)
    factor: int | None = None  # samples per min/max bucket; None: about 2000 points per trace over the window
    max_drain: int = 2000  # telemetry messages taken per redraw at most (20 s of blocks)
    rcvhwm: int = 2000  # messages the subscriber queues before ZeroMQ drops (a stalled page loses data, not memory)

    def __post_init__(self) -> None:
        if self.factor is None:
            self.factor = auto_factor(self.rate_hz, self.window_s)

    @property
    def points_per_s(self) -> float:
        return self.rate_hz / self.factor * (1 if self.factor == 1 else 2)

    @property
    def rollover(self) -> int:
        """Points kept per trace: the window."""
        return int(math.ceil(self.window_s * self.points_per_s))

    def describe(self) -> str:
        how = ("none (every sample)" if self.factor == 1 else
               f"min/max over {self.factor} samples (2 points per {self.factor} samples)")
        return (f"decimation: {how}: {self.rate_hz / 1000:g} kHz &rarr; {self.points_per_s:g} points/s per trace; "
                f"window {self.window_s:g} s ({self.rollover} points per trace); redraw {self.redraw_hz:g} Hz")


def _small_legend(legend) -> None:
    """One translucent line in the corner: the traces stay visible under it (the time axes stay aligned)."""
    legend.location, legend.orientation = "top_left", "horizontal"
    legend.label_text_font_size, legend.background_fill_alpha = "10px", 0.6
    legend.padding, legend.margin, legend.glyph_height = 2, 2, 10


def _badge(text: str, color: str) -> str:
    return (f'<span style="background:{color};color:white;padding:1px 6px;border-radius:3px">'
            f'{html.escape(text)}</span>')


def _rows_html(rows, cls: str = "") -> str:
    body = "".join(f"<tr><td style='padding-right:10px;color:#555;white-space:nowrap'>{html.escape(str(k))}</td>"
                   f"<td>{v if isinstance(v, _Html) else html.escape(present.value(v) if not isinstance(v, str) else v)}"
                   "</td></tr>" for k, v in rows)
    return f"<table class='{cls}' style='font-size:12px;border-collapse:collapse'>{body}</table>"


class _Html(str):
    """Already-escaped markup inside a table cell."""


class ScopeSession:
    """One page: its plots, controls and connections. ``schedule`` and ``executor`` are injectable for tests (no
    server, no threads)."""

    def __init__(self, doc, conn: Connection, opts: ScopeOptions, executor=None, schedule=None) -> None:
        self.doc, self.conn, self.opts = doc, conn, opts
        self.data = ScopeData(opts.factor)
        self.sub = conn.subscriber(rcvhwm=opts.rcvhwm)
        self.client = conn.client()
        self.executor = executor or ThreadPoolExecutor(max_workers=1, thread_name_prefix="scope-cmd")
        self._schedule = schedule or doc.add_next_tick_callback
        self.redraws = 0
        self.status: dict | None = None
        self.status_error: str | None = None
        self._status_pending = False
        self._events_seen = 0
        self.my_scans: list[int] = []  # scans started from this page
        self.closed = False
        self._build()
        self._callbacks = [doc.add_periodic_callback(self.redraw, int(round(1000.0 / opts.redraw_hz))),
                           doc.add_periodic_callback(self.poll_status, int(round(1000.0 / opts.status_hz)))]
        doc.on_session_destroyed(lambda ctx: self.close())
        self._submit(lambda c: c.request("config"), self._on_config)
        self.poll_status()

    # ---- layout --------------------------------------------------------------------------------------------------
    def _build(self) -> None:
        o = self.opts
        self.trace = ColumnDataSource({k: [] for k in ("t",) + TRACES}, name="trace")
        self.load_src = ColumnDataSource({"t": [], "load_est_g": []}, name="load")
        self.true_load_src = ColumnDataSource({"t": [], "load_g": []}, name="true_load")
        self.stats_src = ColumnDataSource({"uptime_s": [], "miss_pct": [], "late_p99_us": [], "stalls": []},
                                          name="stats")
        x = DataRange1d(follow="end", follow_interval=o.window_s, range_padding=0.0)
        kw = dict(x_range=x, height=170, sizing_mode="stretch_width", tools="xpan,xwheel_zoom,box_zoom,reset,save",
                  toolbar_location="right", output_backend="canvas")

        def fig(title, ylabel, min_interval, xlabel=False):
            # min_interval: a flat trace (a hold) is not zoomed into its last digits
            f = figure(title=title, y_axis_label=ylabel, y_range=DataRange1d(min_interval=min_interval), **kw)
            f.xaxis.axis_label = "t (s since the loop started)" if xlabel else None
            f.yaxis.formatter = PrintfTickFormatter(format="%.6g")
            f.title.text_font_size = "11px"
            return f
        pos = fig("position: reference y_d and measurement y", "um", 0.5)
        pos.line("t", "y_d", source=self.trace, color="#999999", line_dash="dashed", legend_label="y_d")
        pos.line("t", "y", source=self.trace, color="#1f77b4", legend_label="y")
        _small_legend(pos.legend)
        err = fig("tracking error e2 = y_d - y", "um", 0.01)
        err.line("t", "e2", source=self.trace, color="#d62728")
        drv = fig("drive u", "V", 0.5)
        drv.line("t", "u", source=self.trace, color="#2ca02c")
        kd = fig("damping gain kd", "V/(um s)", 1.0)
        kd.line("t", "kd", source=self.trace, color="#9467bd")
        kt = fig("tracking gain kt", "1/s", 1.0)
        kt.line("t", "kt", source=self.trace, color="#8c564b")
        load = fig("load: MMST estimate (per block) and the stage's actual load (status)", "g", 10.0, xlabel=True)
        load.step("t", "load_est_g", source=self.load_src, color="#ff7f0e", legend_label="estimate", mode="after")
        load.scatter("t", "load_g", source=self.true_load_src, color="black", size=3, legend_label="actual")
        _small_legend(load.legend)
        timing = figure(title="loop timing per stats interval (about 1 s): missed periods and stalls (> 1 ms)",
                        height=150, sizing_mode="stretch_width", tools="", toolbar_location=None,
                        x_axis_label="daemon uptime (s)", y_axis_label="missed %")
        timing.title.text_font_size = "11px"
        timing.extra_y_ranges = {"stalls": DataRange1d(start=0)}
        timing.add_layout(LinearAxis(y_range_name="stalls", axis_label="stalls"), "right")
        timing.line("uptime_s", "miss_pct", source=self.stats_src, color="#d62728", legend_label="missed %")
        timing.scatter("uptime_s", "stalls", source=self.stats_src, color="black", size=4, legend_label="stalls",
                       y_range_name="stalls")
        timing.legend.label_text_font_size = "10px"
        timing.add_layout(timing.legend[0], "right")  # beside the plot, not over the traces

        self.header = Div(text=f"<b>mrairc-rt scope</b> &nbsp; command {html.escape(self.conn.command_endpoint)}, "
                               f"telemetry {html.escape(self.conn.telemetry_endpoint)}", name="header")
        self.info = Div(text=o.describe(), name="info", styles={"font-size": "12px", "color": "#444"})
        self.status_div = Div(text="waiting for the daemon's status ...", name="status", width=420)
        self.timing_div = Div(text="waiting for stats ...", name="timing", width=420)
        self.events_div = Div(text="no events yet", name="events", width=420,
                              styles={"font-size": "11px", "font-family": "monospace"})
        self.reply_div = Div(text="", name="reply", css_classes=["mr-reply-div"], width=420, styles={"font-size": "12px"})
        self.result_div = Div(text="no scan yet", name="scan_result", css_classes=["mr-scan-result"], width=420,
                              styles={"font-size": "13px", "font-weight": "bold"})

        w = dict(width=100)
        self.freq = NumericInput(title="freq (Hz)", value=10.0, mode="float", low=0.001, name="scan_freq", css_classes=["mr-scan-freq"], **w)
        self.amp = NumericInput(title="amplitude p-p (um)", value=2.0, mode="float", low=0.0, name="scan_amp", css_classes=["mr-scan-amp"], **w)
        self.offset = NumericInput(title="offset (um)", value=10.0, mode="float", name="scan_offset", css_classes=["mr-scan-offset"], **w)
        self.periods = NumericInput(title="periods", value=5.0, mode="float", low=0.001, name="scan_periods", css_classes=["mr-scan-periods"], **w)
        b_scan = Button(label="Start scan", button_type="success", name="start_scan", css_classes=["mr-start-scan"],
                        width=100)
        b_stop = Button(label="Stop", button_type="warning", name="stop", css_classes=["mr-stop"], width=100)
        self.setpoint = NumericInput(title="setpoint (um)", value=10.0, mode="float", name="setpoint", css_classes=["mr-setpoint"], **w)
        b_move = Button(label="Move", name="move", css_classes=["mr-move"], width=100)
        self.load_in = NumericInput(title="load (g)", value=0.0, mode="float", low=0.0, name="load_g", css_classes=["mr-load-g"], **w)
        b_load = Button(label="Set load", name="set_load", css_classes=["mr-set-load"], width=100)
        self.ctrl = Select(title="controller", value="mrairc", options=["irc", "mrairc"], name="controller",
                           css_classes=["mr-controller"], width=100)
        b_ctrl = Button(label="Switch", name="switch", css_classes=["mr-switch"], width=100)
        b_reset = Button(label="Reset fault", button_type="danger", name="reset_fault", css_classes=["mr-reset-fault"],
                         width=100)
        b_scan.on_click(self.on_scan)
        b_stop.on_click(lambda: self.command("stop", lambda c: c.stop()))
        b_move.on_click(self.on_setpoint)
        b_load.on_click(self.on_load)
        b_ctrl.on_click(lambda: self.command(f"set_controller {self.ctrl.value}",
                                             lambda c, v=self.ctrl.value: c.set_controller(v)))
        b_reset.on_click(lambda: self.command("reset_fault", lambda c: c.reset_fault()))
        self.load_row = row(self.load_in, b_load, visible=False, name="load_controls")

        controls = column(
            Div(text="<b>scan</b>"), row(self.freq, self.amp), row(self.offset, self.periods), row(b_scan, b_stop),
            Div(text="<b>setpoint, load, controller</b>"), row(self.setpoint, b_move), self.load_row,
            row(self.ctrl, b_ctrl), b_reset,
            Div(text="<b>daemon's reply</b>"), self.reply_div,
            Div(text="<b>last scan</b> (daemon's Eqs. 21-22, scan_finished)"), self.result_div,
            Div(text="<b>status</b>"), self.status_div,
            Div(text="<b>loop timing</b> (stats topic)"), self.timing_div,
            Div(text="<b>events</b> (newest first)"), self.events_div, width=440)
        plots = column(self.info, pos, err, drv, row(kd, kt, sizing_mode="stretch_width"), load, timing,
                       sizing_mode="stretch_width")
        self.doc.title = "mrairc-rt scope"
        self.doc.add_root(column(self.header, row(plots, controls, sizing_mode="stretch_width"),
                                 sizing_mode="stretch_width"))

    # ---- telemetry ------------------------------------------------------------------------------------------------
    def redraw(self) -> None:
        """Periodic: drain what has arrived (never waiting), stream the new points to the page."""
        if self.closed:
            return
        n, now = 0, time.time()
        while n < self.opts.max_drain:
            got = self.sub.recv(0)
            if got is None:
                break
            self.data.ingest(*got, now=now)
            n += 1
        self.sub.events.clear()  # the subscriber's own lists would grow for as long as the page is open
        self.sub.stats.clear()
        new = self.data.take()
        if new["restart"]:
            for s in (self.trace, self.load_src, self.true_load_src):
                s.data = {k: [] for k in s.data}
        if new["trace"] is not None:
            self.trace.stream(new["trace"], rollover=self.opts.rollover)
        if new["load"] is not None:
            t, g = new["load"]
            self.load_src.stream({"t": t, "load_est_g": g}, rollover=max(2, int(self.opts.window_s * 200)))
        if new["stats"]:
            self.stats_src.stream({k: [s[k] for s in new["stats"]] for k in self.stats_src.data},
                                  rollover=self.data.stats_points)
            self.timing_div.text = _rows_html(present.timing_rows(self.data.last_stats or {}))
        if len(self.data.events) and self.data.events[-1] is not getattr(self, "_last_event", None):
            self._last_event = self.data.events[-1]
            self._show_events()
            self._show_result()
        self.redraws += 1

    def _show_events(self) -> None:
        lines = [f"{present.clock(t)} {html.escape(present.describe_event(ev))}" for t, ev in
                 reversed(self.data.events)]
        self.events_div.text = "<br>".join(lines[:12])

    def _show_result(self) -> None:
        res = self.data.scan_results
        sid = next((s for s in reversed(self.my_scans) if s in res), None)
        if sid is None and res:
            sid = max(res)
        if sid is None:
            return
        ev = res[sid]
        m = ev.get("metrics") or {}
        who = "started here" if sid in self.my_scans else "started elsewhere"
        if ev.get("event") == "scan_finished" and m.get("rms_um") is not None:
            self.result_div.text = (f"scan #{sid} finished ({who}): <span class='mr-result'>MAX = "
                                    f"{m['max_um']:.5f} um, RMS = {m['rms_um']:.5f} um</span><br>"
                                    f"<span style='font-weight:normal'>{html.escape(present.describe_event(ev))}"
                                    "</span>")
        else:
            self.result_div.text = f"scan #{sid} ({who}): {html.escape(present.describe_event(ev))}"

    # ---- commands ---------------------------------------------------------------------------------------------------
    def _submit(self, fn, done) -> None:
        """Run ``fn(client)`` on the worker thread; ``done(future)`` then runs on the server's loop."""
        if self.closed:
            return
        fut = self.executor.submit(fn, self.client)
        fut.add_done_callback(lambda f: None if self.closed else self._schedule(partial(done, f)))

    def command(self, label: str, fn) -> None:
        self.reply_div.text = f"{html.escape(label)}: sent ..."
        self._submit(fn, partial(self._on_reply, label))

    def _on_reply(self, label: str, fut) -> None:
        try:
            r = fut.result()
        except DaemonTimeout as e:
            self.reply_div.text = f"{_badge('no reply', '#b35900')} {html.escape(label)}: {html.escape(str(e))}"
            return
        except DaemonError as e:
            self.reply_div.text = f"{_badge('refused', '#c0392b')} {html.escape(label)}: {html.escape(str(e))}"
            return
        except Exception as e:  # noqa: BLE001 - shown on the page rather than lost in the server's log
            self.reply_div.text = f"{_badge('error', '#c0392b')} {html.escape(label)}: {html.escape(repr(e))}"
            return
        if r.get("cmd") == "start_scan" and r.get("scan_id") is not None:
            self.my_scans.append(int(r["scan_id"]))
            self.result_div.text = (f"scan #{r['scan_id']} running ({present.num(r.get('duration_s'), 4)} s) ... "
                                    "waiting for scan_finished")
        self.reply_div.text = (f"{_badge('ok', '#27ae60')} {html.escape(label)}"
                               + _rows_html(present.reply_rows(r), "mr-reply"))

    def on_scan(self) -> None:
        p = {"freq_hz": self.freq.value, "amplitude_um": self.amp.value, "offset_um": self.offset.value,
             "periods": self.periods.value}
        label = "start_scan " + " ".join(f"{k}={present.num(v)}" for k, v in p.items() if v is not None)
        self.command(label, lambda c: c.start_scan(**p))

    def on_setpoint(self) -> None:
        y = self.setpoint.value
        if y is None:
            self.reply_div.text = f"{_badge('not sent', '#b35900')} enter a setpoint first"
            return
        self.command(f"set_setpoint y_um={present.num(y)}", lambda c: c.set_setpoint(y))

    def on_load(self) -> None:
        g = self.load_in.value
        if g is None:
            self.reply_div.text = f"{_badge('not sent', '#b35900')} enter a load first"
            return
        self.command(f"set_load load_g={present.num(g)}", lambda c: c.set_load(g))

    def _on_config(self, fut) -> None:
        """The daemon's scan defaults into the scan form (nothing changes if config is unavailable)."""
        try:
            s = fut.result()["config"]["scan"]
        except Exception:  # noqa: BLE001 - an older daemon, no reply: keep the form's defaults
            return
        for w, k in ((self.freq, "freq_hz"), (self.amp, "amplitude_um"), (self.offset, "offset_um"),
                     (self.periods, "periods")):
            if isinstance(s.get(k), (int, float)):
                w.value = float(s[k])

    # ---- status -----------------------------------------------------------------------------------------------------
    def poll_status(self) -> None:
        if self._status_pending or self.closed:
            return
        self._status_pending = True
        self._submit(lambda c: c.status(), self._on_status)

    def _on_status(self, fut) -> None:
        self._status_pending = False
        try:
            st = fut.result()
        except DaemonError as e:
            self.status_error = str(e)
            self.status_div.text = f"{_badge('unreachable', '#b35900')} {html.escape(str(e))}"
            return
        self.status, self.status_error = st, None
        state = st.get("state", "?")
        color = {"run": "#27ae60", "fault": "#c0392b"}.get(state, "#b35900")
        rows = present.status_rows(st)
        keep = ("fault", "controller", "position", "drive", "gains", "load", "scan", "last scan", "driver")
        badge = _badge(f"{state} ({st.get('mode')})", color)
        self.status_div.text = (f"<span class='mr-state'>{badge}</span>"
                                + _rows_html([r for r in rows if r[0] in keep]))
        caps = (st.get("hal") or {}).get("capabilities") or []
        self.load_row.visible = CAP_SETTABLE_LOAD in caps
        if st.get("load_g") is not None and self.data.last_t is not None:
            self.true_load_src.stream({"t": [self.data.last_t], "load_g": [float(st["load_g"])]},
                                      rollover=max(2, int(self.opts.window_s * self.opts.status_hz) + 1))
        d = self.data
        self.info.text = (self.opts.describe() + f"<br>received {d.blocks} blocks, {d.samples} samples, "
                          f"{d.points} points per trace, {self.sub.gaps} gaps ({self.sub.missing} samples lost); "
                          f"{self.redraws} redraws")
        if d.scan_results:
            self._show_result()

    # ---- teardown ---------------------------------------------------------------------------------------------------
    def close(self) -> None:
        """Close the sockets (LINGER 0: never blocks). Idempotent."""
        if self.closed:
            return
        self.closed = True
        self.sub.close()
        try:
            self.executor.submit(self.client.close)  # the client belongs to the worker thread
            self.executor.shutdown(wait=False)
        except RuntimeError:  # already shut down
            self.client.close()


def serve(conn: Connection, opts: ScopeOptions, *, address: str = "127.0.0.1", port: int = 5006,
          allow_origin: list[str] | None = None, seconds: float | None = None, show: bool = False,
          out=None) -> int:
    """Serve the scope until Ctrl-C / SIGTERM (or ``seconds``); prints one JSON line when ready and one at exit."""
    import signal  # noqa: PLC0415

    from bokeh.server.server import Server  # noqa: PLC0415

    out = out or sys.stdout
    sessions: weakref.WeakSet = weakref.WeakSet()

    def make_doc(doc) -> None:
        sessions.add(ScopeSession(doc, conn, opts))

    origins = [f"{h}:{port}" for h in dict.fromkeys(("localhost", "127.0.0.1", address))] + list(allow_origin or ())
    server = Server({"/": Application(FunctionHandler(make_doc))}, address=address, port=port,
                    allow_websocket_origin=origins, check_unused_sessions_milliseconds=2000,
                    unused_session_lifetime_milliseconds=5000)
    server.start()
    loop = server.io_loop
    url = f"http://{'127.0.0.1' if address in ('', '0.0.0.0') else address}:{server.port}/"
    print(json.dumps({"event": "ready", "url": url, "factor": opts.factor, "points_per_s": opts.points_per_s,
                      "redraw_hz": opts.redraw_hz, "window_s": opts.window_s, **conn.describe()}), file=out, flush=True)
    reason = {"why": "interrupted"}

    def stop(why: str) -> None:
        reason["why"] = why
        loop.stop()
    loop.asyncio_loop.add_signal_handler(signal.SIGTERM, stop, "SIGTERM")
    if seconds is not None:
        loop.call_later(seconds, stop, f"--seconds {seconds:g}")
    if show:
        loop.add_callback(server.show, "/")
    try:
        loop.start()
    except KeyboardInterrupt:
        reason["why"] = "SIGINT"
    finally:
        n = len(sessions)
        for s in list(sessions):
            s.close()
        server.stop()
    print(json.dumps({"event": "exit", "reason": reason["why"], "sessions": n}), file=out, flush=True)
    return 0
