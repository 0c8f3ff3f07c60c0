"""Headless Chromium driving the ``mrairc-rt scope`` page (Selenium, in the ``dev`` extra; Debian's ``chromium`` and
``chromium-driver``). Used by the browser test (tests/integration/test_scope_browser.py) and, as a measurement
tool, by ``scripts/scope_headless``:

    scripts/scope_headless --seconds 60 [--command-endpoint URL --telemetry-endpoint URL] [--scan] [--screenshot F]
    scripts/scope_headless --seconds 60 --no-scope        # the same measurement window with no scope attached

starts the scope (``mrairc-rt scope --port 0``) against the daemon, opens the page in headless Chromium, counts the
page's updates with a JavaScript counter on the Bokeh document for --seconds, and prints one JSON object: the
page's update rate (``trace_updates_per_s``: streams into the trace source, one per redraw; ``doc_events_per_s``: all
document changes) and the daemon's loop timing over the same window (``daemon``: ticks, missed, miss rate, stalls,
from ``status`` before and after; nothing is reset). ``--no-scope`` measures only the daemon over the same window,
for a side-by-side run at a quiet moment. ``--url`` attaches to a scope that is already serving.
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
#: what Chromium needs here: headless, no sandbox as root, and nothing that reaches for the (closed) network
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage")

# shadow-DOM aware lookups (Bokeh 3 renders every model in its own shadow root)
_JS_DEEP = """
const deep = (root, sel) => { const r = root.querySelector(sel); if (r) return r;
  for (const el of root.querySelectorAll('*')) { if (el.shadowRoot) { const f = deep(el.shadowRoot, sel); if (f) return f; } }
  return null; };
"""
_JS_COUNTER = """
const doc = Bokeh.documents[0];
window.__mr = {streams: 0, changes: 0, streamed_points: 0, t0: performance.now()};
doc.on_change((e) => { window.__mr.changes++;
  if (e.kind === 'ColumnsStreamed' && e.model.name === 'trace') { window.__mr.streams++;
    window.__mr.streamed_points += (e.data.t || []).length; } }, true);
"""
_JS_STATE = """
const s = Bokeh.documents[0].get_model_by_name('trace'); const n = s.data.t.length;
return {streams: window.__mr.streams, changes: window.__mr.changes, streamed_points: window.__mr.streamed_points,
        ms: performance.now() - window.__mr.t0, n: n, t_last: n ? s.data.t[n - 1] : null};
