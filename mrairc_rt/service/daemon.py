"""The real-time controller daemon (docs/protocol.md): wiring, signals and teardown around a fixed-rate loop
that, in ONE thread, waits for the deadline, runs the cycle, records the timing and runs the spare-time jobs:

    clock.py     absolute deadlines, sleep + spin, skip-ahead after an overrun
    cycle.py     one tick: read -> reference -> fault checks -> update -> write -> telemetry row (RT path; the
                 same object the simulation and the benchmarks run)
    player.py    trajectory playback (generated per tick) and a scan's bookkeeping
    faults.py    the fault checks and the fault history
    timing.py    histograms, counters, the percentile cache, the stall log
    publisher.py telemetry blocks, events, stats (PUB, NOBLOCK)
    commands.py  the command handlers, sans-I/O        cmdsock.py  the ROUTER socket, bounded receive
    auth.py      bind addresses, keys by role, the ZAP decision (sans-I/O)   zapsock.py  the ZAP socket
    lease.py     the operators' control lease (sans-I/O)
    spare.py     what runs between ticks, by priority  scans.py    finished scans and their metrics
    metrics_helper.py  the metrics worker process (private ipc channel, validated replies)
    rt.py        SCHED_FIFO, affinity, mlockall, cpu_dma_latency, gc (best effort, reported)

Safety: the controllers clamp the drive and project the gains; the HAL clamps again; a fault writes the safe
value at once. SIGINT / SIGTERM (and the ``shutdown`` command) ramp the output to the safe value over
``ramp_to_safe_s``, put the HAL in its safe state, deactivate and close it, print one JSON line
``{"event": "exit", ...}`` on stdout and exit 0. Start-up prints ``{"event": "ready", ...}``.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import sys
import time

import zmq

from hal.base import CAP_APPLIED_DRIVE, CAP_SETTABLE_LOAD, CAP_WATCHDOG
from mrairc_rt import protocol as proto
from mrairc_rt.service import rt
from mrairc_rt.service.auth import AuthSetup, Zap
from mrairc_rt.service.clock import DeadlineClock
from mrairc_rt.service.cmdsock import CommandSocket
from mrairc_rt.service.commands import CommandService, static_status
from mrairc_rt.service.cycle import ControllerSlot, Cycle, Rows
from mrairc_rt.service.faults import SaturationMonitor
from mrairc_rt.service.identify import IdentJobs
from mrairc_rt.service.metrics_helper import MetricsWorker
from mrairc_rt.service.player import Player
from mrairc_rt.service.publisher import Publisher, block_bytes
from mrairc_rt.service.scans import ScanResults
from mrairc_rt.service.spare import SpareTime
from mrairc_rt.service.timing import TimingStats
from mrairc_rt.service.lease import Lease
from mrairc_rt.service.zapsock import ZapSocket, curve_server

IO_PRIORITY_BELOW_LOOP = 40  # ZeroMQ's I/O thread runs SCHED_FIFO at the loop's priority minus this (>= 1)


class Daemon:
    def __init__(self, cfg, command_endpoint: str | None = None, telemetry_endpoint: str | None = None,
                 config_path: str | None = None, auth: AuthSetup | None = None) -> None:
        from mrairc_rt.wiring import build, build_controllers, build_hal, fault_monitor  # noqa: PLC0415

        self.cfg = cfg
        self.config_path = config_path
        self.command_endpoint = command_endpoint or cfg.zmq.command_endpoint
        self.telemetry_endpoint = telemetry_endpoint or cfg.zmq.telemetry_endpoint
        self.period_ns = int(round(1e9 / cfg.loop.rate_hz))
        self.hal = build_hal(cfg)
        self.timing = TimingStats()
        self.t_start_ns = time.perf_counter_ns()
        self.rows = Rows(cfg.zmq.telemetry_block)
        self.cycle = Cycle(self.hal, ControllerSlot(build_controllers(cfg, build(cfg)), cfg.controller.initial),
                           Player(), fault_monitor(cfg), self.rows, safe_u_v=cfg.hal.safe_u_v,
                           ramp_to_safe_samples=round(cfg.loop.ramp_to_safe_s / cfg.ts_s), ts_s=cfg.ts_s,
                           clock_s=lambda: (time.perf_counter_ns() - self.t_start_ns) * 1e-9)
        self.bounds = proto.Bounds.from_config(cfg, CAP_SETTABLE_LOAD in self.hal.capabilities)
        self.auth = auth or AuthSetup(False)  # main() builds it (service.auth.setup_auth: keys read, binds checked)
        self.commands = CommandService(self.cycle, self.timing, self.bounds, live=self._live_status, cfg=cfg,
                                       max_request_bytes=min(proto.MAX_REQUEST_BYTES, cfg.zmq.max_message_bytes),
                                       lease=Lease(self.auth.lease_s) if self.auth.enabled else None)
        self.zap = None
        self.rt_setup: rt.RtSetup | None = None
        self.rt_extra: list[rt.RtStep] = []
        self.ctx = self.cmdsock = self.pub_sock = self.publisher = self.worker = self.spare = self.scans = None
        self.saturation = self.ident = None

    # ---- start-up --------------------------------------------------------------------------------------------------
    def _open_sockets(self) -> set[int]:
        z = self.cfg.zmq
        before = rt.thread_ids()
        self.ctx = zmq.Context(io_threads=1)
        a = self.auth
        self.cmdsock = CommandSocket(self.ctx, self.command_endpoint, z.max_message_bytes,  # starts ZMQ's threads
                                     users=a.ring.by_user_id if a.enabled else None)
        zmq_tids = rt.thread_ids() - before
        if a.enabled:  # the ZAP handler first: libzmq lets every CURVE client in while none is bound
            self.zap = ZapSocket(self.ctx, Zap(a.ring))
            curve_server(self.cmdsock.sock, a.secret_key)
        self.command_endpoint = self.cmdsock.bind()
        t = self.ctx.socket(zmq.PUB)
        t.setsockopt(zmq.LINGER, 500)
        if a.enabled:
            curve_server(t, a.secret_key)
        # each subscriber's queue: at most zmq.subscriber_queue_mb of the largest messages (full blocks)
        t.setsockopt(zmq.SNDHWM, max(10, int(z.subscriber_queue_mb * 1e6 // block_bytes(z.telemetry_block))))
        t.bind(self.telemetry_endpoint)
        self.pub_sock = t
        self.telemetry_endpoint = t.getsockopt_string(zmq.LAST_ENDPOINT)
        return zmq_tids

    def _wire(self) -> None:
        """The parts that need the sockets."""
        cy = self.cycle
        self.publisher = Publisher(self.pub_sock, self.rows, self.cfg.ts_s)
        self.publisher.t0_ns = self.t_start_ns
        cy.emit = cy.player.emit = self.publisher.queue_event
        self.worker = MetricsWorker(self.ctx)
        self.rt_extra.append(self.worker.step())
        self.saturation = SaturationMonitor(self.publisher.queue_event, lambda: cy.seq, cy.clock_s)
        self.commands.saturation = self.saturation
        self.ident = IdentJobs(cy, self.worker, self.publisher.queue_event, self.cfg.model_dump(mode="json"),
                               self.cfg)
        self.commands.ident = self.ident
        self.spare = SpareTime(self.period_ns, publisher=self.publisher, cycle=cy, commands=self.commands,
                               cmdsock=self.cmdsock, timing=self.timing, scans=None, saturation=self.saturation,
                               helper=self.worker, ident=self.ident, stats=self._stats, zap=self.zap)
        self.scans = ScanResults(cy, self.worker, self.publisher, self.spare.flush, self.commands.true_load,
                                 missed=lambda: self.timing.missed, saturated=lambda: self.saturation.samples)
        self.spare.scans = self.scans

    def _close_sockets(self) -> None:
        for part in (self.worker, self.cmdsock, self.zap):
            if part is not None:
                part.close()
        if self.pub_sock is not None:
            self.pub_sock.close(500)
        if self.ctx is not None:
            self.ctx.term()

    def run(self) -> int:
        lc = self.cfg.loop
        rt_cpu = rt.pick_cpu(lc.cpu)
        self.rt_extra.append(rt.confine_to_other_cpus(rt_cpu))
        try:
            zmq_tids = self._open_sockets()
        except zmq.ZMQError as e:
            print(f"mrairc-rt daemon: cannot bind ({e}): command {self.command_endpoint}, "
                  f"telemetry {self.telemetry_endpoint}", file=sys.stderr)
            self._close_sockets()
            self.hal.close()
            return 2
        self._wire()
        try:
            self.hal.configure()
        except Exception as e:  # noqa: BLE001 - e.g. a board that is not there: say so, exit 2
            print(f"mrairc-rt daemon: cannot configure the {self.cfg.hal.driver} driver: {e}", file=sys.stderr)
            self._close_sockets()
            return 2
        if self.cfg.hal.watchdog_ms is not None and CAP_WATCHDOG not in self.hal.capabilities:
            print(f"mrairc-rt daemon: hal.watchdog_ms is set but the {self.cfg.hal.driver} driver has no output "
                  f"watchdog (capability '{CAP_WATCHDOG}'; it has: {', '.join(sorted(self.hal.capabilities))})",
                  file=sys.stderr)
            self.hal.close()
            self._close_sockets()
            return 2
        try:
            warnings = self._realtime(rt_cpu, zmq_tids)
            signal.signal(signal.SIGTERM, self._on_signal)
            signal.signal(signal.SIGINT, self._on_signal)
            print(json.dumps({"event": "ready", "pid": os.getpid(), "command_endpoint": self.command_endpoint,
                              "telemetry_endpoint": self.telemetry_endpoint, "rate_hz": lc.rate_hz,
                              "driver": self.cfg.hal.driver, "controller": self.cycle.ctrl.name,
                              "cpu": self.rt_setup.cpu, "auth": "curve" if self.auth.enabled else "none",
                              "warnings": warnings}), flush=True)
            sys.stderr.flush()
            self.rt_extra.append(rt.freeze_gc())
            self.commands.set_static(static_status(
                self.cfg, self.cfg.hal.driver, self.rt_extra + self.rt_setup.steps,
                {"command": self.command_endpoint, "telemetry": self.telemetry_endpoint}, self.bounds,
                self.auth.warnings))
            self._activate()
            self._loop()
            return self._teardown()
        except BaseException:
            self._emergency_stop()
            raise

    def _realtime(self, rt_cpu: int, zmq_tids: set[int]) -> list[str]:
        lc = self.cfg.loop
        self.rt_setup = rt.setup_realtime(rt_cpu, lc.sched_fifo_priority, lc.lock_memory, lc.cpu_dma_latency)
        if any(s.name == "sched_fifo" and s.ok for s in self.rt_setup.steps):
            io_prio = max(1, lc.sched_fifo_priority - IO_PRIORITY_BELOW_LOOP)
            self.rt_setup.add(rt.fifo_threads(zmq_tids, io_prio, "ZeroMQ threads"))
        warnings = list(self.auth.warnings) + [s.warning for s in self.rt_extra if s.warning] + self.rt_setup.warnings
        for w in warnings:
            print(f"mrairc-rt daemon: warning: {w}", file=sys.stderr)
        return warnings

    def _activate(self) -> None:
        """Activate the HAL last, right before the first tick (a wallclock SIL counts periods from here), arm its
        output watchdog (``hal.watchdog_ms``), and hold the measured position, continuing from the drive being
        applied."""
        hal = self.hal
        hal.activate()
        if self.cfg.hal.watchdog_ms is not None:
            hal.arm_watchdog(self.cfg.hal.watchdog_ms)
        y = hal.read()
        u0 = hal.applied_drive_v() if CAP_APPLIED_DRIVE in hal.capabilities else float(self.cfg.hal.safe_u_v)
        self.cycle.start(y, u0)

    def _on_signal(self, signum, frame) -> None:  # runs in the loop thread between bytecodes
        self.spare.signal = signum

    # ---- the loop ----------------------------------------------------------------------------------------------------
    def _loop(self) -> None:
        clk = time.perf_counter_ns
        clock = DeadlineClock(self.period_ns, int(self.cfg.loop.spin_us * 1000))
        cycle, timing, spare = self.cycle, self.timing, self.spare
        record_tick, record_overrun, record_work = timing.record_tick, timing.record_overrun, timing.record_work
        wait, overrun = clock.wait, clock.overrun
        t_start = clk()
        self.t_start_ns = self.publisher.t0_ns = t_start
        clock.start(t_start)
        spare.start(t_start)
        timing.reset()
        t_prev, t_spare = t_start, 0
        while True:
            tw = clk()
            if t_spare:  # the spare-time jobs of the previous tick
                record_work(tw - t_spare)
            t0 = wait()
            cycle.tick((t0 - t_start) * 1e-9)
            t1 = clk()
            record_tick(t0 - clock.deadline, t1 - t0)
            k = overrun(t1)
            if k:  # skipped to the next future deadline, never a burst
                record_overrun(k, t1 - clock.deadline, t_prev, t1, spare.cmd_ran)
            t_prev = t_spare = t1
            if cycle.stop_done:
                break
            spare.run(t1, clock.next_ns)

    # ---- status and stats ---------------------------------------------------------------------------------------------
    def _live_status(self) -> dict:
        c, s = self.commands, self.cmdsock
        return {"telemetry": self.publisher.counters() if self.publisher else {},
                "commands": {"handled": c.handled, "errors": c.errors,
                             "reply_drops": s.reply_drops if s else 0,
                             "discarded_frames": s.discarded_frames if s else 0},
                "metrics_worker": bool(self.worker and self.worker.alive),
                "auth": dict(self.auth.status(), **(self.zap.zap.status() if self.zap else {}),
                             unknown_user_requests=s.unknown_user if s else 0),
                "gc_young_runs": self.spare.gc_young_runs if self.spare else 0}

    def _stats(self) -> dict:
        t, cy, pub = self.timing, self.cycle, self.publisher
        d = t.timing_now()
        d.update(t.interval())
        d.update(state=cy.state_name, seq=cy.seq, blocks_sent=pub.blocks_sent, tel_send_errors=pub.send_errors,
                 commands=self.commands.handled, command_errors=self.commands.errors,
                 uptime_s=round((time.perf_counter_ns() - self.t_start_ns) * 1e-9, 3), faults=cy.log.count,
                 saturation=self.saturation.as_status())
        d.update(cy.ctrls.gains())
        return d

    # ---- tear-down -------------------------------------------------------------------------------------------------
    def _teardown(self) -> int:
        hal, cy, t = self.hal, self.cycle, self.timing
        u_last = cy.u
        self.spare.finish_job()
        try:
            hal.safe_state()
        except Exception:  # noqa: BLE001, S110
            pass
        gc.enable()
        rt.drop_realtime()
        if self.rows.n:
            self.spare.flush()
        safe = float(self.cfg.hal.safe_u_v)
        final = {"event": "exit", "reason": cy.stop_reason, "u_v": u_last, "safe_u_v": safe,
                 "at_safe": u_last == safe, "seq": cy.seq, "ticks": t.ticks, "missed": t.missed,
                 "stalls": t.stalls, "faults": cy.log.count}
        for what, f in (("deactivate_error", hal.deactivate), ("close_error", hal.close)):
            try:
                f()
            except Exception as e:  # noqa: BLE001
                final[what] = str(e)
        final["hal_state"] = hal.state.value
        final["hal"] = hal.info()
        self.publisher.send_event_now(final)
        self._close_sockets()
        if self.rt_setup is not None:
            self.rt_setup.release()
        print(json.dumps(final, default=str), flush=True)
        return 0

    def _emergency_stop(self) -> None:
        hal = self.hal
        for f in (hal.safe_state, hal.deactivate, hal.close):
            try:
                f()
            except Exception:  # noqa: BLE001, S110
                pass
        try:
            self._close_sockets()
        except Exception:  # noqa: BLE001, S110
            pass


# ---- CLI -------------------------------------------------------------------------------------------------------
def _parse_set(items: list[str]) -> dict:
    import yaml  # noqa: PLC0415

    out: dict = {}
    for it in items or []:
        if "=" not in it:
            raise SystemExit(f"--set expects KEY=VALUE (e.g. loop.sched_fifo_priority=0), got {it!r}")
        key, val = it.split("=", 1)
        d = out
        parts = key.strip().split(".")
        for k in parts[:-1]:
            d = d.setdefault(k, {})
        d[parts[-1]] = yaml.safe_load(val)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="YAML config (default: configs/default.yaml)")
    parser.add_argument("--command-endpoint", metavar="URL",
                        help="ROUTER endpoint for commands (default: cfg.zmq.command_endpoint)")
    parser.add_argument("--telemetry-endpoint", metavar="URL",
                        help="PUB endpoint for telemetry (default: cfg.zmq.telemetry_endpoint)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="config override, e.g. --set loop.sched_fifo_priority=0 --set hal.sil.load_g=1000")


def main(args: argparse.Namespace) -> int:
    from mrairc_rt.config import load_config  # noqa: PLC0415

    try:
        cfg = load_config(args.config, _parse_set(args.set))
    except Exception as e:  # noqa: BLE001 - report config errors cleanly
        print(f"mrairc-rt daemon: bad configuration: {e}", file=sys.stderr)
        return 2
    from mrairc_rt.service.auth import setup_auth  # noqa: PLC0415

    try:
        auth = setup_auth(cfg.zmq.auth, {"command": args.command_endpoint or cfg.zmq.command_endpoint,
                                         "telemetry": args.telemetry_endpoint or cfg.zmq.telemetry_endpoint})
    except ValueError as e:  # a non-loopback bind without CURVE, or a key file that cannot be used
        print(f"mrairc-rt daemon: {e}", file=sys.stderr)
        return 2
    d = Daemon(cfg, args.command_endpoint, args.telemetry_endpoint, args.config, auth)
    return d.run()


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="mrairc-rt daemon", description=__doc__.split("\n")[0])
    add_arguments(_p)
    sys.exit(main(_p.parse_args()))
