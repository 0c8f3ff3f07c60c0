"""Real-time process setup helpers and the loop's latency histograms.

Every setup step is *best effort*: it returns an ``RtStep`` saying what it managed, and a warning string when
it could not do it (no permission, no device, ...). The daemon prints the warnings to stderr at start-up and
lists all steps in ``status``; a missing step is never a failure (the loop then simply degrades).

Steps (Linux):

* ``affinity``      pin the calling thread to one CPU (default: the last CPU the process may use);
* ``sched_fifo``    SCHED_FIFO at the configured priority (needs root, CAP_SYS_NICE or RLIMIT_RTPRIO);
* ``mlockall``      ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through libc (needs CAP_IPC_LOCK or an unlimited
                    RLIMIT_MEMLOCK; skipped otherwise, because with MCL_FUTURE a finite limit would make later
                    allocations fail);
* ``cpu_dma_latency`` ``/dev/cpu_dma_latency`` held open with 0 written (keeps the CPU out of deep C-states
                    for as long as the file stays open);
* ``timerslack``    ``prctl(PR_SET_TIMERSLACK, 1)`` (1 ns) so ``time.sleep`` wakes on time without SCHED_FIFO;
* ``gc``            ``gc.collect(); gc.freeze(); gc.disable()``: no collector pauses on the RT path.

``Histogram`` is the per-tick latency histogram: preallocated integer bins (``array('q')``), 1 us wide by
default, optionally coarser (10 us) above ``fine_max_us`` so that percentiles stay cheap with a long range,
plus one overflow bin; exact max; percentiles computed only when asked (status / stats), never on the RT
path.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import resource
import struct
from array import array
from dataclasses import dataclass, field

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
CAP_IPC_LOCK = 14
CAP_SYS_NICE = 23


@dataclass
class RtStep:
    name: str
    ok: bool
    detail: str = ""
    warning: str | None = None

    def as_dict(self) -> dict:
        return {"name": self.name, "ok": self.ok, "detail": self.detail, "warning": self.warning}


@dataclass
class RtSetup:
    """What the real-time setup managed; keeps the cpu_dma_latency file open while alive."""

    cpu: int | None = None
    steps: list[RtStep] = field(default_factory=list)
    dma_file: object = None

    def add(self, step: RtStep) -> RtStep:
        self.steps.append(step)
        return step

    @property
    def warnings(self) -> list[str]:
        return [s.warning for s in self.steps if s.warning]

    def as_dict(self) -> dict:
        return {"cpu": self.cpu, "steps": [s.as_dict() for s in self.steps], "warnings": self.warnings}

    def release(self) -> None:
        f, self.dma_file = self.dma_file, None
        if f is not None:
            try:
                f.close()
            except OSError:
                pass


# ---- helpers ------------------------------------------------------------------------------------------------
def _libc():
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


def allowed_cpus() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return list(range(os.cpu_count() or 1))


def pick_cpu(cpu: int | None) -> int:
    """The CPU to pin the loop to: ``cpu`` if given, else the last CPU this process may run on."""
    cpus = allowed_cpus()
    if cpu is None:
        return cpus[-1]
    return int(cpu)


def has_capability(bit: int) -> bool:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except OSError:
        pass
    return os.geteuid() == 0


# ---- steps --------------------------------------------------------------------------------------------------
def pin_cpu(cpu: int) -> RtStep:
    """Pin the *calling thread* to ``cpu`` (threads created before keep their own affinity)."""
    try:
        os.sched_setaffinity(0, {cpu})
        return RtStep("affinity", True, f"pinned to CPU {cpu}")
    except (AttributeError, OSError, ValueError) as e:
        return RtStep("affinity", False, str(e), f"could not pin the loop to CPU {cpu}: {e} "
                                                  f"(allowed CPUs: {allowed_cpus()})")


def confine_to_other_cpus(rt_cpu: int) -> RtStep:
    """Restrict the calling thread to every allowed CPU except ``rt_cpu``; threads and processes created
    afterwards (ZeroMQ's I/O thread, the metrics worker) inherit it and stay off the loop's CPU."""
    others = set(allowed_cpus()) - {rt_cpu}
    if not others:
        return RtStep("helpers_off_rt_cpu", False, "only one CPU: helpers share the loop's CPU",
                      None)
    try:
        os.sched_setaffinity(0, others)
        return RtStep("helpers_off_rt_cpu", True, f"I/O thread and worker on CPUs {sorted(others)}")
    except (AttributeError, OSError) as e:
        return RtStep("helpers_off_rt_cpu", False, str(e), None)


def rt_throttling() -> str:
    try:
        with open("/proc/sys/kernel/sched_rt_runtime_us") as f:
            runtime = int(f.read())
        with open("/proc/sys/kernel/sched_rt_period_us") as f:
            per = int(f.read())
    except (OSError, ValueError):
        return "unknown"
    if runtime < 0:
        return "off"
    return f"{runtime} us per {per} us"


def set_fifo(priority: int) -> RtStep:
    if priority <= 0:
        return RtStep("sched_fifo", False, "disabled by config (sched_fifo_priority=0)", None)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return RtStep("sched_fifo", True, f"SCHED_FIFO priority {priority} (RT throttling: {rt_throttling()})")
    except (AttributeError, OSError) as e:
        return RtStep("sched_fifo", False, str(e),
                      f"SCHED_FIFO {priority} not permitted ({e}); running SCHED_OTHER. Run as root, or give "
                      f"CAP_SYS_NICE / RLIMIT_RTPRIO (docker: --cap-add SYS_NICE --ulimit rtprio=99)")


def lock_memory() -> RtStep:
    soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft != resource.RLIM_INFINITY and not has_capability(CAP_IPC_LOCK):
        return RtStep("mlockall", False, f"RLIMIT_MEMLOCK={soft} bytes, no CAP_IPC_LOCK",
                      f"mlockall skipped: RLIMIT_MEMLOCK is {soft} bytes and CAP_IPC_LOCK is missing "
                      f"(page faults may delay the loop; docker: --ulimit memlock=-1)")
    try:
        libc = _libc()
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))
        return RtStep("mlockall", True, "MCL_CURRENT|MCL_FUTURE")
    except (OSError, AttributeError) as e:
        return RtStep("mlockall", False, str(e), f"mlockall failed: {e}")


def unlock_memory() -> None:
    try:
        _libc().munlockall()
    except (OSError, AttributeError):
        pass


def hold_dma_latency(path: str = "/dev/cpu_dma_latency") -> tuple[RtStep, object]:
    try:
        f = open(path, "wb", buffering=0)  # noqa: SIM115 - must stay open for the request to hold
        f.write(struct.pack("i", 0))
        return RtStep("cpu_dma_latency", True, f"{path} held open at 0 us"), f
    except OSError as e:
        return RtStep("cpu_dma_latency", False, str(e),
                      f"could not hold {path} at 0 us ({e}); deep C-states may add wake-up latency"), None


def set_timerslack(ns: int = 1) -> RtStep:
    try:
        if _libc().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) != 0:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))
        return RtStep("timerslack", True, f"{ns} ns")
    except (OSError, AttributeError) as e:
        return RtStep("timerslack", False, str(e), None)


def freeze_gc() -> RtStep:
    gc.collect()
    gc.freeze()
    gc.disable()
    return RtStep("gc", True, f"collected, froze {gc.get_freeze_count()} objects, disabled "
                              f"(young generation collected only in spare time)")


def setup_realtime(cpu: int | None, priority: int, lock: bool = True, dma_latency: bool = True) -> RtSetup:
    """Apply the process-level steps for the calling (loop) thread. ``freeze_gc`` is separate: call it
    last, right before the loop starts."""
    out = RtSetup(cpu=pick_cpu(cpu))
    out.add(pin_cpu(out.cpu))
    out.add(set_fifo(priority))
    if lock:
        out.add(lock_memory())
    else:
        out.add(RtStep("mlockall", False, "disabled by config (lock_memory=false)"))
    if dma_latency:
        step, f = hold_dma_latency()
        out.add(step)
        out.dma_file = f
    else:
        out.add(RtStep("cpu_dma_latency", False, "disabled by config (cpu_dma_latency=false)"))
    out.add(set_timerslack(1))
    return out


def thread_ids() -> set[int]:
    """Kernel thread ids of this process (Linux: /proc/self/task); empty where unavailable."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except (OSError, ValueError):
        return set()


def fifo_threads(tids, priority: int, what: str = "helper threads") -> RtStep:
    """SCHED_FIFO at ``priority`` for the given threads of this process (e.g. ZeroMQ's I/O thread, so that a
    busy helper CPU does not delay command replies and telemetry). Best effort, like the other steps."""
    name = "io_thread_fifo"
    tids = sorted(tids)
    if priority <= 0:
        return RtStep(name, False, "disabled (loop priority 0)")
    if not tids:
        return RtStep(name, False, f"no {what} found")
    done, errs = [], []
    for t in tids:
        try:
            os.sched_setscheduler(t, os.SCHED_FIFO, os.sched_param(priority))
            done.append(t)
        except (AttributeError, OSError) as e:
            errs.append(f"{t}: {e}")
    if errs:
        return RtStep(name, bool(done), "; ".join(errs),
                      f"could not give the {what} SCHED_FIFO {priority} ({errs[0]}); command replies and "
                      f"telemetry then wait for the helper CPU like any other process")
    return RtStep(name, True, f"{what} {done} at SCHED_FIFO {priority}")


SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}


