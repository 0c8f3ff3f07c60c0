"""The real-time controller daemon: a fixed-rate loop ``hal.read() -> controller.update() -> hal.write()``
with ZeroMQ commands and telemetry, all in ONE thread (see docs/protocol.md for the wire protocol).

Timing
    Absolute deadlines at ``cfg.loop.rate_hz``. Wait = ``time.sleep`` until ``spin_us`` before the deadline,
    then spin on ``perf_counter_ns``. After an overrun the loop skips to the next *future* deadline (the
    skipped deadlines are counted as missed periods), it never bursts to catch up. Per tick the wake-up
    lateness and the compute time go into preallocated 1 us histograms (``rt.Histogram``); an overrun of
    more than 1 ms (``STALL_NS``) is a stall episode. All of it is in ``status`` and on the ``stats`` topic.

RT path (one tick): no logging, no pydantic, no blocking I/O, no threads, no allocation beyond Python
floats: the telemetry columns are preallocated lists, the scan trajectory is a precomputed list, and the
scan's metric samples go into preallocated ``array('d')``.

Spare time (after the tick, before the deadline), in priority order:
    1. a full telemetry block is packed (msgpack) and sent (NOBLOCK PUB) -- once per ``telemetry_block``
       ticks, never per tick;
    2. end-of-scan bookkeeping (flush the partial block, hand the scan's samples to the metrics worker);
    3. one chunk of a trajectory being prepared (``TRAJ_CHUNK`` samples, numpy);
    4. commands, looked for after every tick (ZMQ_EVENTS, ~1 us): while enough time remains, a request is
       received (NOBLOCK recv on a ROUTER socket), validated (``protocol``) and answered (NOBLOCK reply), up to
       ``MAX_CMDS_PER_TICK`` per tick. ``status`` is answered in two short budget-checked steps (usually in the
       same tick): live fields plus the cached timing percentiles, then the encoding (its fixed part packed
       once); ``status`` with ``fresh``/``histograms`` recomputes the percentiles first, over a few ticks;
    5. results from the metrics worker; one histogram's percentiles re-summarised into the cache (each of the
       five at least every ``PCT_REFRESH_NS``); the stats topic (~1 Hz, from the cache); a young-generation gc
       collection.
    Work that needs a budget waits for a tick with enough slack (forced after ``STARVE_TICKS``).

Stall episodes (overruns beyond ``STALL_NS``, e.g. VM freezes) are also kept as [start, end] in
CLOCK_MONOTONIC ns (a ring of the last ``STALL_LOG``; ``status {"stall_log": true}``), so that a client can
separate the machine's freezes from its own measurements. ZeroMQ's I/O thread (on the helper CPUs) runs
SCHED_FIFO below the loop when the loop got SCHED_FIFO, so that replies and telemetry do not wait for a busy
helper CPU's scheduler tick.

The scan metrics (Eqs. 21-22, ``mrairc_rt.control.metrics.scan_metrics``) cost milliseconds, so they run in a
small helper *process* (``metrics_worker_main``) fed over a ZeroMQ PAIR socket; if it is unavailable the
daemon computes them inline after the scan (costing some missed periods, flagged in the event).

Safety: the controllers clamp the drive and project the gains; the HAL clamps again. A non-finite or
out-of-range measurement (``cfg.loop.y_fault_min_um/max``), or any exception in the tick, puts the loop in
``fault``: ``hal.safe_state()`` and the output held at ``hal.safe_u_v`` until ``reset_fault``. SIGINT /
SIGTERM (and the ``shutdown`` command) ramp the output to the safe value over ``ramp_to_safe_s``, put the
HAL in its safe state, deactivate and close it, print one JSON line ``{"event": "exit", ...}`` on stdout
and exit 0.

Start-up prints ``{"event": "ready", ...}`` (resolved endpoints, pid, real-time warnings) on stdout once
the loop is about to start; real-time set-up warnings also go to stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import signal
import subprocess
import sys
import time
from array import array

import msgpack
import zmq

from mrairc_rt import protocol as proto
from mrairc_rt.control.trajectory import Trajectory, TrajPlan, metric_tail, plan_move, plan_scan
from mrairc_rt.service import rt
from mrairc_rt.protocol import ProtocolError

STALL_NS = 1_000_000  # an overrun beyond this is a stall episode
HIST_MAX_US = 10000.0  # histogram range; beyond it: overflow bin + exact max
HIST_FINE_US = 1000.0  # 1 us bins below this, 10 us bins above (1900 bins: percentiles stay cheap)
TRAJ_CHUNK = 1000  # samples per trajectory-building step
STARVE_TICKS = 2000  # budgeted work is forced after waiting this many ticks
STATS_PERIOD_S = 1.0
GC_YOUNG_THRESHOLD = 5000
#: the timing percentiles are kept in a cache, one histogram re-summarised per spare-time step, so that each
#: of them is at most about this old (status and stats answer at once from the cache)
PCT_REFRESH_NS = 20_000_000
IO_PRIORITY_BELOW_LOOP = 40  # ZeroMQ's I/O thread runs SCHED_FIFO at the loop's priority minus this (>= 1)
STALL_LOG = 256  # stall episodes kept (ring; a power of two), for status {"stall_log": true}
MAX_CMDS_PER_TICK = 4  # commands handled back to back in one tick's spare time (while the budget allows)


def trajectory_chunks(plan: TrajPlan, chunk: int = TRAJ_CHUNK):
    """Yield the trajectory as lists of at most ``chunk`` floats (``trajectory.Trajectory``'s values)."""
    tr = Trajectory(plan)
    v = tr.value
    for a in range(0, plan.n, chunk):
        yield [v(i) for i in range(a, min(a + chunk, plan.n))]


# ---- metrics worker process ------------------------------------------------------------------------------
_WORKER_CODE = ("import sys; from mrairc_rt.service.daemon import metrics_worker_main; "
                "sys.exit(metrics_worker_main(sys.argv[1], int(sys.argv[2])))")


def _set_pdeathsig() -> None:
    try:
        import ctypes  # noqa: PLC0415

        ctypes.CDLL(None).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def metrics_worker_main(endpoint: str, parent_pid: int) -> int:
    """Helper process: receives [meta, y_d bytes, y bytes], replies with scan_metrics as a msgpack map."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _set_pdeathsig()
    import numpy as np  # noqa: PLC0415

    from mrairc_rt.control.metrics import scan_metrics  # noqa: PLC0415

    ctx = zmq.Context()
    s = ctx.socket(zmq.PAIR)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(endpoint)
    try:
        while True:
            if os.getppid() != parent_pid:
                return 0
            if not s.poll(500):
                continue
            frames = s.recv_multipart()
            if frames[0] == b"quit":
                return 0
            meta = msgpack.unpackb(frames[0])
            out = {"scan_id": meta["scan_id"]}
            try:
                yd = np.frombuffer(frames[1], dtype=np.float64)
                y = np.frombuffer(frames[2], dtype=np.float64)
                m = scan_metrics(yd, y, meta["ts_s"], meta["freq_hz"], meta["periods"])
                out["metrics"] = m.as_dict()
            except Exception as e:  # noqa: BLE001
                out["error"] = f"{type(e).__name__}: {e}"
            s.send(msgpack.packb(out))
    finally:
        s.close()
        ctx.term()


class MetricsWorker:
    def __init__(self, ctx: zmq.Context) -> None:
        self.sock = ctx.socket(zmq.PAIR)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.SNDHWM, 16)
        self.sock.bind("tcp://127.0.0.1:*")
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.proc: subprocess.Popen | None = None
        self.error: str | None = None
        try:
            self.proc = subprocess.Popen([sys.executable, "-c", _WORKER_CODE, self.endpoint, str(os.getpid())],
                                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        except OSError as e:
            self.error = str(e)

    def step(self) -> rt.RtStep:
        if self.proc is not None:
            return rt.RtStep("metrics_worker", True, f"pid {self.proc.pid}")
        return rt.RtStep("metrics_worker", False, self.error or "",
                         f"metrics worker not started ({self.error}); scan metrics will be computed inline "
                         f"after each scan (a few missed periods)")

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def submit(self, meta: dict, yd: bytes, y: bytes) -> bool:
        if not self.alive:
            return False
        try:
            self.sock.send_multipart([msgpack.packb(meta), yd, y], flags=zmq.NOBLOCK)
            return True
        except zmq.Again:
            return False

    def poll(self):
        out = []
        while self.sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            out.append(msgpack.unpackb(self.sock.recv(zmq.NOBLOCK)))
        return out

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.sock.send(b"quit", flags=zmq.NOBLOCK)
            except zmq.ZMQError:
                pass
            try:
                self.proc.wait(1.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(1.0)
        self.sock.close(0)


# ---- the daemon ---------------------------------------------------------------------------------------------
class Daemon:
    ST_RUN, ST_FAULT, ST_STOPPING = 0, 1, 2
    _ST_NAMES = ("run", "fault", "stopping")

    def __init__(self, cfg, command_endpoint: str | None = None, telemetry_endpoint: str | None = None,
                 config_path: str | None = None) -> None:
        from mrairc_rt.wiring import build, build_controllers, build_hal  # noqa: PLC0415

        self.cfg = cfg
        self.config_path = config_path
        self.ts_s = cfg.ts_s
        self.period_ns = int(round(1e9 / cfg.loop.rate_hz))
        self.spin_ns = int(cfg.loop.spin_us * 1000)
        self.command_endpoint = command_endpoint or cfg.zmq.command_endpoint
        self.telemetry_endpoint = telemetry_endpoint or cfg.zmq.telemetry_endpoint
        self.built = build(cfg)
        self.ctrls = build_controllers(cfg, self.built)
        self.ctrl = self.ctrls[cfg.controller.initial]
        self.hal = build_hal(cfg)
        from hal.base import CAP_SETTABLE_LOAD  # noqa: PLC0415

        self.bounds = proto.Bounds.from_config(cfg, CAP_SETTABLE_LOAD in self.hal.capabilities)
        self.safe_u = float(cfg.hal.safe_u_v)
        self.y_lo = float(cfg.loop.y_fault_min_um)
        self.y_hi = float(cfg.loop.y_fault_max_um)
        self.block = int(cfg.zmq.telemetry_block)
        self.max_req = min(proto.MAX_REQUEST_BYTES, int(cfg.zmq.max_message_bytes))
        p = self.period_ns
        # spare-time budgets: start a job only when at least this much time is left before the deadline
        self.cmd_budget_ns = min(70_000, int(0.7 * p))
        self.build_budget_ns = min(45_000, int(0.45 * p))
        self.gc_budget_ns = min(40_000, int(0.4 * p))
        self.step_budget_ns = min(50_000, int(0.5 * p))
        self._cmd_job = None
        self._cmd_wait = 0
        self._stats_due = False
        self._stats_wait = 0
        # state -------------------------------------------------------------------------------------------
        self._st = self.ST_RUN
        self.fault: dict | None = None
        self._ref = 0.0
        self._y = 0.0
        self._u = 0.0
        self._traj: list | None = None
        self._ti = 0
        self._traj_n = 0
        self._seg_hold = 0
        self._seg_raster = 0
        self._rec_lo = 1 << 62
        self._rec_yd = array("d")
        self._rec_y = array("d")
        self._traj_done = False
        self._scan_col = 0  # scan id written into the telemetry 'scan' column
        self._builder = None
        self._build_wait = 0
        self._traj_kind = None  # "move" | "scan" for the trajectory being built or played
        self.scan: dict | None = None  # the scan being prepared / played
        self._scan_seq = 0
        self._metrics_jobs: dict[int, dict] = {}  # scan id -> finished scan record awaiting metrics
        self._pending_job: tuple | None = None
        self._pending_since = 0.0
        self._events: list[bytes] = []
        self.last_scan: dict | None = None
        self._stop_reason: str | None = None
        self._stop_k = 0
        self._stop_n = 0
        self._stop_u0 = 0.0
        self._stop_done = False
        self._signal = 0
        self._shutdown_requested = False
        # telemetry columns (preallocated) ---------------------------------------------------------------
        B = self.block
        self._cols = {name: [0.0] * B for name in proto.FLOAT_COLUMNS}
        self._cols.update({name: [0] * B for name in proto.INT_COLUMNS})
        self._bi = 0
        self.seq = 0
        self._block_map = {"v": proto.PROTOCOL_VERSION, "seq0": 0, "n": B, "ts_s": self.ts_s,
                           "controller": self.ctrl.name, "law": self._law(), "load_est_g": None}
        self._block_map.update(self._cols)
        self._packer = msgpack.Packer(use_bin_type=True)
        # counters ---------------------------------------------------------------------------------------
        def hist() -> rt.Histogram:
            return rt.Histogram(HIST_MAX_US, fine_max_us=HIST_FINE_US)

        self.late = hist()  # wake-up lateness per tick
        self.compute = hist()  # read -> update -> write -> telemetry row, per tick
        self.work = hist()  # spare-time work per tick (no sum kept)
        self.flush_h = hist()  # pack + send of one telemetry block
        self.cmd_h = hist()  # one command step (recv, handle, reply; or one step of a multi-tick reply)
        #: name -> histogram, in the order the percentile cache refreshes them
        self._hists = (("late", self.late), ("compute", self.compute), ("work", self.work),
                       ("flush", self.flush_h), ("cmd", self.cmd_h))
        self._pct: dict[str, tuple] = {}  # name -> (p50, p99, p999) in us (None when empty)
        self._pct_fields: dict[str, float | None] = {}  # the same as timing keys (late_p50_us, ...)
        self._timing_static = {"stall_threshold_ms": STALL_NS / 1e6, "histogram_bin_us": self.late.bin_ns / 1000.0,
                               "histogram_max_us": self.late.edge_ns(self.late.nbins) / 1000.0}
        self._pct_ns: dict[str, int] = {}  # name -> perf_counter_ns when its percentiles were computed
        self._pct_i = 0
        self._pct_next_ns = 0
        # stall episodes (ring): [start, end] in perf_counter_ns (CLOCK_MONOTONIC): the end of the tick
        # before the stall and the end of the late tick
        self._stall_a = array("q", bytes(8 * STALL_LOG))
        self._stall_b = array("q", bytes(8 * STALL_LOG))
        self._stall_n = 0
        self._status_static: dict | None = None
        self._status_static_packed: tuple[bytes, int] = (b"", 0)
        self._reset_counters()
        self.n_cmds = 0
        self.n_cmd_errors = 0
        self.n_reply_drops = 0
        self.blocks_sent = 0
        self.tel_send_errors = 0
        self.events_sent = 0
        self.stats_sent = 0
        self.gc_young_runs = 0
        self.rt_setup: rt.RtSetup | None = None
        self.rt_extra: list[rt.RtStep] = []
        self._zmq_tids: set[int] = set()
        self.t_start_ns = 0
        self._update = self.ctrl.update
        self._handlers = {name: getattr(self, "_cmd_" + name) for name in proto.COMMANDS}

    def _reset_counters(self) -> None:
        self.late.reset()
        self.compute.reset()
        self.work.reset()
        self.flush_h.reset()
        self.cmd_h.reset()
        self.ticks = 0
        self.missed = 0
        self.stalls = 0
        self.longest_stall_ns = 0
        self.overruns = 0
        self.overruns_after_cmd = 0
        self.cmd_ticks = 0
        self.missed_after_cmd = 0
        self._stall_n = 0
        self._stats_last = (0, 0, 0)
        now = time.perf_counter_ns()
        self.t_stats_reset_ns = now
        for name, _h in self._hists:  # the histograms are empty: so are their percentiles (exact)
            self._set_pct(name, (None, None, None), now)

    # ---- start-up --------------------------------------------------------------------------------------
    def _open_sockets(self) -> None:
        z = self.cfg.zmq
        before = rt.thread_ids()
        self.ctx = zmq.Context(io_threads=1)
        c = self.ctx.socket(zmq.ROUTER)  # the first socket starts the context's threads (I/O, reaper)
        self._zmq_tids = rt.thread_ids() - before
        c.setsockopt(zmq.LINGER, 0)
        c.setsockopt(zmq.MAXMSGSIZE, int(z.max_message_bytes))
        c.setsockopt(zmq.RCVHWM, 1000)
        c.setsockopt(zmq.SNDHWM, 1000)
        c.bind(self.command_endpoint)
        self.cmd_sock = c
        t = self.ctx.socket(zmq.PUB)
        t.setsockopt(zmq.LINGER, 500)
        t.setsockopt(zmq.SNDHWM, int(z.sndhwm))
        t.bind(self.telemetry_endpoint)
        self.pub = t
        self.command_endpoint = c.getsockopt_string(zmq.LAST_ENDPOINT)
        self.telemetry_endpoint = t.getsockopt_string(zmq.LAST_ENDPOINT)

    def run(self) -> int:
        lc = self.cfg.loop
        rt_cpu = rt.pick_cpu(lc.cpu)
        self.rt_extra.append(rt.confine_to_other_cpus(rt_cpu))
        try:
            self._open_sockets()
        except zmq.ZMQError as e:
            print(f"mrairc-rt daemon: cannot bind ({e}): command {self.command_endpoint}, "
                  f"telemetry {self.telemetry_endpoint}", file=sys.stderr)
            self.hal.close()
            return 2
        self.worker = MetricsWorker(self.ctx)
        self.rt_extra.append(self.worker.step())
        hal = self.hal
        try:
            hal.configure()
        except Exception as e:  # noqa: BLE001 - e.g. a board that is not there: say so, exit 2
            print(f"mrairc-rt daemon: cannot configure the {self.cfg.hal.driver} driver: {e}", file=sys.stderr)
            self.worker.close()
            self.cmd_sock.close(0)
            self.pub.close(0)
            self.ctx.term()
            return 2
        try:
            self.rt_setup = rt.setup_realtime(rt_cpu, lc.sched_fifo_priority, lc.lock_memory, lc.cpu_dma_latency)
            if any(s.name == "sched_fifo" and s.ok for s in self.rt_setup.steps):
                io_prio = max(1, lc.sched_fifo_priority - IO_PRIORITY_BELOW_LOOP)
                self.rt_setup.add(rt.fifo_threads(self._zmq_tids, io_prio, "ZeroMQ threads"))
            warnings = [s.warning for s in self.rt_extra if s.warning] + self.rt_setup.warnings
            for w in warnings:
                print(f"mrairc-rt daemon: warning: {w}", file=sys.stderr)
            signal.signal(signal.SIGTERM, self._on_signal)
            signal.signal(signal.SIGINT, self._on_signal)
            print(json.dumps({"event": "ready", "pid": os.getpid(), "command_endpoint": self.command_endpoint,
                              "telemetry_endpoint": self.telemetry_endpoint, "rate_hz": lc.rate_hz,
                              "driver": self.cfg.hal.driver, "controller": self.ctrl.name,
                              "cpu": self.rt_setup.cpu, "warnings": warnings}), flush=True)
            sys.stderr.flush()
            self.rt_extra.append(rt.freeze_gc())
            # activate last, right before the first tick (a wallclock SIL counts periods from here)
            hal.activate()
            y = hal.read()
            from hal.base import CAP_APPLIED_DRIVE  # noqa: PLC0415

            u0 = hal.applied_drive_v() if CAP_APPLIED_DRIVE in hal.capabilities else self.safe_u
            for c in self.ctrls.values():
                c.reset(y, u0, y)  # hold the measured position, continue from the present drive
            self._ref, self._y, self._u = y, y, u0
            self._loop()
            return self._teardown()
        except BaseException:
            self._emergency_stop()
            raise

    def _on_signal(self, signum, frame) -> None:  # runs in the loop thread between bytecodes
        self._signal = signum

    # ---- the loop ----------------------------------------------------------------------------------------
    def _loop(self) -> None:
        clk = time.perf_counter_ns
        sleep = time.sleep
        cos = math.cos
        pi = math.pi
        nan = math.nan
        period = self.period_ns
        spin = self.spin_ns
        hal = self.hal
        read, write = hal.read, hal.write
        safe_u = self.safe_u
        ylo, yhi = self.y_lo, self.y_hi
        cols = self._cols
        c_t, c_yd, c_y, c_u = cols["t"], cols["y_d"], cols["y"], cols["u"]
        c_ym1, c_ym2, c_kd, c_kt = cols["y_m1"], cols["y_m2"], cols["kd"], cols["kt"]
        c_e1, c_e2, c_err = cols["eps1"], cols["eps2"], cols["e2"]
        c_seg, c_scan = cols["seg"], cols["scan"]
        B = self.block
        late_h, comp_h = self.late, self.compute
        bin_ns = late_h.bin_ns
        fine_ns, coarse_ns, coarse_off = late_h.fine_ns, late_h.coarse_ns, late_h.coarse_off
        nb = late_h.nbins
        late_bins, comp_bins = late_h.bins, comp_h.bins
        ST_RUN, ST_FAULT = self.ST_RUN, self.ST_FAULT
        stall_a, stall_b = self._stall_a, self._stall_b
        stall_mask = STALL_LOG - 1
        pct_step_ns = PCT_REFRESH_NS // len(self._hists)
        cmd_budget = self.cmd_budget_ns
        step_budget = self.step_budget_ns
        cmd_events = self.cmd_sock.getsockopt
        EVENTS, POLLIN = zmq.EVENTS, zmq.POLLIN
        t_start = clk()
        self.t_start_ns = t_start
        self.t_stats_reset_ns = t_start
        next_stats = t_start + int(STATS_PERIOD_S * 1e9)
        nxt = t_start + period
        self._pct_next_ns = t_start
        t_spare = 0
        t_prev = t_start  # end of the previous tick (start of a stall window)
        cmd_ran = False  # the previous spare time ran a command step (overruns after it are counted apart)
        work_bins = self.work.bins
        work_h = self.work
        while True:
            # ---- wait for the deadline: coarse sleep, then spin --------------------------------------
            tw = clk()
            if t_spare:  # time the spare-time jobs of the previous tick took
                w = tw - t_spare
                i = w // bin_ns if w < fine_ns else coarse_off + w // coarse_ns
                work_bins[i if i < nb else nb] += 1
                work_h.count += 1
                if w > work_h.max_ns:
                    work_h.max_ns = w
            rem = nxt - tw
            if rem > spin:
                sleep((rem - spin) * 1e-9)
            t0 = clk()
            while t0 < nxt:
                t0 = clk()
            late = t0 - nxt
            # ---- one cycle (RT path) -------------------------------------------------------------------
            y = nan
            st = self._st
            try:
                y = read()
                if st == ST_RUN:
                    if ylo <= y <= yhi:
                        tr = self._traj
                        if tr is None:
                            r = self._ref
                            seg = 0
                        else:
                            ti = self._ti
                            r = tr[ti]
                            if ti >= self._rec_lo:
                                j = ti - self._rec_lo
                                self._rec_yd[j] = r
                                self._rec_y[j] = y
                            seg = 1 if ti < self._seg_hold else (2 if ti < self._seg_raster else 3)
                            ti += 1
                            self._ti = ti
                            self._ref = r
                            if ti >= self._traj_n:
                                self._traj = None
                                self._traj_done = True
                        u = self._update(y, r)
                        write(u)
                    else:
                        r = self._ref
                        u = self._enter_fault(f"measurement y={y!r} um outside [{ylo:g}, {yhi:g}] um", y)
                        write(u)
                        seg = 4
                elif st == ST_FAULT:
                    r = self._ref
                    u = safe_u
                    write(u)
                    seg = 4
                else:  # stopping: open-loop raised-cosine ramp of the drive to the safe value
                    r = self._ref
                    k = self._stop_k + 1
                    n = self._stop_n
                    if k >= n or not (ylo <= y <= yhi):
                        u = safe_u
                        self._stop_done = True
                    else:
                        u0 = self._stop_u0
                        u = u0 + (safe_u - u0) * (0.5 - 0.5 * cos(pi * k / n))
                    self._stop_k = k
                    write(u)
                    seg = 5
            except Exception as e:  # noqa: BLE001 - anything in the cycle: fault, output to safe
                r = self._ref
                u = self._enter_fault(f"exception in the cycle: {type(e).__name__}: {e}", y)
                seg = 4
                if st == self.ST_STOPPING:
                    self._stop_done = True
            self._y = y
            self._u = u
            ctrl = self.ctrl
            bi = self._bi
            c_t[bi] = (t0 - t_start) * 1e-9
            c_yd[bi] = r
            c_y[bi] = y
            c_u[bi] = u
            c_ym1[bi] = ctrl.y_m1
            c_ym2[bi] = ctrl.y_m2
            c_kd[bi] = ctrl.kd
            c_kt[bi] = ctrl.kt
            c_e1[bi] = ctrl.eps1
            c_e2[bi] = ctrl.eps2
            c_err[bi] = ctrl.e2
            c_seg[bi] = seg
            c_scan[bi] = self._scan_col
            self._bi = bi + 1
            self.seq += 1
            t1 = clk()
            # ---- timing bookkeeping -------------------------------------------------------------------
            comp = t1 - t0
            i = late // bin_ns if late < fine_ns else coarse_off + late // coarse_ns
            late_bins[i if i < nb else nb] += 1
            i = comp // bin_ns if comp < fine_ns else coarse_off + comp // coarse_ns
            comp_bins[i if i < nb else nb] += 1
            late_h.sum_ns += late
            comp_h.sum_ns += comp
            late_h.count += 1
            comp_h.count += 1
            if late > late_h.max_ns:
                late_h.max_ns = late
            if comp > comp_h.max_ns:
                comp_h.max_ns = comp
            self.ticks += 1
            deadline = nxt
            nxt += period
            if t1 >= nxt:  # overrun: skip to the next future deadline, never burst
                kmiss = (t1 - nxt) // period + 1
                nxt += kmiss * period
                self.missed += kmiss
                self.overruns += 1
                if cmd_ran:
                    self.overruns_after_cmd += 1
                    self.missed_after_cmd += kmiss
                over = t1 - deadline
                if over > STALL_NS:
                    self.stalls += 1
                    if over > self.longest_stall_ns:
                        self.longest_stall_ns = over
                    j = self._stall_n & stall_mask
                    stall_a[j] = t_prev
                    stall_b[j] = t1
                    self._stall_n += 1
            # ---- spare time -------------------------------------------------------------------------------
            t_spare = t1
            t_prev = t1
            cmd_ran = False
            if self._bi >= B:
                self._flush_block()
            if self._stop_done:
                break
            if self._traj_done:
                self._finish_traj()
            if self._signal:
                sig, self._signal = self._signal, 0
                if self._st != self.ST_STOPPING:
                    self._begin_stop(signal.Signals(sig).name)
                else:
                    self._stop_k = self._stop_n  # a second signal: straight to the safe value
            if self._events and nxt - clk() > 20_000:
                self._send_event(self._events.pop(0))
            if self._builder is not None:
                self._build_wait += 1
                if nxt - clk() > self.build_budget_ns or self._build_wait > STARVE_TICKS:
                    self._build_step()
            # commands: looked for after every tick, answered in this tick's spare time while it has room;
            # a reply built in steps (status) goes on in the same tick, one budget check per step
            if self._cmd_job is not None or cmd_events(EVENTS) & POLLIN:
                self._cmd_wait += 1
                n_cmd = 0
                while True:
                    if self._cmd_job is not None:
                        if not (nxt - clk() > step_budget or self._cmd_wait > STARVE_TICKS):
                            break
                        cmd_ran = True
                        self._step_cmd_job()
                        continue
                    if (n_cmd >= MAX_CMDS_PER_TICK or not cmd_events(EVENTS) & POLLIN
                            or not (nxt - clk() > cmd_budget or self._cmd_wait > STARVE_TICKS)):
                        break
                    self._cmd_wait = 0
                    cmd_ran = True
                    self._poll_command()
                    if self._shutdown_requested and self._st != self.ST_STOPPING:
                        self._begin_stop("shutdown command")
                    n_cmd += 1
                if cmd_ran:
                    self.cmd_ticks += 1
            if self.ticks & 127 == 0:
                self._poll_worker()
            # timing percentiles: one histogram re-summarised per step (~15 us), each every PCT_REFRESH_NS
            if t1 >= self._pct_next_ns and nxt - clk() > step_budget:
                self._refresh_pct_step()
                self._pct_next_ns = t1 + pct_step_ns
            if t1 >= next_stats:
                self._stats_due = True
                next_stats = t1 + int(STATS_PERIOD_S * 1e9)
            if self._stats_due:
                self._stats_wait += 1
                if nxt - clk() > step_budget or self._stats_wait > STARVE_TICKS:
                    self._stats_due = False
                    self._stats_wait = 0
                    self._send_stats()
            if self.ticks & 1023 == 512:
                if gc.get_count()[0] > GC_YOUNG_THRESHOLD and nxt - clk() > self.gc_budget_ns:
                    gc.collect(0)
                    self.gc_young_runs += 1

    # ---- state changes ---------------------------------------------------------------------------------
    def _enter_fault(self, reason: str, y: float) -> float:
        """Fault: output to the safe value at once, any trajectory aborted. Returns the value to write."""
        self._st = self.ST_FAULT
        self.fault = {"reason": reason, "seq": self.seq, "y_um": y, "t_s": (time.perf_counter_ns() -
                                                                            self.t_start_ns) * 1e-9}
        try:
            self.hal.safe_state()
        except Exception:  # noqa: BLE001, S110 - nothing more to do; the next writes are the safe value
            pass
        self._abort_trajectory("fault: " + reason)
        return self.safe_u

    def _abort_trajectory(self, why: str) -> str | None:
        """Stop any trajectory where it is (the reference stays at its present value)."""
        what = None
        if self._builder is not None:
            self._builder = None
            what = "preparing " + (self._traj_kind or "")
        if self._traj is not None:
            self._traj = None
            what = self._traj_kind
        self._traj_done = False
        self._rec_lo = 1 << 62
        self._scan_col = 0
        if self.scan is not None:
            sc = self.scan
            self.scan = None
            self._queue_event({"event": "scan_aborted", "scan_id": sc["scan_id"], "reason": why,
                               "params": sc["params"], "seq": self.seq})
            what = "scan"
        self._traj_kind = None
        return what

    def _begin_stop(self, reason: str) -> None:
        self._abort_trajectory("shutdown")
        self._stop_reason = reason
        self._stop_u0 = self._u if self._st == self.ST_RUN else self.safe_u
        self._stop_n = int(round(self.cfg.loop.ramp_to_safe_s / self.ts_s))
        self._stop_k = 0
        self._st = self.ST_STOPPING
        self._queue_event({"event": "stopping", "reason": reason, "seq": self.seq, "u_v": self._u,
                           "ramp_s": self.cfg.loop.ramp_to_safe_s})

    # ---- trajectories ------------------------------------------------------------------------------------
    def _start_builder(self, plan: TrajPlan, kind: str) -> None:
        self._traj_kind = kind
        self._builder = self._build_gen(plan)
        self._build_wait = 0

    def _build_gen(self, plan: TrajPlan):
        traj: list = []
        for ch in trajectory_chunks(plan):
            traj.extend(ch)
            yield
        m = metric_tail(plan) if plan.n_scan else 0
        rec_yd, rec_y = array("d"), array("d")
        step = 8192
        for a in range(0, m, step):
            z = bytes(8 * min(step, m - a))
            rec_yd.frombytes(z)
            rec_y.frombytes(z)
            yield
        # install: the next tick plays sample 0
        self._rec_yd, self._rec_y = rec_yd, rec_y
        self._rec_lo = plan.n - m if m else 1 << 62
        self._seg_hold = plan.n_ramp
        self._seg_raster = plan.n_ramp + plan.n_hold
        self._traj_n = plan.n
        self._ti = 0
        self._traj_done = False
        if self.scan is not None:
            sc = self.scan
            sc["state"] = "running"
            sc["seq_start"] = self.seq
            sc["seq_hold"] = self.seq + plan.n_ramp
            sc["controller_start"] = self.ctrl.name
            sc["kd_start"], sc["kt_start"] = self.ctrl.kd, self.ctrl.kt
            self._scan_col = sc["scan_id"]
        if plan.n == 0:
            self._builder = None
            self._traj = None
            self._traj_done = self.scan is not None
            if not self._traj_done:
                self._traj_kind = None
            return
        self._traj = traj
        self._builder = None

    def _build_step(self) -> None:
        b = self._builder
        try:
            next(b)
        except StopIteration:
            self._builder = None
        except Exception as e:  # noqa: BLE001
            self._builder = None
            self._abort_trajectory(f"trajectory failed: {e}")
        self._build_wait = 0

    def _finish_traj(self) -> None:
        """A trajectory ended (tick set _traj_done). Scans: flush telemetry, hand samples to the worker."""
        self._traj_done = False
        self._scan_col = 0
        kind = self._traj_kind
        self._traj_kind = None
        if kind != "scan" or self.scan is None:
            return
        sc = self.scan
        self.scan = None
        sc["state"] = "computing"
        sc["seq_end"] = self.seq  # one past the last sample of the scan
        c = self.ctrl
        sc.update(controller_end=c.name, kd_end=c.kd, kt_end=c.kt,
                  load_g=self._true_load(), missed_total=self.missed)
        if self._bi:
            self._flush_block()
        yd, y = self._rec_yd.tobytes(), self._rec_y.tobytes()
        self._rec_lo = 1 << 62
        p = sc["params"]
        meta = {"scan_id": sc["scan_id"], "ts_s": self.ts_s, "freq_hz": p["freq_hz"],
                "periods": min(2.0, p["periods"])}
        self._metrics_jobs[sc["scan_id"]] = sc
        self.last_scan = sc
        if not self.worker.submit(meta, yd, y):
            self._pending_job = (meta, yd, y)
            self._pending_since = time.monotonic()

    def _poll_worker(self) -> None:
        if self._pending_job is not None:
            meta, yd, y = self._pending_job
            if self.worker.submit(meta, yd, y):
                self._pending_job = None
            elif not self.worker.alive or time.monotonic() - self._pending_since > 3.0:
                self._pending_job = None
                self._metrics_inline(meta, yd, y)
        if self._metrics_jobs:
            for res in self.worker.poll():
                self._scan_result(res, inline=False)

    def _metrics_inline(self, meta, yd, y) -> None:
        import numpy as np  # noqa: PLC0415

        from mrairc_rt.control.metrics import scan_metrics  # noqa: PLC0415

        res = {"scan_id": meta["scan_id"]}
        try:
            res["metrics"] = scan_metrics(np.frombuffer(yd), np.frombuffer(y), meta["ts_s"], meta["freq_hz"],
                                          meta["periods"]).as_dict()
        except Exception as e:  # noqa: BLE001
            res["error"] = f"{type(e).__name__}: {e}"
        self._scan_result(res, inline=True)

    def _scan_result(self, res: dict, inline: bool) -> None:
        sc = self._metrics_jobs.pop(res.get("scan_id"), None)
        if sc is None:
            return
        sc["state"] = "finished"
        sc["metrics"] = res.get("metrics")
        if "error" in res:
            sc["metrics_error"] = res["error"]
        sc["metrics_inline"] = inline
        ev = {"event": "scan_finished"}
        ev.update(sc)
        self._queue_event(ev)

    # ---- telemetry ---------------------------------------------------------------------------------------
    def _flush_block(self) -> None:
        t0 = time.perf_counter_ns()
        n = self._bi
        m = self._block_map
        m["seq0"] = self.seq - n
        m["n"] = n
        m["controller"] = self.ctrl.name
        m["load_est_g"] = getattr(self.ctrls["mrairc"], "load_est_g", None)
        if n == self.block:
            payload = self._packer.pack(m)
        else:  # partial block (end of a scan / shutdown): slices, off the per-tick path
            mm = dict(m)
            for k, v in self._cols.items():
                mm[k] = v[:n]
            payload = self._packer.pack(mm)
        self._bi = 0
        try:
            self.pub.send_multipart((proto.TOPIC_TEL, payload), flags=zmq.NOBLOCK)
            self.blocks_sent += 1
        except zmq.ZMQError:
            self.tel_send_errors += 1
        self.flush_h.add(time.perf_counter_ns() - t0)

    def _queue_event(self, ev: dict) -> None:
        ev.setdefault("t_s", (time.perf_counter_ns() - self.t_start_ns) * 1e-9)
        self._events.append(proto.encode_reply(ev))

    def _send_event(self, payload: bytes) -> None:
        try:
            self.pub.send_multipart((proto.TOPIC_EVT, payload), flags=zmq.NOBLOCK)
            self.events_sent += 1
        except zmq.ZMQError:
            self.tel_send_errors += 1

    def _refresh_pct_step(self) -> None:
        """Spare time: recompute the percentiles of the next histogram in turn (one numpy cumsum + search)."""
        i = self._pct_i
        name, h = self._hists[i]
        self._pct_i = (i + 1) % len(self._hists)
        self._pct_refresh(name, h)

    _PCT_KEYS = {"late": ("late_p50_us", "late_p99_us", "late_p999_us"),
                 "compute": ("compute_p50_us", "compute_p99_us", "compute_p999_us"),
                 "work": (None, "spare_work_p99_us", "spare_work_p999_us"),
                 "flush": ("tel_flush_p50_us", "tel_flush_p99_us", None),
                 "cmd": ("cmd_step_p50_us", "cmd_step_p99_us", None)}

    def _pct_refresh(self, name: str, h: rt.Histogram) -> None:
        now = time.perf_counter_ns()
        ps = h.percentiles_ns((50, 99, 99.9)) if h.count else (None, None, None)
        self._set_pct(name, tuple(None if v is None else round(v / 1000.0, 3) for v in ps), now)

    def _set_pct(self, name: str, values: tuple, now: int) -> None:
        self._pct[name] = values
        self._pct_ns[name] = now
        for k, v in zip(self._PCT_KEYS[name], values):
            if k is not None:
                self._pct_fields[k] = v

    def _timing_gen(self):
        """Exact timing figures: every histogram re-summarised now, one per step (each ~15 us)."""
        for name, h in self._hists:
            self._pct_refresh(name, h)
            yield
        return self._timing_now()

    def _timing_now(self) -> dict:
        """The timing figures at once: live counters, max, mean and counts; percentiles from the cache
        (each refreshed in spare time at least every PCT_REFRESH_NS; ``percentiles_age_ms`` says how old the
        oldest one is)."""
        now = time.perf_counter_ns()
        late, comp = self.late, self.compute
        n_l, n_c = late.count, comp.count
        d = {"ticks": self.ticks, "missed": self.missed,
             "miss_rate": self.missed / max(1, self.ticks + self.missed),
             "overruns": self.overruns, "stalls": self.stalls,
             "overruns_after_cmd": self.overruns_after_cmd, "missed_after_cmd": self.missed_after_cmd,
             "cmd_ticks": self.cmd_ticks,
             "longest_stall_ms": round(self.longest_stall_ns * 1e-6, 3),
             "late_max_us": round(late.max_ns * 1e-3, 3) if n_l else None,
             "late_mean_us": round(late.sum_ns / n_l * 1e-3, 3) if n_l else None, "late_overflow": late.overflow,
             "compute_max_us": round(comp.max_ns * 1e-3, 3) if n_c else None,
             "compute_mean_us": round(comp.sum_ns / n_c * 1e-3, 3) if n_c else None}
        d.update(self._pct_fields)
        h = self.work
        d["spare_work_max_us"] = round(h.max_ns * 1e-3, 3) if h.count else None
        h = self.flush_h
        d["tel_flush_max_us"] = round(h.max_ns * 1e-3, 3) if h.count else None
        h = self.cmd_h
        d["cmd_step_max_us"] = round(h.max_ns * 1e-3, 3) if h.count else None
        d["percentiles_age_ms"] = round((now - min(self._pct_ns.values())) * 1e-6, 3)
        d.update(self._timing_static)
        d["since_s"] = round((now - self.t_stats_reset_ns) * 1e-9, 3)
        return d

    def timing(self) -> dict:
        return _run(self._timing_gen())

    def stall_log(self) -> dict:
        """The most recent stall episodes (at most STALL_LOG) since the last reset_stats, oldest first."""
        n = self._stall_n
        k = min(n, STALL_LOG)
        eps = [[self._stall_a[j & (STALL_LOG - 1)], self._stall_b[j & (STALL_LOG - 1)]] for j in range(n - k, n)]
        return {"clock": "CLOCK_MONOTONIC ns", "episodes": eps, "dropped": n - k}

    def _send_stats(self) -> None:
        d = self._timing_now()
        t0, m0, s0 = self._stats_last
        d.update({"interval_ticks": self.ticks - t0, "interval_missed": self.missed - m0,
                  "interval_stalls": self.stalls - s0, "state": self._ST_NAMES[self._st], "seq": self.seq,
                  "blocks_sent": self.blocks_sent, "tel_send_errors": self.tel_send_errors,
                  "commands": self.n_cmds, "command_errors": self.n_cmd_errors,
                  "uptime_s": round((time.perf_counter_ns() - self.t_start_ns) * 1e-9, 3)})
        d.update(self._gains())
        self._stats_last = (self.ticks, self.missed, self.stalls)
        try:
            self.pub.send_multipart((proto.TOPIC_STATS, proto.encode_reply(d)), flags=zmq.NOBLOCK)
            self.stats_sent += 1
        except zmq.ZMQError:
            self.tel_send_errors += 1

    # ---- commands ------------------------------------------------------------------------------------------
    def _poll_command(self) -> None:
        t0 = time.perf_counter_ns()
        sock = self.cmd_sock
        if not sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            return
        try:
            frames = sock.recv_multipart(zmq.NOBLOCK)
        except zmq.ZMQError:
            return
        # ROUTER envelope: identity, then (REQ) an empty delimiter; the body follows
        try:
            d = frames.index(b"", 1)
            env, body = frames[:d + 1], frames[d + 1:]
        except ValueError:
            env, body = frames[:1], frames[1:]
        reply = self.handle(body)
        if isinstance(reply, (dict, bytes)):
            self._send_reply(env, reply)
            self.cmd_h.add(time.perf_counter_ns() - t0)
        else:  # a generator: stepped in spare time (this tick's if it has room), replied when it returns
            self._cmd_job = (env, reply)
            self._cmd_wait = 0
            self.cmd_h.add(time.perf_counter_ns() - t0)

    def _send_reply(self, env: list, reply: dict | bytes) -> None:
        raw = reply if isinstance(reply, bytes) else proto.encode_reply(reply)
        try:
            self.cmd_sock.send_multipart(env + [raw], flags=zmq.NOBLOCK)
        except zmq.ZMQError:
            self.n_reply_drops += 1

    def _step_cmd_job(self) -> None:
        env, gen = self._cmd_job
        self._cmd_wait = 0
        t0 = time.perf_counter_ns()
        try:
            next(gen)
            self.cmd_h.add(time.perf_counter_ns() - t0)
            return
        except StopIteration as e:
            reply = e.value  # a dict, or the encoded reply (bytes)
        except Exception as e:  # noqa: BLE001
            self.n_cmd_errors += 1
            reply = proto.error_reply(f"internal error: {type(e).__name__}: {e}")
        self._cmd_job = None
        self._send_reply(env, reply)
        self.cmd_h.add(time.perf_counter_ns() - t0)

    def handle(self, body: list):
        """One request (list of body frames) -> reply dict, or a generator stepped in spare time that returns
        the reply (a dict, or already encoded bytes): status, whose steps are each budget-checked. Never
        raises; never changes state on error."""
        self.n_cmds += 1
        cmd = None
        try:
            if len(body) != 1:
                raise ProtocolError(f"a request must be exactly one frame (got {len(body)})")
            cmd, params = proto.decode_request(body[0], self.max_req)
            p = proto.validate(cmd, params, self.bounds)
            proto.check_state(cmd, self._ST_NAMES[self._st], self.scan is not None,
                              self.fault["reason"] if self.fault else None)
            return self._handlers[cmd](p)
        except ProtocolError as e:
            self.n_cmd_errors += 1
            return proto.error_reply(str(e), cmd)
        except (ValueError, TypeError) as e:
            self.n_cmd_errors += 1
            return proto.error_reply(f"{cmd}: {e}", cmd)
        except Exception as e:  # noqa: BLE001 - a bug in a handler must not kill the loop
            self.n_cmd_errors += 1
            return proto.error_reply(f"{cmd}: internal error: {type(e).__name__}: {e}", cmd)

    def _true_load(self):
        from hal.base import CAP_TRUE_LOAD  # noqa: PLC0415

        return self.hal.true_load_g() if CAP_TRUE_LOAD in self.hal.capabilities else None

    def _mode(self) -> str:
        if self._st == self.ST_FAULT:
            return "fault"
        if self._st == self.ST_STOPPING:
            return "stopping"
        if self._builder is not None:
            return "preparing"
        if self._traj is not None:
            return "scan" if self._traj_kind == "scan" else "move"
        return "hold"

    def _law(self) -> str:
        m = self.ctrls["mrairc"]
        return "mmst" if hasattr(m, "load_est_g") else m.p.law

    def _gains(self) -> dict:
        m = self.ctrls["mrairc"]
        c = self.ctrl
        d = {"kd": c.kd, "kt": c.kt, "gamma_d": m.p.gamma_d, "gamma_t": m.p.gamma_t, "adapting": m.adapting,
             "law": self._law()}
        if hasattr(m, "load_est_g"):
            d["load_est_g"] = m.load_est_g
        return d

    def _static_status(self) -> dict:
        """The parts of status that do not change once the loop runs (built and packed once, on the first
        status)."""
        if self._status_static is None:
            rts = self.rt_extra + ([] if self.rt_setup is None else self.rt_setup.steps)
            self._status_static = dict(
                version=proto.PROTOCOL_VERSION, pid=os.getpid(), driver=self.cfg.hal.driver,
                rt=[s.as_dict() for s in rts], warnings=[s.warning for s in rts if s.warning],
                endpoints={"command": self.command_endpoint, "telemetry": self.telemetry_endpoint},
                rate_hz=self.cfg.loop.rate_hz, safe_u_v=self.safe_u, ramp_um_s=self.bounds.ramp_um_s,
                y_fault_um=[self.y_lo, self.y_hi])
            self._status_static_packed = proto.pack_map_items(self._status_static)
        return self._status_static

    def _status_reply(self, timing: dict, full: bool = False) -> dict:
        """The changing part of the status map (``full``: with the fixed part, see _static_status)."""
        c = self.ctrl
        hal = self.hal
        sc = self.scan
        ls = self.last_scan
        d = proto.ok_reply("status")
        static = self._static_status()
        if full:
            d.update(static)
        d.update(
            state=self._ST_NAMES[self._st], mode=self._mode(), fault=self.fault, controller=c.name, y_um=self._y,
            y_d_um=self._ref, u_v=self._u, saturated=c.saturated, load_g=self._true_load(),
            seq=self.seq, scan=None if sc is None else {k: sc[k] for k in ("scan_id", "state", "params")},
            last_scan=None if ls is None else {
                k: ls.get(k) for k in ("scan_id", "state", "metrics", "controller_end", "load_g")},
            hal=hal.info(), timing=timing,
            telemetry={"blocks_sent": self.blocks_sent, "events_sent": self.events_sent,
                       "stats_sent": self.stats_sent, "send_errors": self.tel_send_errors,
                       "block": self.block},
            commands={"handled": self.n_cmds, "errors": self.n_cmd_errors, "reply_drops": self.n_reply_drops},
            metrics_worker=self.worker.alive, gc_young_runs=self.gc_young_runs)
        d.update(self._gains())
        return d

    def _cmd_status(self, p: dict):
        """Answered at once (timing percentiles from the spare-time cache, ~10 us); ``fresh`` recomputes the
        percentiles first and ``histograms`` adds the raw bins, both over a few ticks (a generator)."""
        if not (p.get("fresh") or p.get("histograms")):
            return self._status_quick(bool(p.get("stall_log")))
        return self._status_gen(p)

    def _status_quick(self, stall_log: bool):
        """Two steps (each ~10-40 us, budget-checked; usually both in the tick the request arrived in):
        the map from the live fields and the cached percentiles, then its encoding (fixed part pre-packed).
        A cache entry that cannot stand for its histogram (computed while it was empty, or refreshing starved
        for 4 refresh periods) is recomputed first, one per step."""
        now = time.perf_counter_ns()
        for name, h in self._hists:
            if (self._pct[name][0] is None and h.count) or now - self._pct_ns[name] > 4 * PCT_REFRESH_NS:
                self._pct_refresh(name, h)
                yield
        d = self._status_reply(self._timing_now())
        if stall_log:
            d["stall_log"] = self.stall_log()
        yield
        return proto.join_map_items(*self._status_static_packed, d)

    def _status_gen(self, p: dict):
        timing = yield from self._timing_gen()
        d = self._status_reply(timing, full=True)
        if p.get("stall_log"):
            d["stall_log"] = self.stall_log()
        if p.get("histograms"):
            yield
            d["histograms"] = {"late_ns": self.late.sparse(), "bin_ns": self.late.bin_ns}
            yield
            d["histograms"]["compute_ns"] = self.compute.sparse()
        return d

    def _cmd_set_controller(self, p: dict) -> dict:
        new = self.ctrls[p["controller"]]
        old = self.ctrl
        if new is old:
            return proto.ok_reply("set_controller", controller=new.name, changed=False, **self._gains())
        new.take_over(old)
        self.ctrl = new
        self._update = new.update
        return proto.ok_reply("set_controller", controller=new.name, changed=True, previous=old.name,
                              **self._gains())

    def _cmd_set_gains(self, p: dict) -> dict:
        m = self.ctrls["mrairc"]
        newp = None
        g = {k: p[k] for k in ("gamma_d", "gamma_t") if k in p}
        if g:
            newp = dataclasses.replace(m.p, **g)  # validates (raises ValueError with a message)
        if "kd" in p or "kt" in p:
            self.ctrl.set_gains(kd=p.get("kd"), kt=p.get("kt"))  # validates, then assigns both
        if newp is not None:
            m.p = newp
        return proto.ok_reply("set_gains", controller=self.ctrl.name, **self._gains())

    def _cmd_adapt(self, p: dict) -> dict:
        m = self.ctrls["mrairc"]
        mode = p["mode"]
        if mode == "run":
            m.adapting = True
        elif mode == "freeze":
            m.adapting = False
        else:
            m.reset_gains()
        return proto.ok_reply("adapt", mode=mode, active=self.ctrl is m, **self._gains())

    def _cmd_set_setpoint(self, p: dict) -> dict:
        self._abort_trajectory("replaced by a new setpoint")  # the reference stays where it is
        plan = plan_move(self._ref, p["y_um"], p["ramp_um_s"], self.ts_s)
        self._start_builder(plan, "move")
        return proto.ok_reply("set_setpoint", y_um=p["y_um"], from_um=plan.y0, ramp_um_s=p["ramp_um_s"],
                              duration_s=plan.duration_s, samples=plan.n)

    def _cmd_start_scan(self, p: dict) -> dict:
        self._abort_trajectory("replaced by a scan")
        plan = plan_scan(self._ref, p["offset_um"], p["freq_hz"], p["amplitude_um"], p["periods"], p["hold_s"],
                         p["ramp_um_s"], self.ts_s)
        for c in self.ctrls.values():  # the MMST law schedules its gains by scan frequency
            if hasattr(c, "set_scan_freq"):
                c.set_scan_freq(p["freq_hz"])
        self._scan_seq += 1
        sid = self._scan_seq
        self.scan = {"scan_id": sid, "state": "preparing", "params": p, "samples": plan.n,
                     "n_ramp": plan.n_ramp, "n_hold": plan.n_hold, "n_scan": plan.n_scan, "ts_s": self.ts_s,
                     "load_g_start": self._true_load()}
        self._start_builder(plan, "scan")
        return proto.ok_reply("start_scan", scan_id=sid, params=p, samples=plan.n, n_ramp=plan.n_ramp,
                              n_hold=plan.n_hold, n_scan=plan.n_scan, duration_s=plan.duration_s,
                              from_um=plan.y0)

    def _cmd_stop(self, p: dict) -> dict:
        what = self._abort_trajectory("stop command")
        return proto.ok_reply("stop", stopped=what, y_d_um=self._ref)

    def _cmd_set_load(self, p: dict) -> dict:
        self.hal.set_load(p["load_g"])  # validated: the driver declares CAP_SETTABLE_LOAD (protocol.Bounds)
        return proto.ok_reply("set_load", load_g=self._true_load())

    def _cmd_reset_fault(self, p: dict) -> dict:
        y = self._y
        if not (self.y_lo <= y <= self.y_hi):
            raise ProtocolError(f"reset_fault: the measurement y={y!r} um is still outside "
                                f"[{self.y_lo:g}, {self.y_hi:g}] um")
        old = self.fault
        self.ctrl.reset(y, self.safe_u, y)  # bumpless from the safe output, holding where the stage is
        self._ref = y
        self.fault = None
        self._st = self.ST_RUN
        return proto.ok_reply("reset_fault", cleared=old, y_um=y)

    def _cmd_reset_stats(self, p: dict) -> dict:
        self._reset_counters()
        return proto.ok_reply("reset_stats")

    def _cmd_shutdown(self, p: dict) -> dict:
        self._shutdown_requested = True
        return proto.ok_reply("shutdown", ramp_to_safe_s=self.cfg.loop.ramp_to_safe_s)

    # ---- tear-down -------------------------------------------------------------------------------------------
    def _teardown(self) -> int:
        hal = self.hal
        u_last = self._u
        if self._cmd_job is not None:  # finish a reply in progress (e.g. a status asked during the ramp)
            env, gen = self._cmd_job
            self._cmd_job = None
            try:
                reply = _run(gen)
            except Exception as e:  # noqa: BLE001
                reply = proto.error_reply(f"internal error: {type(e).__name__}: {e}")
            self._send_reply(env, reply)
        try:
            hal.safe_state()
        except Exception:  # noqa: BLE001, S110
            pass
        gc.enable()
        rt.drop_realtime()
        if self._bi:
            self._flush_block()
        final = {"event": "exit", "reason": self._stop_reason, "u_v": u_last, "safe_u_v": self.safe_u,
                 "at_safe": u_last == self.safe_u, "seq": self.seq, "ticks": self.ticks, "missed": self.missed,
                 "stalls": self.stalls}
        try:
            hal.deactivate()
        except Exception as e:  # noqa: BLE001
            final["deactivate_error"] = str(e)
        try:
            hal.close()
        except Exception as e:  # noqa: BLE001
            final["close_error"] = str(e)
        final["hal_state"] = hal.state.value
        final["hal"] = hal.info()
        for ev in self._events:
            self._send_event(ev)
        self._events.clear()
        self._send_event(proto.encode_reply(final))
        self.worker.close()
        self.cmd_sock.close(0)
        self.pub.close(500)
        self.ctx.term()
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
        w = getattr(self, "worker", None)
        if w is not None:
            try:
                w.close()
            except Exception:  # noqa: BLE001, S110
                pass


def _run(gen):
    """Run a step generator to completion (outside the loop) and return its value."""
    try:
        while True:
            next(gen)
    except StopIteration as e:
        return e.value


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
    d = Daemon(cfg, args.command_endpoint, args.telemetry_endpoint, args.config)
    return d.run()


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="mrairc-rt daemon", description=__doc__.split("\n")[0])
    add_arguments(_p)
    sys.exit(main(_p.parse_args()))
