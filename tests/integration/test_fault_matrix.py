"""The fault matrix (issue 11; docs/faults.md): each injected fault against the real daemon (SIL, lockstep), during a
scan. For each row: the loop's state, the telemetry around the fault (the first ``seg == 4`` sample carries the safe
drive, the sample before it is the last normal one), the ``fault`` event (cause, time, last measurement and drive),
telemetry going on in fault, and recovery by ``reset_fault`` once the injection is over. The row that must not
fault (a small noise burst) is checked for that, and what it does to the loop is recorded.

``MRAIRC_FAULT_MATRIX_OUT=FILE`` writes the measured outcomes as JSON (the table in docs/faults.md comes from it).
Nothing here asserts wall-clock time: latencies are in ticks (one plant sample each in lockstep)."""

from __future__ import annotations

import json
import math
import os
import signal
import time

import pytest

from mrairc_rt.protocol.telemetry import SEG_FAULT, SEG_HOLD

pytestmark = pytest.mark.integration

SCAN = dict(freq_hz=10.0, amplitude_um=2.0, offset_um=10.0, periods=40.0, hold_s=0.05)
WATCHDOG_MS = 250.0  # long enough that no VM freeze trips it during the other rows; the stall row is 0.6 s


class Tap:
    """Telemetry and events, pumped on demand: samples by sequence number, events in arrival order."""

    def __init__(self, sub) -> None:
        self.sub = sub
        self.blocks: list[dict] = []
        self.events: list[dict] = []

    def clear(self) -> None:
        self.blocks.clear()
        self.events.clear()

    def pump(self, pred, timeout: float, what: str):
        t_end = time.monotonic() + timeout
        while True:
            v = pred()
            if v:
                return v
            if time.monotonic() > t_end:
                raise AssertionError(f"timed out waiting for {what}")
            r = self.sub.recv(0.2)
            if r is None:
                continue
            topic, msg = r
            if topic == "tel":
                self.blocks.append(msg)
            elif topic == "evt":
                self.events.append(msg)

    def last_seq(self) -> int:
        return self.blocks[-1]["seq0"] + self.blocks[-1]["n"] if self.blocks else -1

    def sample(self, seq: int) -> dict | None:
        for b in reversed(self.blocks):
            i = seq - b["seq0"]
            if 0 <= i < b["n"]:
                return {k: b[k][i] for k in ("t", "y_d", "y", "u", "e2", "seg", "scan")}
        return None

    def samples(self, a: int, b: int) -> list[dict]:
        return [s for s in (self.sample(q) for q in range(a, b)) if s is not None]

    def event(self, name: str, after_seq: int = -1):
        return next((e for e in self.events if e["event"] == name and e.get("seq", 0) >= after_seq), None)


def _rms(xs):
    return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else math.nan


def _std(xs):
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))


def _start_scan(c, tap):
    st = c.status()
    if st["state"] == "fault":  # a row left it there: recover first
        c.reset_fault()
    if st["scan"] is not None:
        c.stop()
    tap.clear()
    r = c.start_scan(**SCAN)
    # into the raster, with a few blocks of normal telemetry before the injection
    tap.pump(lambda: any(3 in b["seg"] and b["scan"][-1] == r["scan_id"] for b in tap.blocks), 30.0, "the raster")
    s0 = tap.last_seq()
    tap.pump(lambda: tap.last_seq() > s0 + 1000, 30.0, "telemetry")
    return r


def _wait_injection_over(c, timeout=30.0):
    t_end = time.monotonic() + timeout
    while c.status()["hal"]["injection"]["kind"] is not None:
        assert time.monotonic() < t_end, "the injection did not end"
        time.sleep(0.05)


