"""Trajectory playback and the scan's life: what the reference is at each tick (RT path: ``next``), and the
bookkeeping around it (a scan's id, its start/end, the samples kept for its metrics, its events).

The values come from ``control.trajectory.Trajectory`` (generated per tick: a trajectory costs no memory and
needs no preparation; its length is bounded by the command checks). The simulation plays a given array the
same way (``play_values``). Events go to ``emit`` (the telemetry publisher's queue in the daemon).
"""

from __future__ import annotations

from array import array

from mrairc_rt.control.trajectory import Trajectory, TrajPlan, metric_tail
from mrairc_rt.protocol.telemetry import SEG_HOLD, SEG_MOVE, SEG_RASTER, SEG_SCAN_HOLD

_NEVER = 1 << 62


class Player:
    __slots__ = ("ref", "seg", "kind", "scan", "last_scan", "done", "_value", "_i", "_n", "_hold_at", "_raster_at",
                 "_rec_lo", "_rec_yd", "_rec_y", "_scan_seq", "emit", "scan_col", "_plan")

    def __init__(self, emit=None) -> None:
        self.ref = 0.0  # the present reference, um
        self.seg = SEG_HOLD  # what produced it (protocol SEG_*)
        self.kind: str | None = None  # "move" | "scan" while a trajectory plays
        self.scan: dict | None = None  # the scan being played
        self.last_scan: dict | None = None
        self.done = False  # a trajectory ended at the last tick (spare time calls finish())
        self.scan_col = 0  # scan id written into the telemetry 'scan' column
        self.emit = emit or (lambda ev: None)
        self._value = None
        self._i = self._n = 0
        self._hold_at = self._raster_at = 0
        self._rec_lo = _NEVER
        self._rec_yd = array("d")
        self._rec_y = array("d")
        self._scan_seq = 0
        self._plan: TrajPlan | None = None

    # ---- per tick (RT path) ---------------------------------------------------------------------------------------
    def next(self, y: float) -> float:
        """RT path. The reference for this tick (``y``: the measurement, kept for a scan's metrics)."""
        value = self._value
        if value is None:
            self.seg = SEG_HOLD
            return self.ref
        i = self._i
        r = value(i)
        if i >= self._rec_lo:
            j = i - self._rec_lo
            self._rec_yd[j] = r
            self._rec_y[j] = y
        self.seg = SEG_MOVE if i < self._hold_at else (SEG_SCAN_HOLD if i < self._raster_at else SEG_RASTER)
        i += 1
        self._i = i
        self.ref = r
        if i >= self._n:
            self._value = None
            self.done = True
        return r

    # ---- commands (between ticks) -------------------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        return self._value is not None

    @property
    def mode(self) -> str:
        return "hold" if self._value is None else ("scan" if self.kind == "scan" else "move")

    def hold(self, y_um: float) -> None:
        """Hold at ``y_um`` (start, reset_fault; nothing is playing then): no trajectory."""
        self.abort("hold", None)
        self.ref = float(y_um)

    def move(self, plan: TrajPlan) -> None:
        """A setpoint move from the present reference (``plan.y0``)."""
        self._start(plan, "move", 0)

    def start_scan(self, plan: TrajPlan, params: dict, seq: int, extra: dict) -> dict:
        """A scan: approach, hold, raster. Returns the scan record (its id, the plan's sample counts)."""
        self._scan_seq += 1
        sid = self._scan_seq
        m = metric_tail(plan)
        self.scan = {"scan_id": sid, "state": "running", "params": params, "samples": plan.n, "n_ramp": plan.n_ramp,
                     "n_hold": plan.n_hold, "n_scan": plan.n_scan, "ts_s": plan.ts_s, "seq_start": seq,
                     "seq_hold": seq + plan.n_ramp, **extra}
        self._rec_yd = array("d", bytes(8 * m))  # the metric tail, written by next()
        self._rec_y = array("d", bytes(8 * m))
        self._start(plan, "scan", plan.n - m)
        return self.scan

    def _start(self, plan: TrajPlan, kind: str, rec_lo: int) -> None:
        self._plan = plan
        self._i = 0
        self._n = plan.n
        self._hold_at = plan.n_ramp
        self._raster_at = plan.n_ramp + plan.n_hold
        self._rec_lo = rec_lo if kind == "scan" else _NEVER
        self.kind = kind
        self.scan_col = self.scan["scan_id"] if kind == "scan" else 0
        if plan.n == 0:  # nothing to play (a move to where the reference is, an empty scan)
            self._value = None
            self.done = kind == "scan"
            if not self.done:
                self.kind = None
        else:
            self._value = Trajectory(plan).value
            self.done = False

    def play_values(self, values, n_hold: int = 0) -> None:
        """Play an array of references (the simulation): the first ``n_hold`` samples are the scan's hold, the
        rest its raster."""
        seq = values.__getitem__
        self._value = seq
        self._i = 0
        self._n = len(values)
        self._hold_at = 0
        self._raster_at = n_hold
        self._rec_lo = _NEVER
        self.kind = "values"
        self.done = False

    def abort(self, why: str, seq: int | None) -> str | None:
        """Stop any trajectory where it is (the reference stays at its present value); a scan gets a
        ``scan_aborted`` event. Returns what was stopped (None if nothing)."""
        what = self.kind if self._value is not None or self.done else None
        self._value = None
        self.done = False
        self._rec_lo = _NEVER
        self.scan_col = 0
        self.kind = None
        if self.scan is not None:
            sc, self.scan = self.scan, None
            sc["state"] = "aborted"
            self.last_scan = sc
            self.emit({"event": "scan_aborted", "scan_id": sc["scan_id"], "reason": why, "params": sc["params"],
                       "seq": seq})
            what = "scan"
        return what

    def finish(self, seq: int, extra: dict) -> tuple[dict, bytes, bytes] | None:
        """Spare time, after a trajectory ended: a move just ends; a scan's record is completed with ``extra``
        (controller, gains, load at the end) and returned with its metric samples (y_d, y as float64 bytes)."""
        self.done = False
        self.scan_col = 0
        kind, self.kind = self.kind, None
        if kind != "scan" or self.scan is None:
            return None
        sc, self.scan = self.scan, None
        sc.update(state="computing", seq_end=seq, **extra)
        self.last_scan = sc
        yd, y = self._rec_yd.tobytes(), self._rec_y.tobytes()
        self._rec_lo = _NEVER
        return sc, yd, y
