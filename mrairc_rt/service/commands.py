"""The command service: one handler per command of the protocol (docs/protocol.md, "Commands"), sans-I/O.

``handle(body)`` takes a request's body frames and returns the reply (a dict, or already-encoded bytes), or a
generator to be stepped in spare time that returns it (``status`` is built in budget-checked steps). It
never raises and never changes state on error. The handlers reach the loop only through the parts they are
given (the cycle and what it holds: controllers, player, HAL, faults; the timing statistics), so they are
unit-tested without sockets. Adding a command: its spec in ``protocol/commands.py``, its ``_cmd_<name>``
handler here, a test (DEVELOPERS.md).
"""

from __future__ import annotations

import dataclasses
import os

from hal.base import CAP_FAULT_INJECTION, CAP_TRUE_LOAD
from mrairc_rt import protocol as proto
from mrairc_rt.control.trajectory import MAX_TRAJECTORY_S, plan_move, plan_scan
from mrairc_rt.protocol import ProtocolError
from mrairc_rt.service.auth import Peer
from mrairc_rt.service.cycle import Cycle
from mrairc_rt.service.lease import Lease
from mrairc_rt.service.timing import TimingStats


class Deferred:
    """A reply that comes later (the live identification's): ``poll()`` returns None until it is ready, then the
    reply. The command socket keeps at most ``cmdsock.MAX_DEFERRED`` of them; others are answered meanwhile."""

    __slots__ = ("poll",)

    def __init__(self, poll) -> None:
        self.poll = poll