def _faulted_row(c, tap, safe, inj_seq, cause, *, while_injecting=None) -> dict:
    """The checks for a row that must fault (``cause``: the expected cause, or a tuple of the acceptable ones);
    returns the measured outcome."""
    causes = (cause,) if isinstance(cause, str) else tuple(cause)
    ev = tap.pump(lambda: tap.event("fault", inj_seq), 60.0, f"the fault event ({cause})")
    fs = ev["seq"]
    tap.pump(lambda: tap.last_seq() > fs + 1000, 30.0, "telemetry after the fault")
    first, prev = tap.sample(fs), tap.sample(fs - 1)
    # the first fault sample carries the safe drive; the one before it is the last normal one
    assert first["seg"] == SEG_FAULT and first["u"] == safe, first
    assert prev["seg"] != SEG_FAULT and prev["u"] == ev["u_v"], prev
    between = tap.samples(inj_seq, fs)
    assert all(s["seg"] != SEG_FAULT for s in between) and len(between) == fs - inj_seq
    # the event: cause, time, last measurement and drive, the safe value
    assert ev["cause"] in causes, ev
    cause = ev["cause"]
    assert ev["t_s"] > 0 and ev["safe_u_v"] == safe and math.isfinite(ev["u_v"])
    assert (math.isnan(ev["y_um"]) and math.isnan(first["y"])) or ev["y_um"] == first["y"]
    assert tap.event("scan_aborted", inj_seq) is not None
    # telemetry goes on in fault, contiguous, at the safe value
    after = tap.samples(fs, fs + 1000)
    assert len(after) == 1000 and all(s["seg"] == SEG_FAULT and s["u"] == safe for s in after)
    st = c.status()
    assert st["state"] == "fault" and st["fault"]["cause"] == cause and st["faults"]["history"][-1]["seq"] == fs
    out = {"fault": True, "cause": cause, "latency_ticks": fs - inj_seq, "first_fault_u_v": first["u"],
           "prev_seg": prev["seg"], "prev_u_v": prev["u"], "event_y_um": ev["y_um"], "event_u_v": ev["u_v"],
           "event_t_s": ev["t_s"], "reason": ev["reason"]}
    if while_injecting is not None:  # a reset while the reading is still bad is refused
        try:
            c.reset_fault()
            out["reset_while_injecting"] = "accepted"
        except Exception as e:  # noqa: BLE001 - DaemonError with the daemon's message
            assert while_injecting in str(e)
            out["reset_while_injecting"] = "refused: " + str(e)
    _wait_injection_over(c)
    cleared_from = tap.last_seq()
    r = c.reset_fault()
    assert r["ok"] and r["cleared"]["cause"] == cause
    evc = tap.pump(lambda: tap.event("fault_cleared", cleared_from - 200), 30.0, "fault_cleared")
    tap.pump(lambda: tap.last_seq() > evc["seq"] + 500, 30.0, "telemetry after the reset")
    rec = tap.samples(evc["seq"], evc["seq"] + 500)
    assert rec and all(s["seg"] == SEG_HOLD for s in rec) and abs(rec[0]["u"] - safe) < 1.0
    assert c.status()["state"] == "run"
    out.update(recovered=True, cleared_cause=evc["cause"], u_after_reset_v=rec[0]["u"])
    return out