def fair_slice(slice_us: float, tids=None) -> RtStep:
    """SCHED_OTHER with a short EEVDF slice (``sched_setattr(sched_runtime)``, Linux >= 6.12) for the given
    threads (default: all of this process): a thread with a short slice preempts the running one when it
    wakes instead of waiting for its slice or the next tick (up to 1/CONFIG_HZ, 4 ms at 250 Hz) on a busy CPU.
    Not real time; needs no privilege. Best effort."""
    name = "fair_slice"
    nr = SYS_SCHED_SETATTR.get(os.uname().machine)
    if nr is None:
        return RtStep(name, False, f"sched_setattr number unknown on {os.uname().machine}")
    ns = int(slice_us * 1000)
    attr = struct.pack("IIQiIQQQII", 56, 0, 0, 0, 0, ns, 0, 0, 0, 0)  # struct sched_attr (VER1), SCHED_OTHER
    libc = _libc()
    done, errs = [], []
    for t in sorted(thread_ids() if tids is None else tids):
        buf = ctypes.create_string_buffer(attr)
        if libc.syscall(nr, t, buf, 0) == 0:
            done.append(t)
        else:
            errs.append(f"{t}: {os.strerror(ctypes.get_errno())}")
    ok = bool(done) and not errs
    return RtStep(name, ok, f"{len(done)} threads at a {slice_us:g} us slice" + (f"; {errs}" if errs else ""),
                  None if ok else f"could not set a {slice_us:g} us slice: {errs[:1]}")


