"""Spare time: the work done between a tick and the next deadline, in priority order, each job only when
enough of the period is left (forced after ``STARVE_TICKS`` ticks of waiting, so that nothing starves on a
loaded machine):

    1. a full telemetry block is packed and sent;
    2. a trajectory that ended: a scan's partial block flushed, its samples handed to the metrics worker;
    3. a signal: the ramp to the safe value begins (a second one: straight to the safe value);
    4. one queued event;
    0. the drive's saturation (an event when it starts and ends);
    5. with authentication on, CURVE handshakes waiting for ZAP (``zapsock``): answered while the budget
       allows, up to ``MAX_ZAP_PER_TICK`` (one ZMQ_EVENTS call when none waits);
    6. commands, looked for after every tick (~1 us): received, handled and answered while the budget
       allows, up to ``MAX_CMDS_PER_TICK``; a multi-step reply (status) goes on step by step;
    7. results from the helper process (every 128 ticks): scan metrics, the live identification's plan and fit;
       the identification's progress (every tick while one runs); deferred replies that are ready;
    8. one histogram's percentiles re-summarised into the cache;
    9. the stats topic (about once a second);
    10. a young-generation gc collection when garbage has accumulated (every 1024 ticks).
"""

from __future__ import annotations

import gc
import time

from mrairc_rt.service.commands import Deferred

STARVE_TICKS = 2000  # budgeted work is forced after waiting this many ticks
MAX_CMDS_PER_TICK = 4
MAX_ZAP_PER_TICK = 4
STATS_PERIOD_NS = 1_000_000_000
GC_YOUNG_THRESHOLD = 5000