"""


def missing() -> str | None:
    """Why the browser cannot run here, or None."""
    for p in (CHROMIUM, CHROMEDRIVER):
        if not os.access(p, os.X_OK):
            return f"{p} is missing (Debian: apt-get install chromium chromium-driver; scripts/test does it as root)"
    try:
        import selenium  # noqa: F401, PLC0415
    except ImportError:
        return "selenium is not installed (pip install -e '.[dev]')"
    return None


class ScopePage:
    """The scope's page in headless Chromium. ``open()`` waits for the Bokeh document and installs the counter."""

    def __init__(self, url: str, width: int = 1500, height: int = 1250) -> None:
        from selenium import webdriver  # noqa: PLC0415
        from selenium.webdriver.chrome.service import Service  # noqa: PLC0415

        self.url = url
        self._tmp = tempfile.TemporaryDirectory(prefix="mrairc-chromium-")
        o = webdriver.ChromeOptions()
        o.binary_location = CHROMIUM
        for f in CHROMIUM_FLAGS + (f"--user-data-dir={self._tmp.name}", f"--window-size={width},{height}"):
            o.add_argument(f)
        self.driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=o)
        self.driver.set_script_timeout(30)

    def js(self, script: str, *args):
        return self.driver.execute_script(script, *args)

    def wait_for(self, fn, timeout: float, what: str, poll: float = 0.25):
        """``fn()``'s first truthy value within ``timeout`` s, else TimeoutError naming ``what``."""
        t_end = time.monotonic() + timeout
        while True:
            v = fn()
            if v:
                return v
            if time.monotonic() > t_end:
                raise TimeoutError(f"{what}: not within {timeout:g} s")
            time.sleep(poll)

    def open(self, timeout: float = 60.0) -> None:
        self.driver.set_page_load_timeout(timeout)
        self.driver.get(self.url)
        self.wait_for(lambda: self.js("return !!(window.Bokeh && Bokeh.documents.length && "
                                      "Bokeh.documents[0].get_model_by_name('trace'))"), timeout, "Bokeh document")
        self.js(_JS_COUNTER)

    def state(self) -> dict:
        """Counters since ``open``: streams into the trace source, all document changes, points streamed, ms;
        and the trace source's length and last time."""
        return self.js(_JS_STATE)

    def model(self, name: str, attr: str):
        return self.js("const m = Bokeh.documents[0].get_model_by_name(arguments[0]); return m ? m[arguments[1]] : null",
                       name, attr)

    def _inner(self, host_class: str, sel: str):
        el = self.js(_JS_DEEP + "const h = deep(document, '.' + arguments[0]); "
                     "return h && h.shadowRoot ? h.shadowRoot.querySelector(arguments[1]) : null", host_class, sel)
        if el is None:
            raise LookupError(f"no {sel} inside .{host_class} on the page")
        return el

    def click(self, host_class: str) -> None:
        self._inner(host_class, "button").click()

    def type_into(self, host_class: str, value) -> None:
        from selenium.webdriver.common.keys import Keys  # noqa: PLC0415

        el = self._inner(host_class, "input")
        el.clear()
        el.send_keys(str(value), Keys.ENTER)  # Enter commits the value (Bokeh's change event)

    def text(self, host_class: str) -> str:
        """The rendered text of a Div (its shadow root without the style sheets)."""
        return self.js(_JS_DEEP + "const h = deep(document, '.' + arguments[0]); if (!h || !h.shadowRoot) return null;"
                       "return [...h.shadowRoot.children].filter(e => !['STYLE', 'LINK'].includes(e.tagName))"
                       ".map(e => e.innerText).join('\\n');", host_class)

    def screenshot(self, path: str | Path) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.driver.save_screenshot(str(path))

    def close(self) -> None:
        try:
            self.driver.quit()
        finally:
            self._tmp.cleanup()

    def __enter__(self) -> "ScopePage":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start_scope(*args: str, timeout: float = 60.0, python: str = sys.executable) -> tuple[subprocess.Popen, dict]:
    """``mrairc-rt scope --port 0 ARGS`` as a subprocess (as ``python -m mrairc_rt.clients.scope``, the same program
    without the other subcommands' imports); returns it and its ready line (``url``)."""
    argv = [python, "-m", "mrairc_rt.clients.scope", "--port", "0", *args]
    err = tempfile.TemporaryFile(mode="w+")  # a file, not a pipe: nothing it logs can fill a buffer and block it
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL, text=True,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    p.stderr = err  # read back by the errors below
    sel = selectors.DefaultSelector()
    sel.register(p.stdout, selectors.EVENT_READ)
    t_end = time.monotonic() + timeout
    try:
        while time.monotonic() < t_end:
            if p.poll() is not None:
                err.seek(0)
                raise RuntimeError(f"the scope exited with {p.returncode}: {err.read()}")
            if sel.select(0.2):
                line = p.stdout.readline()
                if line.startswith("{") and json.loads(line).get("event") == "ready":
                    return p, json.loads(line)
        raise TimeoutError(f"the scope did not serve within {timeout:g} s")
    except BaseException:
        stop_scope(p)
        raise
    finally:
        sel.close()


def stop_scope(p: subprocess.Popen, timeout: float = 15.0) -> list[dict]:
    """SIGTERM, wait; the JSON lines it printed after the ready line (its exit line)."""
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    rest = p.stdout.read() if p.stdout else ""
    for f in (p.stdout, p.stderr):
        if f:
            f.close()
    return [json.loads(ln) for ln in rest.splitlines() if ln.startswith("{")]


def rates(s0: dict, s1: dict) -> dict:
    """Update rates between two ``ScopePage.state()`` reads."""
    dt = (s1["ms"] - s0["ms"]) / 1000.0
    return {"seconds": dt, "trace_updates": s1["streams"] - s0["streams"],
            "trace_updates_per_s": (s1["streams"] - s0["streams"]) / dt if dt > 0 else None,
            "doc_events_per_s": (s1["changes"] - s0["changes"]) / dt if dt > 0 else None,
            "points_per_s": (s1["streamed_points"] - s0["streamed_points"]) / dt if dt > 0 else None}