def test_fault_matrix(make_daemon):
    d = make_daemon(f"hal.watchdog_ms={WATCHDOG_MS}")
    c = d.client(5.0)
    sub = d.subscriber()
    sub.wait_connected(30.0)
    tap = Tap(sub)
    safe = c.status()["safe_u_v"]
    results = []

    def row(name, kind, duration_s, value=None, **kw):
        r = _start_scan(c, tap)
        inj = c.inject_fault(kind, duration_s, value)
        assert inj["injection"]["kind"] == kind
        ev_inj = tap.pump(lambda: tap.event("fault_injected", inj["seq"]), 30.0, "fault_injected")
        assert ev_inj["kind"] == kind
        out = {"row": name, "kind": kind, "value": inj["injection"].get("value"), "duration_s": duration_s,
               "scan_id": r["scan_id"]}
        out.update(_faulted_row(c, tap, safe, inj["seq"], **kw))
        results.append(out)

    row("NaN reading", "nan", 0.2, cause="non_finite_measurement", while_injecting="still outside")
    row("read raises (dropout)", "dropout", 0.2, cause="exception", while_injecting="still outside")
    row("sensor clipped at the top rail", "clip", 0.2, cause="clipped")
    row("sensor stuck at its last reading", "stuck", 0.3, cause="stuck")
    row("noise burst 10 um RMS", "noise", 0.2, 10.0, cause="noisy")
    row("drive disconnected (amplifier input open: 0 V)", "disconnect", 0.5, cause="not_following")

    # a small noise burst is not a fault: the loop rides through it
    r = _start_scan(c, tap)
    inj = c.inject_fault("noise", 0.3, 1.0)
    s0 = inj["seq"]
    tap.pump(lambda: tap.last_seq() > s0 + 4000, 60.0, "telemetry through the burst")
    assert tap.event("fault", s0) is None and c.status()["state"] == "run"
    during = tap.samples(s0, s0 + 3000)
    before = [s for s in tap.samples(s0 - 3000, s0) if s["seg"] == 3]  # the raster before it, as long as we have
    assert len(during) == 3000 and all(s["seg"] == 3 for s in during) and len(before) >= 1000
    results.append({"row": "noise burst 1 um RMS", "kind": "noise", "value": 1.0, "duration_s": 0.3, "fault": False,
                    "e2_rms_before_um": _rms([s["e2"] for s in before]),
                    "e2_rms_during_um": _rms([s["e2"] for s in during]),
                    "u_std_before_v": _std([s["u"] for s in before]), "u_std_during_v": _std([s["u"] for s in during]),
                    "scan_id": r["scan_id"]})

    # a disconnected piezo that keeps its charge (the plant sees the drive of the moment of the disconnection): the
    # position holds. Whether the raster shows it depends on where it holds: off the raster's centre the tracking
    # integrator drifts the drive away and y - g u leaves its band (or, the held position reading exactly
    # constant while the drive moves, the stuck check trips first); near the centre the error averages out and
    # nothing is observable. Then a setpoint move away makes the measurement not follow the drive.
    r = _start_scan(c, tap)
    u_hold = c.status()["u_v"]
    inj = c.inject_fault("disconnect", 3.0, u_hold)
    s0 = inj["seq"]
    tap.pump(lambda: tap.event("fault", s0) or tap.last_seq() > s0 + 3000, 60.0, "telemetry while disconnected")
    moved = tap.event("fault", s0) is None
    if moved:
        c.stop()
        c.set_setpoint(30.0, 50.0)
    out = {"row": "piezo disconnected, holding its charge (value: the drive at that moment)"
                  + ("; a setpoint move to 30 um after 0.3 s without a fault" if moved else ""),
           "kind": "disconnect", "value": u_hold, "duration_s": 3.0, "scan_id": r["scan_id"], "moved": moved}
    out.update(_faulted_row(c, tap, safe, s0, ("not_following", "stuck")))
    results.append(out)

    # the loop stalls (SIGSTOP) beyond the output watchdog: the next read reports it
    r = _start_scan(c, tap)
    s0 = c.status()["seq"]
    os.kill(d.proc.pid, signal.SIGSTOP)
    try:
        time.sleep(0.6)
    finally:
        os.kill(d.proc.pid, signal.SIGCONT)
    out = {"row": f"loop stalled 0.6 s (SIGSTOP), output watchdog {WATCHDOG_MS:g} ms", "kind": "stall",
           "value": None, "duration_s": 0.6, "scan_id": r["scan_id"]}
    out.update(_faulted_row(c, tap, safe, s0, "watchdog"))
    assert c.status()["hal"]["watchdog"]["trips"] == 1
    results.append(out)

    path = os.environ.get("MRAIRC_FAULT_MATRIX_OUT")
    if path:
        with open(path, "w") as f:
            json.dump(results, f, indent=1, default=str)