class CommandService:
    def __init__(self, cycle: Cycle, timing: TimingStats, bounds: proto.Bounds, *, max_request_bytes: int,
                 static: dict | None = None, live=None, cfg=None, lease: Lease | None = None) -> None:
        self.cycle = cycle
        #: the control lease when authentication is on (None: every client may command, there are no roles)
        self.lease = lease
        self.peer: Peer | None = None  # who sent the request being handled (None: authentication off)
        self.cfg = cfg  # the daemon's validated configuration (``config``)
        self.timing = timing
        self.bounds = bounds
        self.max_req = int(max_request_bytes)
        self.static = dict(static or {})  # the fixed part of status (version, pid, driver, rt steps, ...)
        self._static_packed = proto.pack_map_items(self.static) if self.static else (b"", 0)
        self.live = live or (lambda: {})  # the daemon's own live status fields (telemetry, commands, ...)
        self.saturation = None  # service.faults.SaturationMonitor (the daemon sets it)
        self.ident = None  # service.identify.IdentJobs (the daemon sets it)
        self.shutdown_requested = False
        self.handled = 0
        self.errors = 0
        self._handlers = {name: getattr(self, "_cmd_" + name) for name in proto.COMMANDS}

    def set_static(self, static: dict) -> None:
        self.static = dict(static)
        self._static_packed = proto.pack_map_items(self.static)

    # ---- dispatch --------------------------------------------------------------------------------------------
    def handle(self, body: list, peer: Peer | None = None):
        """One request (its body frames) -> reply dict, encoded bytes, or a generator returning either.
        ``peer``: who sent it (the command socket maps the connection's ZAP User-Id to it); None when
        authentication is off. With a peer, an observer may send only ``proto.OBSERVER_COMMANDS``, and an
        operator's mutating command needs the control lease (taken or renewed when it succeeds)."""
        self.handled += 1
        self.peer = peer
        cmd = None
        try:
            if len(body) != 1:
                raise ProtocolError(f"a request must be exactly one frame (got {len(body)})")
            cmd, params = proto.decode_request(body[0], self.max_req)
            if peer is None and self.lease is not None:
                raise ProtocolError(f"{cmd}: unauthenticated connection")  # cannot happen: ZAP refused it
            if peer is not None and cmd in proto.SPEC:
                proto.check_role(cmd, peer.role)
            p = proto.validate(cmd, params, self.bounds)
            cy = self.cycle
            active = cy.log.active
            proto.check_state(cmd, cy.state_name, cy.player.scan is not None, active["reason"] if active else None,
                              self.ident is not None and self.ident.active)
            lease = self.lease if peer is not None and cmd not in proto.LEASE_FREE else None
            if lease is not None:
                lease.check(peer, cmd)
            reply = self._handlers[cmd](p)
            if lease is not None:  # succeeded: the lease is the holder's for lease_s more (+ its trajectory)
                lease.take(peer, extra_s=reply.get("duration_s", 0.0) if isinstance(reply, dict) else 0.0)
            return reply
        except ProtocolError as e:
            self.errors += 1
            return proto.error_reply(str(e), cmd)
        except (ValueError, TypeError) as e:
            self.errors += 1
            return proto.error_reply(f"{cmd}: {e}", cmd)
        except Exception as e:  # noqa: BLE001 - a bug in a handler must not kill the loop
            self.errors += 1
            return proto.error_reply(f"{cmd}: internal error: {type(e).__name__}: {e}", cmd)

    # ---- helpers ---------------------------------------------------------------------------------------------------
    def true_load(self) -> float | None:
        hal = self.cycle.hal
        return hal.true_load_g() if CAP_TRUE_LOAD in hal.capabilities else None

    def _gains(self) -> dict:
        return self.cycle.ctrls.gains()

    def _check_duration(self, cmd: str, plan) -> None:
        if plan.duration_s > MAX_TRAJECTORY_S:
            raise ProtocolError(f"{cmd}: the trajectory (approach ramp {plan.n_ramp * plan.ts_s:.6g} s + hold + "
                                f"raster) lasts {plan.duration_s:.6g} s, more than the limit of "
                                f"{MAX_TRAJECTORY_S:g} s; use a faster ramp_um_s or a shorter scan")

    # ---- status -----------------------------------------------------------------------------------------------------
    def _status_fields(self, timing: dict, peer: Peer | None = None) -> dict:
        """The changing part of the status map (``peer``: who asked)."""
        cy = self.cycle
        c = cy.ctrl
        pl = cy.player
        sc, ls = pl.scan, pl.last_scan
        d = proto.ok_reply("status")
        d.update(
            state=cy.state_name, mode=cy.mode, fault=cy.log.active, controller=c.name, y_um=cy.y, y_d_um=pl.ref,
            u_v=cy.u, saturated=c.saturated, load_g=self.true_load(), seq=cy.seq,
            scan=None if sc is None else {k: sc[k] for k in ("scan_id", "state", "params")},
            last_scan=None if ls is None else {k: ls.get(k) for k in ("scan_id", "state", "metrics", "controller_end",
                                                                     "load_g")},
            hal=cy.hal.info(), timing=timing, faults=cy.log.as_status(),
            saturation=None if self.saturation is None else self.saturation.as_status(),
            identify=None if self.ident is None else self.ident.as_status(),
            last_identify=None if self.ident is None else self.ident.last,
            control=None if self.lease is None else self.lease.status(),
            peer=None if peer is None else {"role": peer.role, "user_id": peer.user_id, "name": peer.name})
        d.update(self.live())
        d.update(self._gains())
        return d

    def _cmd_status(self, p: dict):
        """Answered at once (timing percentiles from the spare-time cache); ``fresh`` recomputes the percentiles
        first and ``histograms`` adds the raw bins, both over a few ticks."""
        if not (p.get("fresh") or p.get("histograms")):
            return self._status_quick(bool(p.get("stall_log")), self.peer)
        return self._status_full(p, self.peer)

    def _status_quick(self, stall_log: bool, peer: Peer | None = None):
        """Steps (each ~10-40 us, budget-checked): a stale cache entry recomputed, one per step; the map from the
        live fields and the cached percentiles; its encoding (the fixed part pre-packed)."""
        t = self.timing
        for name, h in t.stale(t.clock()):
            t.refresh(name, h)
            yield
        d = self._status_fields(t.timing_now(), peer)
        if stall_log:
            d["stall_log"] = t.stall_log()
        yield
        return proto.join_map_items(*self._static_packed, d)

    def _status_full(self, p: dict, peer: Peer | None = None):
        timing = yield from self.timing.timing_gen()
        d = dict(self.static)
        d.update(self._status_fields(timing, peer))
        if p.get("stall_log"):
            d["stall_log"] = self.timing.stall_log()
        if p.get("histograms"):
            yield
            h = self.timing.histograms()
            # [lower edge ns, count] pairs: msgpack maps with integer keys would need strict_map_key=False
            d["histograms"] = {"late_ns": [[k, v] for k, v in h["late_ns"].items()], "bin_ns": h["bin_ns"],
                               "compute_ns": [[k, v] for k, v in h["compute_ns"].items()]}
        return d

    # ---- controllers -----------------------------------------------------------------------------------------------
    def _cmd_set_controller(self, p: dict) -> dict:
        cy = self.cycle
        old = cy.ctrls.switch(p["controller"])
        new = cy.ctrls.active
        if new is old:
            return proto.ok_reply("set_controller", controller=new.name, changed=False, **self._gains())
        cy.bind()
        return proto.ok_reply("set_controller", controller=new.name, changed=True, previous=old.name,
                              **self._gains())

    def _cmd_set_gains(self, p: dict) -> dict:
        ctrls = self.cycle.ctrls
        m = ctrls.adaptive
        newp = None
        g = {k: p[k] for k in ("gamma_d", "gamma_t") if k in p}
        if g:
            if m is None:
                raise ProtocolError("set_gains: no adaptive controller is configured (gamma_d, gamma_t)")
            newp = dataclasses.replace(m.p, **g)  # validates (raises ValueError with a message)
        if "kd" in p or "kt" in p:
            ctrls.active.set_gains(kd=p.get("kd"), kt=p.get("kt"))  # validates, then assigns both
        if newp is not None:
            m.p = newp
        return proto.ok_reply("set_gains", controller=ctrls.active.name, **self._gains())

    def _cmd_adapt(self, p: dict) -> dict:
        ctrls = self.cycle.ctrls
        m = ctrls.adaptive
        if m is None:
            raise ProtocolError("adapt: no adaptive controller is configured")
        mode = p["mode"]
        if mode == "reset":
            m.reset_gains()
        else:
            m.adapting = mode == "run"
        return proto.ok_reply("adapt", mode=mode, active=ctrls.active is m, **self._gains())

    # ---- trajectories ---------------------------------------------------------------------------------------------
    def _cmd_set_setpoint(self, p: dict) -> dict:
        cy = self.cycle
        plan = plan_move(cy.player.ref, p["y_um"], p["ramp_um_s"], self.bounds.ts_s)
        self._check_duration("set_setpoint", plan)
        cy.player.abort("replaced by a new setpoint", cy.seq)  # the reference stays where it is
        cy.player.move(plan)
        w = self.bounds.reach_warning("set_setpoint", p["y_um"], p["y_um"])
        return proto.ok_reply("set_setpoint", y_um=p["y_um"], from_um=plan.y0, ramp_um_s=p["ramp_um_s"],
                              duration_s=plan.duration_s, samples=plan.n, warnings=[w] if w else [])

    def _cmd_start_scan(self, p: dict) -> dict:
        cy = self.cycle
        plan = plan_scan(cy.player.ref, p["offset_um"], p["freq_hz"], p["amplitude_um"], p["periods"], p["hold_s"],
                         p["ramp_um_s"], self.bounds.ts_s)
        self._check_duration("start_scan", plan)
        cy.player.abort("replaced by a scan", cy.seq)
        for c in cy.ctrls.by_name.values():  # e.g. the MMST law schedules its gains by scan frequency
            c.on_scan(p["freq_hz"])
        c = cy.ctrl
        sat0 = 0 if self.saturation is None else self.saturation.samples
        sc = cy.player.start_scan(plan, p, cy.seq, {"controller_start": c.name, "kd_start": c.kd, "kt_start": c.kt,
                                                    "load_g_start": self.true_load(), "saturated_at_start": sat0})
        half = 0.5 * p["amplitude_um"]
        w = self.bounds.reach_warning("start_scan", p["offset_um"] - half, p["offset_um"] + half)
        return proto.ok_reply("start_scan", scan_id=sc["scan_id"], params=p, samples=plan.n, n_ramp=plan.n_ramp,
                              n_hold=plan.n_hold, n_scan=plan.n_scan, duration_s=plan.duration_s, from_um=plan.y0,
                              warnings=[w] if w else [])

    def _cmd_stop(self, p: dict) -> dict:
        cy = self.cycle
        what = cy.player.abort("stop command", cy.seq)
        if self.ident is not None and self.ident.abort("stop command"):
            what = "identify"
        return proto.ok_reply("stop", stopped=what, y_d_um=cy.player.ref)

    def _cmd_identify(self, p: dict):
        """Identify the stage where it is (the live ``identify``, service/identify.py); the reply comes with the
        fit, after the session (a few seconds)."""
        cy = self.cycle
        if self.ident is None:
            raise ProtocolError("identify: not available in this service")
        if cy.player.busy:
            raise ProtocolError("identify: a move is running; wait for it or send stop")
        load = p.get("load_g")
        if load is None:
            load = self.true_load()
        if load is None:
            load = float(cy.ctrls.gains().get("load_est_g") or 0.0)
        jid = self.ident.start(load)
        ident = self.ident

        def poll():
            if ident.active and ident.job_id == jid:
                return None
            r = ident.result or {"error": "no result"}
            if "error" in r:
                return proto.error_reply(f"identify: {r['error']}", "identify")
            return proto.ok_reply("identify", id=jid, load_g=load, result=r)

        return Deferred(poll)

    # ---- the stage and the loop -----------------------------------------------------------------------------------
    def _cmd_set_load(self, p: dict) -> dict:
        self.cycle.hal.set_load(p["load_g"])  # validated: the driver declares CAP_SETTABLE_LOAD (protocol.Bounds)
        return proto.ok_reply("set_load", load_g=self.true_load())

    def _cmd_reset_fault(self, p: dict) -> dict:
        cy = self.cycle
        y = cy.y
        lo, hi = cy.faults.lo, cy.faults.hi
        if not (lo <= y <= hi):
            raise ProtocolError(f"reset_fault: the measurement y={y!r} um is still outside [{lo:g}, {hi:g}] um")
        old = cy.reset_fault()
        return proto.ok_reply("reset_fault", cleared=old, y_um=y)

    def _cmd_inject_fault(self, p: dict) -> dict:
        """An emulated fault from the next tick on (hal/inject.py); a ``fault_injected`` event says so. Whether it
        trips the loop is the fault checks' business: the reply only says what was injected."""
        cy = self.cycle
        hal = cy.hal
        if CAP_FAULT_INJECTION not in hal.capabilities:
            board = hal.info().get("board")
            on = f"driver {self.bounds.driver!r}" + (f" (board {board!r})" if board else "")
            raise ProtocolError(f"inject_fault: {on} cannot inject faults (it does not declare the 'fault_injection' "
                                f"capability; the SIL driver and the emulated dSPACE board do)")
        kind = p["kind"]
        if kind not in hal.injection_kinds:
            raise ProtocolError(f"inject_fault: kind {kind!r} cannot be injected on driver {self.bounds.driver!r} "
                                f"(it can inject: {', '.join(hal.injection_kinds)})")
        info = hal.inject_fault(kind, p["duration_s"], p.get("value"))  # ValueError: a message for the client
        ev = {"event": "fault_injected", "seq": cy.seq, "t_s": cy.clock_s()}
        ev.update(info)
        cy.emit(ev)
        return proto.ok_reply("inject_fault", seq=cy.seq, injection=info)

    def _cmd_reset_stats(self, p: dict) -> dict:
        self.timing.reset()
        return proto.ok_reply("reset_stats")

    def _cmd_config(self, p: dict) -> dict:
        """The daemon's whole validated configuration (as JSON-able values), e.g. for a recording's metadata."""
        if self.cfg is None:
            raise ProtocolError("config: this service was built without its configuration")
        return proto.ok_reply("config", config=self.cfg.model_dump(mode="json"))

    def _cmd_lease(self, p: dict) -> dict:
        """Take the control lease, or renew it (operators; refused while another operator holds it)."""
        if self.lease is None:
            return proto.ok_reply("lease", control=None, note="authentication is off: no lease is needed")
        self.lease.check(self.peer, "lease")
        self.lease.take(self.peer)
        return proto.ok_reply("lease", control=self.lease.status())

    def _cmd_release(self, p: dict) -> dict:
        """Give the control lease back (refused when another operator holds it)."""
        if self.lease is None:
            return proto.ok_reply("release", released=False, control=None,
                                  note="authentication is off: no lease is needed")
        released = self.lease.release(self.peer)
        return proto.ok_reply("release", released=released, control=self.lease.status())

    def _cmd_shutdown(self, p: dict) -> dict:
        self.shutdown_requested = True
        return proto.ok_reply("shutdown", ramp_to_safe_s=self.cycle.ramp_n * self.cycle.ts_s)


def static_status(cfg, driver: str, rt_steps: list, endpoints: dict, bounds: proto.Bounds,
                  warnings: tuple = ()) -> dict:
    """The parts of status that do not change once the loop runs (packed once); ``warnings``: start-up warnings
    besides the real-time steps' (e.g. an unauthenticated non-loopback bind)."""
    return dict(version=proto.PROTOCOL_VERSION, pid=os.getpid(), driver=driver, rt=[s.as_dict() for s in rt_steps],
                warnings=list(warnings) + [s.warning for s in rt_steps if s.warning], endpoints=endpoints,
                rate_hz=cfg.loop.rate_hz,
                safe_u_v=float(cfg.hal.safe_u_v), ramp_um_s=bounds.ramp_um_s,
                y_fault_um=[float(cfg.loop.y_fault_min_um), float(cfg.loop.y_fault_max_um)])
