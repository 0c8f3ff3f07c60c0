"""The live ``identify`` command: the paper's Step 1 on the running daemon (docs/protocol.md, ``identify``).

1. ``start`` (command time): the helper process plans the session (the excitation's table, the operating point,
   the stroke guard: ``ident.identify.prepare_session``), so the loop never computes it;
2. when the plan comes back (spare time), the session is rebuilt (``session_from_spec``: a copy of the table,
   the buffers; a one-off step of a few ms) and takes over from the active controller: ``IdentController``
   drives the loop with ``session.step`` (RT path) while the cycle's fault checks go on; the reference holds;
3. progress goes out as ``identify_progress`` events (each phase and every 10 %) and in ``status.identify``;
4. when the session has ramped the drive back, the controllers resume bumplessly from the measured position
   and the drive (``reset``), and the helper fits the recording (``finish_recording``: H1, Eq. 1, modal fit);
5. the result goes into the command's reply, an ``identify_finished`` event and ``status.last_identify``.

``stop`` aborts (the session ramps back at once), so do a fault, a shutdown or a helper that fails or times
out: an ``identify_aborted`` event and an error reply.
"""

from __future__ import annotations

import time

from mrairc_rt.protocol import ProtocolError

PLAN_TIMEOUT_S = 30.0
FIT_TIMEOUT_S = 120.0


class IdentController:
    """Stands in for the controller while a session drives the loop: ``update`` is the session's step. It keeps
    the controller interface (the telemetry columns: gains 0, reference models = the measurement)."""

    name = "identify"
    law = None
    adaptive = False
    status_keys: tuple[str, ...] = ()
    __slots__ = ("_step", "u", "kd", "kt", "y_m1", "y_m2", "eps1", "eps2", "e2", "saturated")

    def __init__(self, session) -> None:
        self._step = session.step
        self.u = 0.0
        self.kd = self.kt = 0.0
        self.y_m1 = self.y_m2 = 0.0
        self.eps1 = self.eps2 = self.e2 = 0.0
        self.saturated = False

    def update(self, y_um: float, y_d_um: float) -> float:
        """RT path. The session's drive for this sample."""
        u = self._step(y_um)
        self.u = u
        self.y_m1 = y_um
        self.y_m2 = y_um
        return u

    def status_fields(self) -> dict:
        return {}

    def on_scan(self, freq_hz: float) -> None:
        raise ProtocolError("identification running")


