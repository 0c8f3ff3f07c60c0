"""`mrairc-rt scope` in a real browser (headless Chromium through Selenium) against the real daemon on the SIL: the
page loads, the traces move, a scan started from the page runs and the page shows its result (MAX/RMS of the
daemon's scan_finished event). The page's update rate over the test is measured and printed, never asserted.
Needs Debian's chromium + chromium-driver (scripts/test installs them as root): skipped without them, except in CI
(CI=true), where their absence fails."""

from __future__ import annotations

import os
import re
import time

import pytest

pytestmark = pytest.mark.integration
pytest.importorskip("bokeh")
pytest.importorskip("selenium")

from mrairc_rt.clients import scope_harness as h  # noqa: E402


@pytest.fixture(scope="module")
def browser_ok():
    why = h.missing()
    if why:
        if os.environ.get("CI"):
            pytest.fail(f"the browser test cannot run in CI: {why}")
        pytest.skip(why)


def test_page_loads_traces_move_and_a_scan_from_the_page_shows_its_result(make_daemon, browser_ok, tmp_path, capsys):
    # a daemon at SCHED_OTHER (make_daemon): on 2 cores a SCHED_FIFO loop would leave the browser and the scope
    # server little more than one core between them
    daemon = make_daemon()
    t0 = time.monotonic()
    phases = {}

    def mark(what):
        phases[what] = round(time.monotonic() - t0, 1)
    c = daemon.client()
    c.wait_ready()
    proc, ready = h.start_scope("--command-endpoint", daemon.command_endpoint, "--telemetry-endpoint",
                                daemon.telemetry_endpoint, "--seconds", "300")  # --seconds: a bound, never reached
    mark("scope serving")
    try:
        with h.ScopePage(ready["url"], 1280, 1000) as page:
            mark("browser started")
            page.open(timeout=60)
            mark("page loaded")
            # the traces move: the newest time on the page and the number of updates grow between two reads
            s0 = page.wait_for(lambda: (lambda s: s if s["n"] > 0 else None)(page.state()), 30, "first trace points")
            s1 = page.wait_for(lambda: (lambda s: s if s["t_last"] > s0["t_last"] and s["streams"] > s0["streams"]
                                        else None)(page.state()), 30, "trace points moving")
            assert s1["n"] >= s0["n"] > 0
            mark("traces moved")
            # the daemon's reply and the SIL's settable load: the load control is shown
            page.wait_for(lambda: page.model("load_controls", "visible"), 30, "load controls shown (settable_load)")
            # a scan from the page: 20 Hz, 2 periods, typed into the form
            page.type_into("mr-scan-freq", "20")
            page.type_into("mr-scan-periods", "2")
            page.wait_for(lambda: page.model("scan_periods", "value") == 2 and page.model("scan_freq", "value") == 20,
                          10, "form values synced")
            page.click("mr-start-scan")
            mark("scan clicked")
            text = page.wait_for(lambda: (lambda t: t if t and "RMS =" in t else None)(page.text("mr-scan-result")),
                                 60, "the scan's result on the page")
            mark("scan result shown")
            reply = page.text("mr-reply-div")
            s2 = page.state()
            page.screenshot(tmp_path / "scope.png")
        last = c.status()["last_scan"]
        m = re.search(r"scan #(\d+) finished \(started here\): MAX = ([0-9.]+) um, RMS = ([0-9.]+) um", text)
        assert m, text
        assert int(m.group(1)) == last["scan_id"] and last["state"] == "finished"
        assert float(m.group(2)) == pytest.approx(last["metrics"]["max_um"], abs=6e-6)  # shown with 5 decimals
        assert float(m.group(3)) == pytest.approx(last["metrics"]["rms_um"], abs=6e-6)
        assert "20 Hz" in text and "start_scan" in reply
        assert re.search(rf"scan_id\s+{last['scan_id']}\b", reply), reply
        r = h.rates(s0, s2)
        with capsys.disabled():
            print(f"\n[scope page] {r['trace_updates']} trace updates in {r['seconds']:.1f} s = "
                  f"{r['trace_updates_per_s']:.2f}/s (redraw {ready['redraw_hz']:g} Hz asked), "
                  f"{r['doc_events_per_s']:.1f} document events/s, {r['points_per_s']:.0f} points/s per trace; "
                  f"load average {os.getloadavg()[0]:.1f}")
    finally:
        exit_lines = h.stop_scope(proc)
        with capsys.disabled():
            print(f"\n[scope browser test] seconds since start: {phases}; load average {os.getloadavg()[0]:.1f}")
    assert exit_lines and exit_lines[-1]["event"] == "exit" and exit_lines[-1]["sessions"] >= 1
