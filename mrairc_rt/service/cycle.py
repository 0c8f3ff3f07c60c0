"""One tick of the loop, the same for the daemon, the simulation and the benchmarks:

    read -> reference -> fault checks -> controller update -> fault checks -> write -> telemetry row

``Cycle.tick`` is the RT path (floats and preallocated lists; no logging, pydantic, numpy or blocking I/O).
The loop states: ``RUN`` (closed loop), ``FAULT`` (the safe value written every tick until ``reset_fault``),
``STOPPING`` (an open-loop raised-cosine ramp of the drive to the safe value, then ``stop_done``).

A fault (a check in ``faults.FaultMonitor`` or any exception in the tick) writes the safe value at once (the
HAL's ``safe_state()``), aborts the trajectory, records the fault (``faults.FaultLog``) and emits a ``fault``
event with the cause, the time, the last measurement and drive. What the loop around the cycle adds
(deadlines, timing, spare time) is the daemon's; the simulation calls ``tick`` back to back.

Axes: one cycle runs one SISO axis (the HAL's first channel). Several axes in one tick are several
``Cycle`` objects over the channels of one multi-axis driver, ticked in turn by the loop (DEVELOPERS.md).
"""

from __future__ import annotations

import math

from mrairc_rt.protocol.telemetry import FLOAT_COLUMNS, INT_COLUMNS, SEG_FAULT, SEG_STOPPING
from mrairc_rt.service.faults import FaultLog, FaultMonitor
from mrairc_rt.service.player import Player

RUN, FAULT, STOPPING = 0, 1, 2
STATE_NAMES = ("run", "fault", "stopping")


class Rows:
    """The telemetry columns of one block, preallocated; the cycle writes one row per tick."""

    __slots__ = ("block", "cols", "n")

    def __init__(self, block: int) -> None:
        self.block = int(block)
        self.cols: dict[str, list] = {name: [0.0] * block for name in FLOAT_COLUMNS}
        self.cols.update({name: [0] * block for name in INT_COLUMNS})
        self.n = 0  # rows written in the present block

    def full(self) -> bool:
        return self.n >= self.block


class ControllerSlot:
    """The controllers by protocol name (``irc``, ``mrairc``), the active one, and the bumpless switch."""

    def __init__(self, controllers: dict, initial: str) -> None:
        self.by_name = dict(controllers)
        self.adaptive = next((c for c in self.by_name.values() if c.adaptive), None)
        self._active = self.by_name[initial]
        self._override = None  # a stand-in driving the loop for a while (the live identification)

    @property
    def active(self):
        return self._override if self._override is not None else self._active

    @property
    def selected(self):
        """The controller that runs when no stand-in does."""
        return self._active

    def override(self, ctrl) -> None:
        """A stand-in (``service.identify.IdentController``) drives the loop until ``override(None)``."""
        self._override = ctrl

    def switch(self, name: str):
        """Make ``name`` active; it continues from the old one's states (take_over). Returns the old one."""
        new, old = self.by_name[name], self._active
        if new is not old:
            new.take_over(old)
            self._active = new
        return old

    def reset(self, y_um: float, u_v: float, y_d_um: float) -> None:
        for c in self.by_name.values():
            c.reset(y_um, u_v, y_d_um)

    @property
    def law(self) -> str | None:
        return None if self.adaptive is None else self.adaptive.law

    def gains(self) -> dict:
        """The gains as status and stats report them (the active controller's kd, kt; the adaptive law's)."""
        c, m = self.active, self.adaptive
        d = {"kd": c.kd, "kt": c.kt}
        if m is not None:
            d.update(gamma_d=m.p.gamma_d, gamma_t=m.p.gamma_t, adapting=m.adapting, law=m.law)
            d.update(m.status_fields())
        return d


