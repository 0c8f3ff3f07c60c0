"""The live identify command against the real daemon over ZeroMQ (issue 10): the reply carries the fit, which
equals the offline identification of the same stage within the issue's tolerances; progress events arrive; the
loop holds afterwards."""

from __future__ import annotations

import time

import pytest

from mrairc_rt.config import load_config
from mrairc_rt.ident.identify import identify_sweeps
from mrairc_rt.plant.models import measure_peak

pytestmark = pytest.mark.integration


def test_live_identify_over_zeromq_equals_offline(make_daemon):
    # the first mode only (the modal fit, the slow part of a fit, is the same code offline and live)
    d = make_daemon("hal.sil.load_g=400", "controller.initial=irc", "hal.sil.noise_nm_rms=3", "hal.sil.quantize=true",
                    "ident.fit.max_modes=1")
    c, sub = d.client(timeout=120.0), d.subscriber()
    c.wait_ready()
    sub.wait_connected()
    r = c.request("identify", timeout=120.0)
    live = r["result"]
    cfg = load_config(overrides={"hal": {"sil": {"load_g": 400.0, "noise_nm_rms": 3.0, "quantize": True}},
                                 "ident": {"fit": {"max_modes": 1}}})
    off = identify_sweeps(cfg, [400.0])[0].as_dict()
    truth = cfg.stage.model_for(400.0)
    tf, tdb = measure_peak(truth)
    for fit in (live, off):
        assert abs(fit["peak_hz"] / tf - 1) < 0.005 and abs(fit["peak_db"] - tdb) < 0.5, fit
        assert abs(fit["dc_gain"] / truth.dc_gain - 1) < 0.02 and abs(fit["xi"] / truth.xi - 1) < 0.10, fit
    # telemetry blocks keep arriving while the loop holds, so drain for a bounded time, not until silence
    events = [e["event"] for e in sub.events]
    deadline = time.monotonic() + 10.0
    while not {"identify_progress", "identify_finished"} <= set(events) and time.monotonic() < deadline:
        m = sub.recv(0.5)
        if m is not None and m[0] == "evt":
            events.append(m[1]["event"])
    assert "identify_progress" in events and "identify_finished" in events, events
    st = c.status()
    assert st["state"] == "run" and st["mode"] == "hold" and st["identify"]["state"] == "idle"
    assert st["last_identify"]["result"]["peak_hz"] == live["peak_hz"]
