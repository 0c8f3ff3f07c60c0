"""A board in shared memory: the registers of an emulated DAC/ADC board in an mmap'd file, shared by the board
emulator (its own process, ``mrairc-rt emulator``) and the dSPACE driver's ``shm`` board (``hal/drivers/dspace.py``),
so that the emulated board outlives the daemon as real hardware does, watchdog included.

The registers are 32 slots of 8 bytes (``REGISTER_BYTES`` = 256) in a file (``/dev/shm/<name>`` on Linux, else in
the temp directory; an absolute path is taken as it is). Each slot has exactly one writer (the emulator or the
driver), and each is written and read whole: one aligned 8-byte store/load (``memoryview`` item access is a
fixed-size memcpy, a single instruction on x86-64 and aarch64), so a reader never sees a torn value; no slot's
meaning depends on another written at the same time, except that the driver writes ``DAC_CODE`` before
``WRITE_NS`` (x86-64 keeps stores in order) and the emulator only looks at the code it finds.

    slot  name            writer    meaning
    0     MAGIC           emulator  b"MRBOARD1" (written last, once the rest is initialised)
    1     LAYOUT          emulator  layout version (1)
    2     EMU_PID         emulator  the emulator's pid
    3     EMU_PERIOD_NS   emulator  its wake-up period
    4     EMU_TICKS       emulator  wake-ups so far (its heartbeat)
    5     EMU_NOW_NS      emulator  CLOCK_MONOTONIC of its latest wake-up
    6     ADC_CODE        emulator  the ADC register (the sensor, sampled at the latest wake-up)
    7     APPLIED_CODE    emulator  the code the output stage drives (DAC_CODE, or SAFE_CODE while tripped)
    8     WD_TRIPS        emulator  watchdog expiries so far
    9     WD_TRIP_NS      emulator  CLOCK_MONOTONIC when the latest expiry put the output at the safe code
    10    WD_TRIP_GAP_NS  emulator  that moment minus the last write's WRITE_NS: how long the output went unfed
    11    WD_TRIP_LATE_NS emulator  how late the wake-up that tripped was against its own deadline
    12    EMU_STATE       emulator  1 running, 2 stopped cleanly
    13    PLANT_PERIODS   emulator  plant samples advanced
    14    LATE_WAKES      emulator  wake-ups more than one period late
    15    EMU_MAX_LATE_NS emulator  its worst wake-up lateness so far
    16    DAC_CODE        driver    the DAC register
    17    WRITES          driver    DAC writes so far (the driver's heartbeat)
    18    WRITE_NS        driver    CLOCK_MONOTONIC of the latest DAC write
    19    WD_TIMEOUT_NS   driver    the watchdog's timeout; 0 = disarmed
    20    WD_ACK          driver    expiries the driver has reported (the output stays safe while WD_TRIPS != WD_ACK)
    21    SAFE_CODE       driver    the code the watchdog applies
    22    DRIVER_PID      driver    the attached driver's pid (0: none)
    24-26 (float)         emulator  Y_TRUE_UM, LOAD_G, U_APPLIED_V (for tests and info)

The watchdog lives in the emulator: at each wake-up, when armed and ``now - WRITE_NS`` exceeds the timeout, it
applies the safe code and counts an expiry; the output stays safe until the driver acknowledges it (its next
``read`` raises ``WatchdogExpired`` and writes ``WD_ACK``), then follows the DAC again. A dead driver never
acknowledges: the output stays safe. The emulator steps the plant by the whole periods that elapsed since its
previous wake-up, with the code it finds applied over them (wallclock timing, like the SIL's).
"""

from __future__ import annotations

import mmap
import os
import tempfile
import time
from pathlib import Path

from hal.converters import ChainSpec, ConverterChain

