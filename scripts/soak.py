#!/usr/bin/env python3
"""Soak the daemon as a lab leaves it running (issue 11): back-to-back scans, a recorder at full rate, four
clients polling ``status``, a subscriber that never reads, and an injected fault every ``--fault-every-s``
seconds (reset once the injection is over), for ``--minutes``. Prints one JSON object:

* ``recorder``: samples, gaps and samples missing in the recording, and how many of those lie outside the fault
  windows (from each ``fault`` event's seq to its ``fault_cleared``; telemetry goes on in fault, so any loss is
  counted);
* ``rss_kb``: the daemon's VmRSS at the start, after ``--warmup-s``, at the end, and the growth after warm-up;
* ``faults``: per injection the kind, the cause the daemon reported and whether the reset worked;
* ``status_clients``: replies and failures of the four pollers; ``scans``: finished / aborted;
* ``daemon``: still running at the end, and its exit code after ``shutdown``.

    scripts/soak.py [--minutes 10] [--fault-every-s 30] [--config FILE] [--out soak.json]

Exit status 0 when the issue's targets hold (no loss outside fault windows, no crash, RSS growth < 5 MB), 1 when
not. The daemon runs the given config (default: default.yaml, SCHED_FIFO when the machine allows it)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zmq

from mrairc_rt.clients.client import Client, DaemonError, DaemonTimeout, TelemetrySubscriber
from mrairc_rt.clients.connection import free_tcp_port as free_port
from mrairc_rt.clients.recorder import RecordingReader, TelemetryChunk

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hostile_clients import rss_kb  # noqa: E402 - the sibling script's helper

KINDS = (("nan", None), ("stuck", None), ("clip", None), ("dropout", None), ("noise", 10.0), ("disconnect", None))


def poller(ep: str, stop: threading.Event, out: dict) -> None:
    """A status client polling at 10 Hz; counts replies and failures (timeouts, errors)."""
    with Client(ep, timeout=2.0) as c:
        while not stop.is_set():
            try:
                c.status()
                out["replies"] += 1
            except (DaemonTimeout, DaemonError) as e:
                out["failures"] += 1
                out["last_failure"] = str(e)
            stop.wait(0.1)


def wait_for(pred, timeout: float, what: str):
    t_end = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > t_end:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.05)


def inject_and_recover(c: Client, kind: str, value, duration_s: float) -> dict:
    """Inject during a raster (a stuck sensor is only visible while the drive moves), wait for the fault, the
    injection's end, and reset."""
    if c.status()["scan"] is not None:  # it might end before the injection: a fresh one of 2 s
        c.stop()
    c.start_scan(freq_hz=10.0, amplitude_um=2.0, offset_um=10.0, periods=20.0, hold_s=0.05)
    wait_for(lambda: c.status()["mode"] == "scan", 10.0, "the scan")
    time.sleep(0.3)  # past the approach and the 0.05 s hold: in the raster
    row = {"kind": kind, "value": value, "seq": c.inject_fault(kind, duration_s, value)["seq"]}
    try:
        st = wait_for(lambda: (s := c.status())["state"] == "fault" and s, 10.0, f"the fault of {kind}")
        row["cause"] = st["fault"]["cause"]
    except TimeoutError:
        row["cause"] = None  # counted against the targets
    wait_for(lambda: c.status()["hal"]["injection"]["kind"] is None, 30.0, "the injection's end")
    row["reset_ok"] = bool(c.reset_fault()["ok"]) if row["cause"] else False
    row["state_after"] = c.status()["state"]
    return row


def fault_windows(events: list[dict]) -> list[tuple[int, int]]:
    """(first fault seq, fault_cleared seq) per fault; an open one runs to the end."""
    wins, start = [], None
    for e in events:
        if e.get("event") == "fault" and start is None:
            start = int(e["seq"])
        elif e.get("event") == "fault_cleared" and start is not None:
            wins.append((start, int(e["seq"])))
            start = None
    if start is not None:
        wins.append((start, 1 << 62))
    return wins