def drop_realtime() -> None:
    """Back to SCHED_OTHER (used by the shutdown path before slow teardown work)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


# ---- histogram --------------------------------------------------------------------------------------------
class Histogram:
    """Integer-bin latency histogram in nanoseconds: ``nbins`` bins of ``bin_ns`` plus an overflow bin.

    RT path: ``add(ns)`` (or the same statements inlined by the loop): one index, one increment, one
    comparison; the bins are a preallocated ``array('q')`` (C int64, no Python objects).

    ``percentile_ns(q)`` follows ``numpy.percentile``'s default (linear) definition on the order
    statistics, each order statistic taken as its bin's lower edge (exact for samples on bin edges;
    otherwise at most one bin low: 1 us, or the coarse width above ``fine_max_us``); order statistics in
    the overflow bin, and the largest one, are the exact maximum.
    """

    __slots__ = ("bin_ns", "fine_ns", "coarse_ns", "coarse_off", "nfine", "nbins", "bins", "count", "max_ns",
                 "sum_ns", "_zero")

    def __init__(self, max_us: float = 10000.0, bin_us: float = 1.0, fine_max_us: float | None = None,
                 coarse_bin_us: float = 10.0) -> None:
        self.bin_ns = int(round(bin_us * 1000))
        if self.bin_ns < 1:
            raise ValueError("bin_us must be >= 0.001")
        max_ns = int(round(max_us * 1000))
        fine_ns = max_ns if fine_max_us is None else min(max_ns, int(round(fine_max_us * 1000)))
        self.nfine = int(math.ceil(fine_ns / self.bin_ns))
        self.fine_ns = self.nfine * self.bin_ns  # samples below this: fine bins
        self.coarse_ns = int(round(coarse_bin_us * 1000))
        if self.fine_ns % self.coarse_ns:
            raise ValueError("fine_max_us must be a multiple of coarse_bin_us")
        # index of a coarse sample = coarse_off + ns // coarse_ns (continues right after the fine bins)
        self.coarse_off = self.nfine - self.fine_ns // self.coarse_ns
        ncoarse = max(0, int(math.ceil((max_ns - self.fine_ns) / self.coarse_ns)))
        self.nbins = self.nfine + ncoarse
        self._zero = bytes(8 * (self.nbins + 1))
        self.bins = array("q", self._zero)
        self.count = 0
        self.max_ns = 0
        self.sum_ns = 0

    def reset(self) -> None:
        self.bins[:] = array("q", self._zero)
        self.count = 0
        self.max_ns = 0
        self.sum_ns = 0

    def index(self, ns: int) -> int:
        """Bin of a sample (the loop inlines exactly this)."""
        i = ns // self.bin_ns if ns < self.fine_ns else self.coarse_off + ns // self.coarse_ns
        return i if i < self.nbins else self.nbins

    def edge_ns(self, b: int) -> int:
        """Lower edge of bin ``b``."""
        return b * self.bin_ns if b < self.nfine else (b - self.coarse_off) * self.coarse_ns

    def add(self, ns: int) -> None:
        if ns < 0:
            ns = 0
        self.bins[self.index(ns)] += 1
        self.count += 1
        self.sum_ns += ns
        if ns > self.max_ns:
            self.max_ns = ns

    @property
    def overflow(self) -> int:
        return self.bins[self.nbins]

    def _cum(self):
        import numpy as np  # noqa: PLC0415 - only when asked (status), not per tick

        return np.cumsum(np.frombuffer(self.bins, dtype=np.int64))

    def order_stat_ns(self, j: int, cum=None) -> float:
        """The j-th smallest sample (0-based), from the bins."""
        return self.order_stats_ns([j], cum)[0]

    def order_stats_ns(self, js, cum=None) -> list[float]:
        import numpy as np  # noqa: PLC0415

        if cum is None:
            cum = self._cum()
        n = int(cum[-1])
        for j in js:
            if not 0 <= j < n:
                raise IndexError(j)
        bs = np.searchsorted(cum, np.asarray(js, dtype=np.int64), side="right").tolist()
        nb, mx = self.nbins, float(self.max_ns)
        return [mx if (j == n - 1 or b >= nb) else float(self.edge_ns(b)) for j, b in zip(js, bs)]

    def percentiles_ns(self, qs) -> list[float | None]:
        """numpy.percentile (linear) on the order statistics; one cumsum and one search for all ``qs``."""
        cum = self._cum()
        n = int(cum[-1])
        if n == 0:
            return [None for _ in qs]
        js, fr = [], []
        for q in qs:
            h = (n - 1) * float(q) / 100.0
            lo = int(math.floor(h))
            js.append(lo)
            js.append(min(lo + 1, n - 1))
            fr.append(h - lo)
        v = self.order_stats_ns(js, cum)
        return [v[2 * i] + f * (v[2 * i + 1] - v[2 * i]) if f > 0 else v[2 * i] for i, f in enumerate(fr)]

    def percentile_ns(self, q: float) -> float | None:
        return self.percentiles_ns([q])[0]

    def summary_us(self, qs=(50, 99, 99.9)) -> dict:
        ps = self.percentiles_ns(qs)
        d = {}
        for q, v in zip(qs, ps):
            key = "p" + (f"{q:g}".replace(".", ""))
            d[key] = None if v is None else round(v / 1000.0, 3)
        d["max"] = round(self.max_ns / 1000.0, 3) if self.count else None
        d["mean"] = round(self.sum_ns / self.count / 1000.0, 3) if self.count else None
        d["count"] = self.count
        d["overflow"] = self.overflow
        d["bin_us"] = self.bin_ns / 1000.0
        d["fine_max_us"] = self.fine_ns / 1000.0
        d["coarse_bin_us"] = self.coarse_ns / 1000.0
        d["max_tracked_us"] = self.edge_ns(self.nbins) / 1000.0
        return d

    def sparse(self) -> dict[int, int]:
        """Non-zero bins as {lower edge in ns: count} (overflow bin under its lower edge)."""
        import numpy as np  # noqa: PLC0415

        b = np.frombuffer(self.bins, dtype=np.int64)
        nz = np.flatnonzero(b).tolist()
        cs = b[nz].tolist()
        return {self.edge_ns(i): c for i, c in zip(nz, cs)}