MAGIC = int.from_bytes(b"MRBOARD1", "little")
LAYOUT_VERSION = 1
N_SLOTS = 32
REGISTER_BYTES = N_SLOTS * 8
(S_MAGIC, S_LAYOUT, EMU_PID, EMU_PERIOD_NS, EMU_TICKS, EMU_NOW_NS, ADC_CODE, APPLIED_CODE, WD_TRIPS, WD_TRIP_NS,
 WD_TRIP_GAP_NS, WD_TRIP_LATE_NS, EMU_STATE, PLANT_PERIODS, LATE_WAKES, EMU_MAX_LATE_NS) = range(16)
DAC_CODE, WRITES, WRITE_NS, WD_TIMEOUT_NS, WD_ACK, SAFE_CODE, DRIVER_PID = range(16, 23)
Y_TRUE_UM, LOAD_G, U_APPLIED_V = 24, 25, 26
RUNNING, STOPPED = 1, 2
DEFAULT_NAME = "mrairc-board"
NAMES = {"S_MAGIC": S_MAGIC, "S_LAYOUT": S_LAYOUT, "EMU_PID": EMU_PID, "EMU_PERIOD_NS": EMU_PERIOD_NS,
         "EMU_TICKS": EMU_TICKS, "EMU_NOW_NS": EMU_NOW_NS, "ADC_CODE": ADC_CODE, "APPLIED_CODE": APPLIED_CODE,
         "WD_TRIPS": WD_TRIPS, "WD_TRIP_NS": WD_TRIP_NS, "WD_TRIP_GAP_NS": WD_TRIP_GAP_NS,
         "WD_TRIP_LATE_NS": WD_TRIP_LATE_NS, "EMU_STATE": EMU_STATE, "PLANT_PERIODS": PLANT_PERIODS,
         "LATE_WAKES": LATE_WAKES, "EMU_MAX_LATE_NS": EMU_MAX_LATE_NS, "DAC_CODE": DAC_CODE, "WRITES": WRITES,
         "WRITE_NS": WRITE_NS, "WD_TIMEOUT_NS": WD_TIMEOUT_NS, "WD_ACK": WD_ACK, "SAFE_CODE": SAFE_CODE,
         "DRIVER_PID": DRIVER_PID}


class BoardError(RuntimeError):
    """The shared-memory board is missing, of another layout, or already served by a live emulator."""


def board_path(name: str) -> Path:
    """The registers' file for a board ``name``: an absolute path as given, else ``/dev/shm/<name>`` (the temp
    directory where there is no /dev/shm)."""
    if not name or "\0" in name:
        raise ValueError(f"bad shared-memory board name {name!r}")
    p = Path(name)
    if p.is_absolute():
        return p
    if "/" in name:
        raise ValueError(f"shared-memory board name {name!r}: a bare name or an absolute path")
    base = Path("/dev/shm")
    return (base if base.is_dir() else Path(tempfile.gettempdir())) / name


def pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Registers:
    """The mapped registers: ``q`` (int64 slots) and ``d`` (float64 slots) views over one mmap."""

    def __init__(self, path: Path, mm: mmap.mmap, fd: int) -> None:
        self.path = path
        self._mm = mm
        self._fd = fd
        self._mv = memoryview(mm)
        self.q = self._mv.cast("q")
        self.d = self._mv.cast("d")

    @classmethod
    def create(cls, path: str | Path) -> "Registers":
        """Create (or take over from a dead emulator) the registers' file, zeroed; the caller writes MAGIC last."""
        path = Path(path)
        if path.exists():
            try:
                old = cls.attach(path)
            except BoardError:
                old = None
            if old is not None:
                pid, state = old.q[EMU_PID], old.q[EMU_STATE]
                old.close()
                if state == RUNNING and pid_alive(pid) and pid != os.getpid():
                    raise BoardError(f"{path}: a board emulator (pid {pid}) is running there already")
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            os.ftruncate(fd, 0)
            os.ftruncate(fd, REGISTER_BYTES)
            mm = mmap.mmap(fd, REGISTER_BYTES, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
        except BaseException:
            os.close(fd)
            raise
        return cls(path, mm, fd)

    @classmethod
    def attach(cls, path: str | Path) -> "Registers":
        """Map an existing board's registers (raises ``BoardError`` when missing or of another layout)."""
        path = Path(path)
        try:
            fd = os.open(path, os.O_RDWR)
        except FileNotFoundError:
            raise BoardError(f"no board emulator at {path}: start one with `mrairc-rt emulator --config FILE`") \
                from None
        try:
            size = os.fstat(fd).st_size
            if size != REGISTER_BYTES:
                raise BoardError(f"{path}: {size} bytes, not a board of this layout ({REGISTER_BYTES} bytes)")
            mm = mmap.mmap(fd, REGISTER_BYTES, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
        except BaseException:
            os.close(fd)
            raise
        r = cls(path, mm, fd)
        if r.q[S_MAGIC] != MAGIC or r.q[S_LAYOUT] != LAYOUT_VERSION:
            r.close()
            raise BoardError(f"{path}: not an initialised board of layout {LAYOUT_VERSION} (magic/layout mismatch)")
        return r

    def snapshot(self) -> dict:
        q, d = self.q, self.d
        out = {k.lower(): q[i] for k, i in NAMES.items()}
        out.update(y_true_um=d[Y_TRUE_UM], load_g=d[LOAD_G], u_applied_v=d[U_APPLIED_V])
        return out

    def close(self) -> None:
        for v in (self.q, self.d, self._mv):
            v.release()
        self._mm.close()
        os.close(self._fd)


class BoardEmulator:
    """The board side: the plant behind a DAC/ADC pair, its watchdog and its registers. ``plant`` has the SIL's
    ``Plant`` interface (``hal/drivers/sil.py``): given by the caller (``mrairc_rt.service.emulator`` builds the
    project's stage), so hal knows nothing of stage models. ``wake(now_ns)`` is one wake-up; ``run`` paces them."""

    def __init__(self, path: str | Path, plant, ts_s: float, *, chain: ChainSpec = ChainSpec(),
                 period_ns: int | None = None, initial_u_v: float = 0.0, safe_u_v: float = 0.0,
                 max_catchup_periods: int = 10000, clock_ns=time.monotonic_ns) -> None:
        self.plant = plant
        self.ts_s = float(ts_s)
        self._plant_ns = int(round(self.ts_s * 1e9))
        self.period_ns = int(period_ns or self._plant_ns)
        if self.period_ns <= 0:
            raise ValueError("period_ns must be > 0")
        self.chain = ConverterChain(chain)
        self.clock_ns = clock_ns
        self.max_catchup = int(max_catchup_periods)
        init_code = self.chain.u_v_to_dac_code(initial_u_v)  # raises outside the drive range
        safe_code = self.chain.u_v_to_dac_code(safe_u_v)
        self.plant.settle_at(self.chain.dac_code_to_u_v(init_code))
        self.regs = Registers.create(path)
        self.path = self.regs.path
        q, d = self.regs.q, self.regs.d
        now = clock_ns()
        q[EMU_PID] = os.getpid()
        q[EMU_PERIOD_NS] = self.period_ns
        q[DAC_CODE] = init_code
        q[APPLIED_CODE] = init_code
        q[SAFE_CODE] = safe_code
        q[ADC_CODE] = self.chain.y_um_to_adc_code(plant.measure())
        q[EMU_NOW_NS] = now
        q[EMU_STATE] = RUNNING
        d[Y_TRUE_UM] = plant.y_true_um
        d[LOAD_G] = float(getattr(plant, "load_g", 0.0))
        d[U_APPLIED_V] = self.chain.dac_code_to_u_v(init_code)
        q[S_LAYOUT] = LAYOUT_VERSION
        q[S_MAGIC] = MAGIC  # last: the board is ready
        self._t_plant = now  # the plant's clock (whole plant periods)
        self._deadline = now + self.period_ns
        self.stop_requested = False

    def wake(self, now: int) -> None:
        """RT path. One wake-up at ``now`` (CLOCK_MONOTONIC ns): the watchdog, the plant over the whole periods that
        elapsed with the code applied, the ADC register."""
        q = self.regs.q
        late = now - self._deadline
        if late > q[EMU_MAX_LATE_NS]:
            q[EMU_MAX_LATE_NS] = late
        if late > self.period_ns:
            q[LATE_WAKES] = q[LATE_WAKES] + 1
        trips = q[WD_TRIPS]
        tripped = trips != q[WD_ACK]
        wd = q[WD_TIMEOUT_NS]
        if wd and not tripped:
            w = q[WRITE_NS]
            if w and now - w > wd:
                q[WD_TRIP_NS] = now
                q[WD_TRIP_GAP_NS] = now - w
                q[WD_TRIP_LATE_NS] = late
                q[WD_TRIPS] = trips + 1
                tripped = True
        code = q[SAFE_CODE] if tripped else q[DAC_CODE]
        chain = self.chain
        if not 0 <= code <= chain.dac_full_code:
            code = q[SAFE_CODE]  # a code the DAC cannot take: the safe one (the driver only writes valid codes)
        u = chain.dac_code_to_u_v(code)
        n = (now - self._t_plant) // self._plant_ns
        if n > self.max_catchup:
            self._t_plant = now - self.max_catchup * self._plant_ns
            n = self.max_catchup
        if n > 0:
            step = self.plant.step
            for _ in range(n):
                step(u)
            self._t_plant += n * self._plant_ns
            q[PLANT_PERIODS] = q[PLANT_PERIODS] + n
        q[APPLIED_CODE] = code
        q[ADC_CODE] = chain.y_um_to_adc_code(self.plant.measure())
        d = self.regs.d
        d[U_APPLIED_V] = u
        d[Y_TRUE_UM] = self.plant.y_true_um
        q[EMU_TICKS] = q[EMU_TICKS] + 1
        q[EMU_NOW_NS] = now
        dl = self._deadline + self.period_ns
        if dl <= now:  # behind: the next deadline in the future, never a burst
            dl = now + self.period_ns - (now - self._deadline) % self.period_ns
        self._deadline = dl

    def run(self, seconds: float | None = None, sleep=time.sleep) -> None:
        """Wake at every period (absolute deadlines, slept) until ``stop_requested`` or ``seconds`` have passed."""
        clock = self.clock_ns
        t0 = clock()
        t_end = None if seconds is None else t0 + int(seconds * 1e9)
        self._deadline = t0 + self.period_ns  # deadlines count from here, not from the set-up
        wake = self.wake
        while not self.stop_requested:
            now = clock()
            if t_end is not None and now >= t_end:
                break
            dt = self._deadline - now
            if dt > 0:
                sleep(dt * 1e-9)
                now = clock()
            wake(now)

    def set_load(self, load_g: float) -> None:
        self.plant.set_load(load_g)
        self.regs.d[LOAD_G] = float(load_g)

    def stats(self) -> dict:
        s = self.regs.snapshot()
        return {k: s[k] for k in ("emu_ticks", "plant_periods", "late_wakes", "emu_max_late_ns", "wd_trips",
                                  "wd_trip_gap_ns", "wd_trip_late_ns", "writes", "applied_code", "safe_code")}

    def close(self, unlink: bool = True) -> None:
        """Mark the board stopped and unmap it; ``unlink`` removes the file (a driver still attached keeps its
        mapping, sees the stopped state and stale heartbeat, and fails its next read)."""
        regs = self.regs
        regs.q[EMU_STATE] = STOPPED
        path = regs.path
        regs.close()
        if unlink:
            try:
                path.unlink()
            except FileNotFoundError:
                pass