class IdentJobs:
    def __init__(self, cycle, worker, emit, config: dict, cfg, clock=time.monotonic) -> None:
        self.cycle = cycle
        self.worker = worker
        self.emit = emit
        self.config = config  # the daemon's configuration as JSON (the helper validates it again)
        self.cfg = cfg
        self.clock = clock
        self.state = "idle"  # idle | planning | running | ending | fitting
        self.job_id = 0
        self.load_g = 0.0
        self.session = None
        self.notes: dict = {}
        self.spec: dict | None = None
        self.result: dict | None = None  # the outcome of the last run: the fit, or {"error": ...}
        self.last: dict | None = None
        self._since = 0.0
        self._unsent: tuple | dict | None = None  # a job the helper could not take yet (not connected, busy)
        self._next_pct = 0.1
        self._phase = ""

    @property
    def active(self) -> bool:
        return self.state != "idle"

    # ---- command time ------------------------------------------------------------------------------------------
    def start(self, load_g: float) -> int:
        if self.active:
            raise ProtocolError("identify: an identification is already running")
        if not self.worker.alive:
            raise ProtocolError("identify: the helper process is not running (status.metrics_worker)")
        self.job_id += 1
        self.load_g = float(load_g)
        self.result = None
        self._unsent = {"job": "ident_prepare", "id": self.job_id, "config": self.config, "load_g": self.load_g}
        self._submit()
        self.state = "planning"
        self._since = self.clock()
        self.emit({"event": "identify_started", "id": self.job_id, "load_g": self.load_g})
        return self.job_id

    def abort(self, why: str) -> bool:
        """Stop: a running session ramps back at once (and finishes as aborted); planning/fitting are dropped."""
        if self.state == "running":
            self.session.abort(why)
            return True
        if self.state in ("planning", "fitting"):
            self._fail(why)
            return True
        return False

    # ---- spare time ----------------------------------------------------------------------------------------------
    def step(self) -> None:
        """Every tick's spare time while active: progress, the end of the session, timeouts."""
        st = self.state
        if st == "running":
            cy = self.cycle
            if cy.state_name != "run":  # a fault (or a stop of the daemon) ended it: the cycle holds the safe value
                self._restore(resume=False)
                self._fail(f"the loop left run ({cy.state_name})")
                return
            s = self.session
            ph = s.phase_name
            if ph != self._phase or s.progress >= self._next_pct:
                self._phase = ph
                while s.progress >= self._next_pct:
                    self._next_pct += 0.1
                self.emit({"event": "identify_progress", "id": self.job_id, "phase": ph,
                           "progress": round(s.progress, 3)})
            if s.done:
                self._session_done()
        elif st in ("planning", "fitting"):
            if self._unsent is not None:
                self._submit()
            if self.clock() - self._since > (PLAN_TIMEOUT_S if st == "planning" else FIT_TIMEOUT_S):
                self._fail(f"the helper process did not answer ({st})")

    def _submit(self) -> None:
        job = self._unsent
        meta, frames = (job, ()) if isinstance(job, dict) else job
        if self.worker.submit(meta, *frames):
            self._unsent = None

    def on_reply(self, d: dict) -> None:
        """A reply from the helper for this job."""
        if d.get("id") != self.job_id or not self.active:
            return
        if "error" in d or not isinstance(d.get("spec" if self.state == "planning" else "result"), dict):
            self._fail(f"helper: {d.get('error', 'malformed reply')}")
        elif self.state == "planning" and d.get("job") == "ident_prepare":
            self._install(d["spec"])
        elif self.state == "fitting" and d.get("job") == "ident_fit":
            self._finished(d["result"])

    def _install(self, spec: dict) -> None:
        from mrairc_rt.ident.identify import session_from_spec  # noqa: PLC0415

        cy = self.cycle
        if cy.state_name != "run" or cy.player.busy or cy.player.scan is not None:
            self._fail("the loop is no longer holding (a fault, a move or a scan)")
            return
        try:
            s = session_from_spec(self.cfg, spec)
        except (ValueError, KeyError, TypeError) as e:
            self._fail(f"bad plan from the helper: {e}")
            return
        self.session, self.spec = s, spec
        self.notes = spec.get("notes") or {}
        s.start(cy.y, cy.u)
        cy.ctrls.override(IdentController(s))
        cy.bind()
        self.state = "running"
        self._phase = ""
        self._next_pct = 0.1

    def _restore(self, resume: bool) -> None:
        cy = self.cycle
        cy.ctrls.override(None)
        if resume:  # bumpless: hold the measured position, continuing from the drive the session ramped back to
            cy.ctrls.reset(cy.y, cy.u, cy.y)
            cy.player.hold(cy.y)
        cy.bind()

    def _session_done(self) -> None:
        s = self.session
        self._restore(resume=True)
        self.state = "ending"
        rec = s.recording(self.cfg.loop.compute_delay_samples, load_g=self.load_g)
        if rec.aborted:
            self._fail(f"session aborted ({rec.aborted})")
            return
        meta = {"job": "ident_fit", "id": self.job_id, "config": self.config, "load_g": self.load_g,
                "notes": self.notes,
                "recording": {"ts_s": rec.ts_s, "excitation": rec.excitation, "closed_loop": rec.closed_loop,
                              "u0_v": rec.u0_v, "delay_samples": rec.delay_samples, "aborted": rec.aborted,
                              "clamped": rec.clamped, "stage_time_s": rec.stage_time_s, "meta": rec.meta}}
        self._unsent = (meta, (rec.u.tobytes(), rec.y.tobytes(), rec.r.tobytes()))
        self._submit()
        self.state = "fitting"
        self._since = self.clock()

    def _finished(self, result: dict) -> None:
        self.result = result
        self.last = {"id": self.job_id, "load_g": self.load_g, "result": result}
        self.state = "idle"
        self.session = None
        self.emit({"event": "identify_finished", "id": self.job_id, "load_g": self.load_g, "result": result})

    def _fail(self, why: str) -> None:
        if self.state == "running":
            self._restore(resume=self.cycle.state_name == "run")
        self.result = {"error": why}
        self.last = {"id": self.job_id, "load_g": self.load_g, "error": why}
        self.state = "idle"
        self.session = None
        self.emit({"event": "identify_aborted", "id": self.job_id, "load_g": self.load_g, "reason": why})

    def as_status(self) -> dict:
        s = self.session
        return {"state": self.state, "id": self.job_id if self.active else None,
                "load_g": self.load_g if self.active else None,
                "phase": s.phase_name if (s is not None and self.state == "running") else None,
                "progress": round(s.progress, 3) if (s is not None and self.state == "running") else None}