def _timing_delta(t0: dict, t1: dict) -> dict:
    a, b = t0.get("timing") or {}, t1.get("timing") or {}
    if b.get("since_s", 0) < a.get("since_s", 0):
        return {"error": "the daemon's stats were reset during the run"}
    ticks, missed = b["ticks"] - a["ticks"], b["missed"] - a["missed"]
    return {"ticks": ticks, "missed": missed, "miss_rate": missed / (ticks + missed) if ticks + missed else None,
            "overruns": b.get("overruns", 0) - a.get("overruns", 0), "stalls": b["stalls"] - a["stalls"],
            "late_p99_us_cumulative": b.get("late_p99_us"), "cpu_load_1min": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    from mrairc_rt.argtypes import RawDefaultsHelpFormatter, _positive  # noqa: PLC0415
    from mrairc_rt.clients.connection import add_connection_arguments, connection_from_args  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="scripts/scope_headless", description=__doc__,
                                 formatter_class=RawDefaultsHelpFormatter)
    add_connection_arguments(ap)
    ap.add_argument("--seconds", type=_positive("--seconds"), default=20.0, help="measurement window")
    ap.add_argument("--url", help="a scope that is already serving (default: start one)")
    ap.add_argument("--no-scope", action="store_true", help="no scope, no browser: the daemon alone, same window")
    ap.add_argument("--scan", action="store_true", help="start a scan from the page first and wait for its result")
    ap.add_argument("--screenshot", metavar="PNG", help="save a screenshot of the page at the end")
    ap.add_argument("--screenshot-scan-periods", type=_positive("--screenshot-scan-periods"), metavar="N",
                    help="take the screenshot during a scan of N periods started from the page (then stopped)")
    ap.add_argument("--window-size", default="1500x1250", metavar="WxH", help="the browser's window")
    ap.add_argument("--redraw-hz", default="10", help="passed to the scope it starts")
    a = ap.parse_args(argv)
    conn = connection_from_args(a)
    from mrairc_rt.clients.client import DaemonError  # noqa: PLC0415

    try:
        with conn.client() as c:
            c.status()
    except DaemonError as e:
        print(f"scope_headless: {e}", file=sys.stderr)
        return 4
    out: dict = {"seconds": a.seconds, "scope": not a.no_scope}
    proc = None

    def daemon_status() -> dict:
        with conn.client() as c:
            return c.status()
    try:
        if a.no_scope:
            st0 = daemon_status()
            time.sleep(a.seconds)
            out["daemon"] = _timing_delta(st0, daemon_status())
        else:
            why = missing()
            if why:
                print(f"scope_headless: {why}", file=sys.stderr)
                return 2
            url = a.url
            if url is None:
                keys = ["--client-key", str(a.client_key), "--server-key", str(a.server_key)] if a.client_key else []
                proc, ready = start_scope("--command-endpoint", conn.command_endpoint, "--telemetry-endpoint",
                                          conn.telemetry_endpoint, "--redraw-hz", a.redraw_hz, *keys)
                url = ready["url"]
                out["scope_ready"] = ready
            width, height = (int(v) for v in a.window_size.lower().split("x"))
            with ScopePage(url, width, height) as page:
                page.open()
                if a.scan:
                    page.click("mr-start-scan")
                    page.wait_for(lambda: "RMS =" in (page.text("mr-scan-result") or ""), 60, "scan result")
                    out["scan_result"] = page.text("mr-scan-result")
                st0, s0 = daemon_status(), page.state()
                time.sleep(a.seconds)
                s1, st1 = page.state(), daemon_status()
                out["daemon"] = _timing_delta(st0, st1)
                out["page"] = rates(s0, s1)
                out["page"]["trace_points_on_page"] = s1["n"]
                if a.screenshot:
                    if a.screenshot_scan_periods:
                        page.type_into("mr-scan-periods", f"{a.screenshot_scan_periods:g}")
                        page.click("mr-start-scan")
                        page.wait_for(lambda: "(scan)" in (page.model("status", "text") or ""), 30, "scan running")
                        time.sleep(float(out.get("scope_ready", {}).get("window_s", 2.0)) + 0.5)  # raster fills it
                    page.screenshot(a.screenshot)
                    out["screenshot"] = a.screenshot
                    if a.screenshot_scan_periods:
                        page.click("mr-stop")
    except (DaemonError, TimeoutError, LookupError) as e:  # the daemon went away, the page did not do its part
        print(f"scope_headless: {type(e).__name__}: {e}", file=sys.stderr)
        return 4 if isinstance(e, DaemonError) else 1
    finally:
        if proc is not None:
            out["scope_exit"] = stop_scope(proc)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