class SpareTime:
    def __init__(self, period_ns: int, *, publisher, cycle, commands, cmdsock, timing, scans, saturation,
                 helper=None, ident=None, clk=time.perf_counter_ns, stats=None, zap=None) -> None:
        p = period_ns
        self.cmd_budget = min(70_000, int(0.7 * p))  # start a job only with at least this much time left
        self.step_budget = min(50_000, int(0.5 * p))
        self.gc_budget = min(40_000, int(0.4 * p))
        self.event_budget = min(20_000, int(0.2 * p))
        self.pub = publisher
        self.cycle = cycle
        self.commands = commands
        self.cmdsock = cmdsock
        self.zap = zap  # zapsock.ZapSocket, or None (authentication off)
        self._zap_wait = 0
        self.timing = timing
        self.scans = scans  # service.scans.ScanResults: metrics jobs and their events
        self.saturation = saturation  # service.faults.SaturationMonitor
        self.helper = helper  # service.metrics_helper.MetricsWorker: replies routed by job
        self.ident = ident  # service.identify.IdentJobs
        self.stats = stats or (lambda: {})
        self.clk = clk
        self.signal = 0  # set by the signal handler
        self.cmd_ran = False  # the last spare time ran a command step (overruns after it are counted apart)
        self._cmd_wait = 0
        self._stats_due = False
        self._stats_wait = 0
        self._next_stats = 0
        self.gc_young_runs = 0
        self.pct_step_ns = 0

    def start(self, t0_ns: int) -> None:
        self._next_stats = t0_ns + STATS_PERIOD_NS
        self.timing.pct_next_ns = t0_ns
        self.pct_step_ns = 20_000_000 // len(self.timing.hists)

    def run(self, t1: int, deadline: int) -> None:
        """Everything due, in order, before ``deadline`` (perf_counter_ns); ``t1``: the end of the tick."""
        clk = self.clk
        cy = self.cycle
        self.cmd_ran = False
        c = cy.ctrl
        if c.saturated or self.saturation.active:
            self.saturation.observe(c.saturated, cy.u, cy.y, cy.player.ref)
        if cy.rows.full():
            self.flush()
        if cy.player.done:
            self.scans.trajectory_ended()
        if self.signal:
            self._on_signal()
        if self.pub.events and deadline - clk() > self.event_budget:
            self.pub.send_event()
        if self.ident is not None and self.ident.active:
            self.ident.step()
        if self.zap is not None:
            self._handshakes(deadline)
        self._commands(deadline)
        if self.cmdsock.deferred:
            self.cmdsock.answer_deferred()
        ticks = self.timing.ticks
        if ticks & 127 == 0:
            self.scans.poll()
            if self.helper is not None:
                self._route_replies()
        t = self.timing
        if t1 >= t.pct_next_ns and deadline - clk() > self.step_budget:
            t.refresh_step()
            t.pct_next_ns = t1 + self.pct_step_ns
        if t1 >= self._next_stats:
            self._stats_due = True
            self._next_stats = t1 + STATS_PERIOD_NS
        if self._stats_due:
            self._stats_wait += 1
            if deadline - clk() > self.step_budget or self._stats_wait > STARVE_TICKS:
                self._stats_due = False
                self._stats_wait = 0
                self.pub.send_stats(self.stats())
        if ticks & 1023 == 512 and gc.get_count()[0] > GC_YOUNG_THRESHOLD and deadline - clk() > self.gc_budget:
            gc.collect(0)
            self.gc_young_runs += 1

    def _route_replies(self) -> None:
        for d in self.helper.poll():
            job = d.get("job")
            if self.ident is not None and isinstance(job, str) and job.startswith("ident"):
                self.ident.on_reply(d)
            else:
                self.scans.on_reply(d)

    def flush(self) -> None:
        cy = self.cycle
        c = cy.ctrls
        t0 = self.clk()
        self.pub.flush(cy.seq, cy.ctrl.name, c.law, c.adaptive.status_fields() if c.adaptive else {})
        self.timing.flush.add(self.clk() - t0)

    def _on_signal(self) -> None:
        import signal  # noqa: PLC0415

        sig, self.signal = self.signal, 0
        cy = self.cycle
        if cy.state_name != "stopping":
            cy.begin_stop(signal.Signals(sig).name)
        else:
            cy.stop_now()

    def _handshakes(self, deadline: int) -> None:
        """ZAP requests: each answer is a dict lookup, a Z85 encoding and a send, started only with the event
        budget left; forced after STARVE_TICKS ticks of waiting (its time shows in ``spare_work_*``)."""
        z = self.zap
        if not z.pending():
            self._zap_wait = 0
            return
        self._zap_wait += 1
        clk = self.clk
        for _ in range(MAX_ZAP_PER_TICK):
            if not (deadline - clk() > self.event_budget or self._zap_wait > STARVE_TICKS):
                return
            if not z.step():
                break
            self._zap_wait = 0
            if not z.pending():
                break

    def _commands(self, deadline: int) -> None:
        """Commands: looked for after every tick, answered in this tick's spare time while it has room; a reply
        built in steps goes on in the same tick, one budget check per step."""
        sock = self.cmdsock
        if sock.job is None and not sock.discarding and not sock.readable():
            return
        clk = self.clk
        self._cmd_wait += 1
        n = 0
        while True:
            forced = self._cmd_wait > STARVE_TICKS
            if sock.job is not None or sock.discarding:
                if not (deadline - clk() > self.step_budget or forced):
                    break
                self.cmd_ran = True
                self._step(sock)
                continue
            if n >= MAX_CMDS_PER_TICK or not sock.readable() or not (deadline - clk() > self.cmd_budget or forced):
                break
            self._cmd_wait = 0
            self.cmd_ran = True
            self._receive(sock)
            n += 1
        if self.cmd_ran:
            self.timing.cmd_ticks += 1

    def _receive(self, sock) -> None:
        t0 = self.clk()
        got = sock.receive()
        if got is not None:
            env, body, peer = got
            reply = self.commands.handle(body, peer)
            if isinstance(reply, (dict, bytes)):
                sock.reply(env, reply)
            elif isinstance(reply, Deferred):
                sock.defer(env, reply)
            else:  # a generator: stepped in spare time (this tick's if it has room), replied when it returns
                sock.job = (env, reply)
                self._cmd_wait = 0
            if self.commands.shutdown_requested and self.cycle.state_name != "stopping":
                self.cycle.begin_stop("shutdown command")
        self.timing.cmd.add(self.clk() - t0)

    def _step(self, sock) -> None:
        t0 = self.clk()
        self._cmd_wait = 0
        if sock.job is None:  # discarding the extra frames of a refused request
            sock.receive()
        else:
            env, gen = sock.job
            try:
                next(gen)
                reply = None
            except StopIteration as e:
                reply = e.value  # a dict, or the encoded reply (bytes)
            except Exception as e:  # noqa: BLE001
                self.commands.errors += 1
                reply = {"ok": False, "error": f"internal error: {type(e).__name__}: {e}"}
            if reply is not None:
                sock.job = None
                sock.reply(env, reply)
        self.timing.cmd.add(self.clk() - t0)

    def finish_job(self) -> None:
        """Teardown: finish a reply in progress (e.g. a status asked during the ramp)."""
        sock = self.cmdsock
        if sock.job is None:
            return
        from mrairc_rt.service.timing import run_steps  # noqa: PLC0415

        env, gen = sock.job
        sock.job = None
        try:
            reply = run_steps(gen)
        except Exception as e:  # noqa: BLE001
            reply = {"ok": False, "error": f"internal error: {type(e).__name__}: {e}"}
        sock.reply(env, reply)