class Cycle:
    __slots__ = ("hal", "ctrls", "player", "faults", "log", "rows", "safe_u", "ramp_n", "ts_s", "clock_s", "emit",
                 "state", "seq", "y", "u", "stop_done", "stop_reason", "_stop_k", "_stop_u0", "_read", "_write",
                 "tick", "ctrl")

    def __init__(self, hal, ctrls: ControllerSlot, player: Player, faults: FaultMonitor, rows: Rows, *,
                 safe_u_v: float, ramp_to_safe_samples: int, ts_s: float, clock_s=None, emit=None) -> None:
        self.hal = hal
        self.ctrls = ctrls
        self.player = player
        self.faults = faults
        self.log = FaultLog()
        self.rows = rows
        self.safe_u = float(safe_u_v)
        self.ramp_n = max(1, int(ramp_to_safe_samples))
        self.ts_s = float(ts_s)
        self.clock_s = clock_s or (lambda: 0.0)  # time since the loop started, for fault records
        self.emit = emit or (lambda ev: None)
        self.state = RUN
        self.seq = 0  # telemetry sequence number of the next row (counts ticks)
        self.y = math.nan  # last measurement
        self.u = float(safe_u_v)  # last drive written
        self.stop_done = False
        self.stop_reason: str | None = None
        self._stop_k = 0
        self._stop_u0 = 0.0
        self._read = hal.read
        self._write = hal.write
        self.tick = None  # built by bind(): tick(t_s), RT path
        self.bind()

    def bind(self) -> None:
        """(Re)build ``tick`` around the active controller (after a switch): the collaborators and the telemetry
        columns are bound into the function once, as fast locals, instead of looked up every tick."""
        self.ctrl = self.ctrls.active
        self.tick = self._make_tick()

    def start(self, y_um: float, u_v: float) -> None:
        """Hold the measured position, continuing from the drive ``u_v`` (bumpless start)."""
        self.ctrls.reset(y_um, u_v, y_um)
        self.player.hold(y_um)
        self.faults.reset(y_um, u_v)
        self.y, self.u = y_um, u_v

    # ---- the tick (RT path) ---------------------------------------------------------------------------------------
    def _make_tick(self):
        c = self.ctrl
        cols = self.rows.cols
        player = self.player

        def tick(t_s: float, self=self, rows=self.rows, c=c, update=c.update, read=self._read, write=self._write,
                 next_ref=player.next, player=player, pre=self.faults.check_pre, post=self.faults.check_post,
                 c_t=cols["t"], c_yd=cols["y_d"], c_y=cols["y"], c_u=cols["u"], c_ym1=cols["y_m1"],
                 c_ym2=cols["y_m2"], c_kd=cols["kd"], c_kt=cols["kt"], c_e1=cols["eps1"], c_e2=cols["eps2"],
                 c_err=cols["e2"], c_seg=cols["seg"], c_scan=cols["scan"], nan=math.nan) -> None:
            """RT path. One sample at loop time ``t_s``."""
            y = nan
            st = self.state
            try:
                y = read()
                if st == RUN:
                    r = next_ref(y)
                    code = pre(y, r, self.u)
                    if not code:
                        u = update(y, r)
                        code = post(c.e2, c.kd, c.kt, u, c.saturated)
                        seg = player.seg
                    if code:
                        u = self._fault(self.faults.describe(code, y, r, self.u, c.e2, c.kd, c.kt), y,
                                        self.faults.cause(code, y))
                        seg = SEG_FAULT
                    write(u)
                elif st == FAULT:
                    r = player.ref
                    u = self.safe_u
                    write(u)
                    seg = SEG_FAULT
                else:
                    r = player.ref
                    u = self._stop_step(y)
                    write(u)
                    seg = SEG_STOPPING
            except Exception as e:  # noqa: BLE001 - anything in the cycle: fault, output to safe
                r = player.ref
                u = self.safe_u
                seg = SEG_FAULT
                if st == FAULT:  # already in fault (e.g. a read that keeps failing): no new fault; still write
                    self.log.errors_in_fault += 1  # the safe value (it is, and it feeds an output watchdog)
                    try:
                        write(u)
                    except Exception:  # noqa: BLE001, S110 - the driver's safe state holds the output
                        pass
                else:
                    u = self._fault(f"exception in the cycle: {type(e).__name__}: {e}", y,
                                    getattr(e, "fault_cause", "exception"))
                    if st == STOPPING:
                        self.stop_done = True
            self.y = y
            self.u = u
            i = rows.n
            c_t[i] = t_s
            c_yd[i] = r
            c_y[i] = y
            c_u[i] = u
            c_ym1[i] = c.y_m1
            c_ym2[i] = c.y_m2
            c_kd[i] = c.kd
            c_kt[i] = c.kt
            c_e1[i] = c.eps1
            c_e2[i] = c.eps2
            c_err[i] = c.e2
            c_seg[i] = seg
            c_scan[i] = player.scan_col
            rows.n = i + 1
            self.seq += 1

        return tick

    def _stop_step(self, y: float) -> float:
        """RT path. The next value of the raised-cosine ramp to the safe value (the safe value at once when the
        measurement leaves the window)."""
        k = self._stop_k + 1
        self._stop_k = k
        n = self.ramp_n
        if k >= n or not (self.faults.lo <= y <= self.faults.hi):
            self.stop_done = True
            return self.safe_u
        u0 = self._stop_u0
        return u0 + (self.safe_u - u0) * (0.5 - 0.5 * math.cos(math.pi * k / n))

    # ---- state changes (rare: allocation allowed) -----------------------------------------------------------------
    def _fault(self, reason: str, y: float, cause: str = "exception") -> float:
        """Fault: output to the safe value at once, any trajectory aborted, the fault recorded and emitted.
        Returns the value to write. ``cause``: the check's short name (``faults.CAUSES``), ``exception`` or an
        exception's own ``fault_cause``; ``reason`` says it in words."""
        self.state = FAULT
        rec = {"reason": reason, "cause": cause, "seq": self.seq, "y_um": y, "u_v": self.u,
               "y_d_um": self.player.ref, "t_s": self.clock_s()}
        self.log.enter(rec)
        try:
            self.hal.safe_state()
        except Exception:  # noqa: BLE001, S110 - nothing more to do; the next writes are the safe value
            pass
        self.player.abort("fault: " + reason, self.seq)
        self.emit({"event": "fault", **rec, "safe_u_v": self.safe_u})
        return self.safe_u

    def reset_fault(self) -> dict:
        """Leave the fault state (the caller checked the measurement is back inside the window): the controllers
        restart bumplessly from the safe output, holding the measured position."""
        y = self.y
        old = self.log.clear(self.clock_s(), self.seq)
        self.ctrls.reset(y, self.safe_u, y)
        self.player.hold(y)
        self.faults.reset(y, self.safe_u)
        self.state = RUN
        self.emit({"event": "fault_cleared", "reason": None if old is None else old["reason"],
                   "cause": None if old is None else old.get("cause"), "seq": self.seq, "y_um": y,
                   "t_s": self.clock_s()})
        return old

    def begin_stop(self, reason: str) -> None:
        """Ramp the drive to the safe value, then stop (``stop_done``)."""
        self.player.abort("shutdown", self.seq)
        self.stop_reason = reason
        self._stop_u0 = self.u if self.state == RUN else self.safe_u
        self._stop_k = 0
        self.state = STOPPING
        self.emit({"event": "stopping", "reason": reason, "seq": self.seq, "u_v": self.u,
                   "ramp_s": self.ramp_n * self.ts_s})

    def stop_now(self) -> None:
        """A second signal during the ramp: straight to the safe value."""
        self._stop_k = self.ramp_n

    @property
    def state_name(self) -> str:
        return STATE_NAMES[self.state]

    @property
    def mode(self) -> str:
        if self.state == FAULT:
            return "fault"
        if self.state == STOPPING:
            return "stopping"
        return self.player.mode