def recording_loss(path: str) -> dict:
    rd = RecordingReader(path)
    gaps, events = [], []
    for item in rd:
        if isinstance(item, TelemetryChunk):
            gaps += [(exp, s0, lost) for _, exp, s0, lost in item.gaps]
        elif item.topic == "evt":
            events.append(item.data)
    wins = fault_windows(events)
    outside = [(exp, s0, lost) for exp, s0, lost in gaps
               if lost and not any(a <= exp and s0 <= b for a, b in wins)]
    return {"samples": rd.info.get("samples"), "gaps": rd.info.get("gaps"), "missing": rd.info.get("missing"),
            "restarts": rd.info.get("restarts"), "torn_tail": rd.info.get("torn_tail"),
            "fault_windows": len(wins), "gaps_outside_faults": len(outside),
            "missing_outside_faults": sum(g[2] for g in outside), "events": len(events)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--fault-every-s", type=float, default=30.0)
    ap.add_argument("--fault-duration-s", type=float, default=0.2)
    ap.add_argument("--warmup-s", type=float, default=30.0)
    ap.add_argument("--config", default=None)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="mrairc-soak-"))
    cmd_ep, tel_ep = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    cfg = ["--config", a.config] if a.config else []
    daemon = subprocess.Popen([sys.executable, "-m", "mrairc_rt.service.daemon", *cfg, "--command-endpoint", cmd_ep,
                               "--telemetry-endpoint", tel_ep], stdout=subprocess.DEVNULL,
                              stderr=open(tmp / "daemon.stderr", "w"))
    stop = threading.Event()
    result: dict = {"minutes": a.minutes, "fault_every_s": a.fault_every_s, "config": a.config or "default.yaml"}
    threads, rec, ctx, slow = [], None, zmq.Context(), None
    c = Client(cmd_ep, timeout=5.0)
    try:
        c.wait_ready(60.0)
        rss0 = rss_kb(daemon.pid)
        rec_path = str(tmp / "soak.rec")
        seconds = a.minutes * 60.0
        rec = subprocess.Popen([sys.executable, "-m", "mrairc_rt", "record", "--telemetry-endpoint", tel_ep,
                                "--command-endpoint", cmd_ep, "--out", rec_path, "--seconds", str(seconds + 5),
                                "--quiet"], stdout=subprocess.DEVNULL, stderr=open(tmp / "record.stderr", "w"))
        pollers = [{"replies": 0, "failures": 0, "last_failure": None} for _ in range(4)]
        for p in pollers:
            t = threading.Thread(target=poller, args=(cmd_ep, stop, p), daemon=True)
            t.start()
            threads.append(t)
        slow = ctx.socket(zmq.SUB)  # subscribes to everything and never reads
        slow.setsockopt(zmq.SUBSCRIBE, b"")
        slow.connect(tel_ep)
        with TelemetrySubscriber(tel_ep, topics=(b"tel",)) as probe:  # the recorder's socket is up when this is
            probe.wait_connected(30.0)
        time.sleep(1.0)
        t0 = time.monotonic()
        t_end = t0 + seconds
        next_fault = t0 + a.fault_every_s
        rss_warm = None
        scans = {"started": 0, "finished": 0, "aborted": 0}
        last_scan = None
        faults, rss_trace = [], []
        i = 0
        while time.monotonic() < t_end:
            now = time.monotonic()
            if rss_warm is None and now - t0 >= a.warmup_s:
                rss_warm = rss_kb(daemon.pid)
            if not rss_trace or now - rss_trace[-1][0] - t0 >= 10.0:
                rss_trace.append((round(now - t0, 1), rss_kb(daemon.pid)))
            if now >= next_fault:
                kind, value = KINDS[i % len(KINDS)]
                i += 1
                faults.append(inject_and_recover(c, kind, value, a.fault_duration_s))
                next_fault += a.fault_every_s
                continue
            st = c.status()
            if st["scan"] is None and st["state"] == "run":
                ls = st.get("last_scan")
                if last_scan is not None and ls is not None and ls.get("scan_id") == last_scan:
                    scans["finished" if ls.get("state") == "finished" else "aborted"] += 1
                    last_scan = None
                r = c.start_scan(freq_hz=10.0 + 10.0 * (scans["started"] % 2), amplitude_um=2.0, offset_um=10.0,
                                 periods=20.0, hold_s=0.05)
                scans["started"] += 1
                last_scan = r["scan_id"]
            time.sleep(0.2)
        rss_end = rss_kb(daemon.pid)
        alive = daemon.poll() is None
        st = c.status()
        stop.set()
        for t in threads:
            t.join(5.0)
        rec.wait(30.0)
        c.shutdown()
        rc = daemon.wait(30.0)
        loss = recording_loss(rec_path)
        result.update(
            recorder=loss, recorder_exit=rec.returncode,
            rss_kb={"start": rss0, "after_warmup": rss_warm, "end": rss_end,
                    "growth_after_warmup": rss_end - (rss_warm or rss0), "trace": rss_trace},
            faults=faults, scans=scans, status_clients=pollers,
            daemon={"alive_at_end": alive, "exit_code": rc, "timing": st.get("timing"),
                    "faults_count": st.get("faults", {}).get("count"),
                    "commands": st.get("commands")})
        ok = (loss["missing_outside_faults"] == 0 and alive and rc == 0
              and result["rss_kb"]["growth_after_warmup"] < 5 * 1024
              and all(f["cause"] and f["reset_ok"] and f["state_after"] == "run" for f in faults)
              and all(p["failures"] == 0 for p in pollers))
        result["targets_met"] = ok
    finally:
        stop.set()
        c.close()
        if slow is not None:
            slow.close(0)
        ctx.destroy(0)
        for p in (rec, daemon):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    text = json.dumps(result, indent=1, default=str)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")
    return 0 if result.get("targets_met") else 1


if __name__ == "__main__":
    sys.exit(main())
