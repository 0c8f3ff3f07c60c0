"""dSPACE MicroLabBox-style DAC/ADC driver stub, over a *board transport*.

The driver (``DspaceDriver``) is a ``HardwareInterface`` that does all unit conversion itself with the
shared ``ConverterChain`` (16-bit codes, 0-10 V DAC behind an amplifier of gain 10, 0-100 um sensor over a
0-10 V ADC, all from the chain spec) and talks to a board only in integer codes on numbered channels:

    write(u_v): clamp (counted) -> u_v_to_dac_code -> board.write_dac_code(dac_channel, code)
    read():     board.read_adc_code(adc_channel) -> adc_code_to_y_um  (a code at 0 or full scale is counted
                as an ADC saturation: the sensor is clipping, or sits exactly on a rail)

Boards (``BoardTransport``):

* ``EmulatedBoard`` ("emulated"): wired to a ``hal.drivers.sil.SilStage`` so the whole driver code path runs without
  hardware. The board converts DAC code -> volts -> stage and stage y -> ADC code, so it quantises
  inherently (the stage's own ``quantize`` is forced off). In lockstep timing each DAC write advances the
  plant one sample (with the stage's compute delay). It passes ``set_load`` through, and the SIL's fault
  injection (every kind but ``nan``: an ADC only produces codes) and output watchdog.
* ``ShmBoard`` ("shm"): the registers of a board emulator running in a process of its own (``mrairc-rt emulator``,
  ``hal/shm.py``), in shared memory, so that the board outlives the daemon: its output watchdog puts the output
  at the safe value when the daemon dies. Wallclock timing; ``watchdog`` and ``applied_drive``.
* ``MicroLabBoxBoard`` ("microlabbox"): the real board. This stub has no real transport: ``open()`` (hence
  ``configure()``) always fails with a message saying what to install, or to use ``board: emulated``.

Lifecycle: configure opens the board, activate/deactivate start/stop its I/O, close closes it,
``safe_state()`` writes the safe value's code at once (``hold_dac_code``: out of the tick cycle).

Watchdog on the real MicroLabBox (docs/faults.md, "Watchdog"): this stub has no transport, so nothing here arms
one; the board-side model has to implement it (a heartbeat the host increments, a counter in the model's own task
that switches the DAC block's input to the safe value when the heartbeat stops changing).

RT path: ``DspaceDriver.read``/``write`` and the boards' ``read_adc_code``/``write_dac_code`` (ints and
floats only: no logging, pydantic or numpy). Everything else is configure-time code.
"""

from __future__ import annotations

import importlib.util
import operator
import os
import time
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from hal import shm
from hal.base import (CAP_APPLIED_DRIVE, CAP_FAULT_INJECTION, CAP_SETTABLE_LOAD, CAP_TRUE_LOAD, CAP_WATCHDOG,
                      HardwareInterface, LifecycleError, WatchdogExpired)
from hal.converters import ChainSpec, ConverterChain
from hal.drivers.sil import SilStage
from hal.inject import KINDS
from hal.shm import ADC_CODE, DAC_CODE, EMU_NOW_NS, WD_TRIPS, WRITE_NS, WRITES
from hal.registry import DriverSpec, register

#: MicroLabBox analog I/O channel counts (16-bit DAC outputs, 16-bit ADC inputs), numbered from 1.
N_DAC_CHANNELS = 16
N_ADC_CHANNELS = 24

#: Python modules whose presence suggests a dSPACE installation (checked, never used: this is a stub).
DSPACE_MODULES = ("dspace.xil", "rtplib2")
DSPACE_ENV = "MRAIRC_DSPACE_PLATFORM"


class BoardUnavailableError(RuntimeError):
    """The requested board (or its vendor software) is not available on this machine."""


class DspaceSettings(BaseModel):
    """``hal.dspace``: which board and which channels (the emulated board's stage is ``hal.sil``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    board: Literal["emulated", "microlabbox", "shm"] = "emulated"
    dac_channel: int = Field(1, ge=1, le=N_DAC_CHANNELS)
    adc_channel: int = Field(1, ge=1, le=N_ADC_CHANNELS)
    #: board ``shm``: the registers' name (``/dev/shm/<name>``) or an absolute path; ``mrairc-rt emulator`` serves it
    shm_name: str = Field(shm.DEFAULT_NAME, min_length=1, max_length=255)
    #: board ``shm``: a read fails when the emulator's heartbeat is older than this
    shm_stale_ms: float = Field(500.0, gt=0, le=60000)


class BoardTransport:
    """What the driver needs from a board: integer codes on numbered channels.

    ``open``/``close`` bracket the session; ``start``/``stop`` run/stop the board's I/O (activate /
    deactivate). ``write_dac_code`` is the per-tick DAC update; ``hold_dac_code`` an out-of-cycle one
    (safe state), the same on real hardware. RT path: ``write_dac_code``, ``read_adc_code``.
    """

    name = "abstract"
    lockstep = False
    #: what the board adds to the driver's capabilities (hal.base.CAP_*)
    capabilities: frozenset[str] = frozenset()

    def open(self) -> None:
        raise NotImplementedError

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def write_dac_code(self, channel: int, code: int) -> None:
        raise NotImplementedError

    def hold_dac_code(self, channel: int, code: int) -> None:
        self.write_dac_code(channel, code)

    def read_adc_code(self, channel: int) -> int:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def info(self) -> dict:
        return {"board": self.name}


class EmulatedBoard(BoardTransport):
    """A board wired to a ``SilStage``: DAC ``dac_channel`` drives the amplifier, ADC ``adc_channel``
    reads the displacement sensor. ``sil_kwargs`` are ``SilStage``'s (timing lockstep by default);
    ``chain`` and ``quantize`` are set by the board (it is the converter)."""

    name = "emulated"

    capabilities = frozenset({CAP_SETTABLE_LOAD, CAP_APPLIED_DRIVE, CAP_TRUE_LOAD, CAP_FAULT_INJECTION, CAP_WATCHDOG})
    #: an ADC produces integer codes: a NaN reading cannot happen on a board
    injection_kinds = tuple(k for k in KINDS if k != "nan")

    def __init__(self, chain: ChainSpec, dac_channel: int, adc_channel: int, ts_s: float, plant,
                 sil_kwargs: dict | None = None) -> None:
        kw = dict(sil_kwargs or {})
        kw["chain"] = chain
        kw["quantize"] = False  # the board quantises: it only sees codes
        kw.setdefault("timing", "lockstep")
        kw["injection_kinds"] = self.injection_kinds
        self.sil = SilStage(plant, ts_s, **kw)
        self.lockstep = self.sil.lockstep
        self._chain = ConverterChain(chain)  # the board's own converters (their counters are not the driver's)
        self.dac_channel = dac_channel
        self.adc_channel = adc_channel
        self.is_open = False
        self.dac_writes = 0
        self.adc_reads = 0
        self.last_dac_code: int | None = None

    def open(self) -> None:
        self.sil.configure()  # settles the plant at initial_u_v
        self.is_open = True

    def start(self) -> None:
        self.sil.activate()

    def stop(self) -> None:
        self.sil.deactivate()

    def close(self) -> None:
        if self.sil.active:
            self.sil.deactivate()
        self.sil.close()
        self.is_open = False

    # ---- RT path -----------------------------------------------------------------------------------
    def write_dac_code(self, channel: int, code: int) -> None:
        """RT path: set the DAC and (lockstep) advance the plant one sample."""
        if channel != self.dac_channel:
            raise ValueError(f"DAC channel {channel} is not wired (the amplifier is on {self.dac_channel})")
        u = self._chain.dac_code_to_u_v(code)  # raises for a code the DAC cannot take
        self.sil.write(u)
        self.dac_writes += 1
        self.last_dac_code = code

    def read_adc_code(self, channel: int) -> int:
        """RT path: the code the ADC produces for the stage's present displacement (clipped)."""
        if channel != self.adc_channel:
            raise ValueError(f"ADC channel {channel} is not wired (the sensor is on {self.adc_channel})")
        self.adc_reads += 1
        return self._chain.y_um_to_adc_code(self.sil.read())

    # ---- out of cycle -------------------------------------------------------------------------------
    def hold_dac_code(self, channel: int, code: int) -> None:
        """Apply ``code`` at once, without advancing the plant (the safe state)."""
        if channel != self.dac_channel:
            raise ValueError(f"DAC channel {channel} is not wired (the amplifier is on {self.dac_channel})")
        self.sil.safe_u_v = self._chain.dac_code_to_u_v(code)
        self.sil.safe_state()
        self.dac_writes += 1
        self.last_dac_code = code

    def set_load(self, load_g: float) -> None:
        """Change the emulated stage's load live (position and velocity stay continuous)."""
        self.sil.set_load(load_g)

    def applied_drive_v(self) -> float:
        return self.sil.u_applied_v

    def true_load_g(self) -> float:
        return self.sil.load_g

    def inject_fault(self, kind: str, duration_s: float, value: float | None = None) -> dict:
        return self.sil.inject_fault(kind, duration_s, value)

    def arm_watchdog(self, timeout_ms: float) -> None:
        self.sil.arm_watchdog(timeout_ms)

    def disarm_watchdog(self) -> None:
        self.sil.disarm_watchdog()

    def info(self) -> dict:
        s = self.sil
        si = s.info()
        return {"board": self.name, "timing": s.timing, "load_g": s.load_g, "u_applied_v": s.u_applied_v,
                "periods_advanced": s.periods_advanced, "skipped_periods": s.skipped_periods,
                "dac_writes": self.dac_writes, "adc_reads": self.adc_reads, "injection": si["injection"],
                "watchdog": si["watchdog"]}


class ShmBoard(BoardTransport):
    """A board emulator in another process, through its registers in shared memory (``hal/shm.py``). The
    emulator must be running (``mrairc-rt emulator``); ``open`` checks its heartbeat. Per tick: ``write_dac_code``
    stores the code, the write count and the time (the watchdog's feed); ``read_adc_code`` reports a watchdog expiry
    (``WatchdogExpired``, which acknowledges it) or a stopped emulator, else returns the ADC register."""

    name = "shm"
    capabilities = frozenset({CAP_APPLIED_DRIVE, CAP_WATCHDOG})

    def __init__(self, chain: ChainSpec, dac_channel: int, adc_channel: int, shm_name: str = shm.DEFAULT_NAME,
                 safe_u_v: float = 0.0, stale_ms: float = 500.0, clock_ns=time.monotonic_ns) -> None:
        self.path = shm.board_path(shm_name)
        self._chain = ConverterChain(chain)
        self.dac_channel = dac_channel
        self.adc_channel = adc_channel
        self.safe_code = self._chain.u_v_to_dac_code(safe_u_v)
        self.stale_ns = int(stale_ms * 1e6)
        self.clock_ns = clock_ns
        self.regs: shm.Registers | None = None
        self._q = None
        self._writes = 0
        self._ack = 0
        self.watchdog_ms: float | None = None
        self.watchdog_reports = 0

    def open(self) -> None:
        try:
            regs = shm.Registers.attach(self.path)
        except shm.BoardError as e:
            raise BoardUnavailableError(str(e)) from None
        q = regs.q
        age_ms = (self.clock_ns() - q[shm.EMU_NOW_NS]) * 1e-6
        pid = q[shm.EMU_PID]
        if q[shm.EMU_STATE] != shm.RUNNING or not shm.pid_alive(pid) or age_ms * 1e6 > self.stale_ns:
            state = {shm.RUNNING: "running", shm.STOPPED: "stopped"}.get(q[shm.EMU_STATE], "unknown")
            regs.close()
            raise BoardUnavailableError(f"the board emulator at {self.path} is not running (pid {pid}, state "
                                        f"{state}, heartbeat {age_ms:.0f} ms old): start one with "
                                        f"`mrairc-rt emulator --config FILE`")
        other = q[shm.DRIVER_PID]
        if other and other != os.getpid() and shm.pid_alive(other):
            regs.close()
            raise BoardUnavailableError(f"the board at {self.path} is in use by another driver (pid {other})")
        self.regs, self._q = regs, q
        q[shm.WD_TIMEOUT_NS] = 0
        q[shm.SAFE_CODE] = self.safe_code
        q[shm.WD_ACK] = q[shm.WD_TRIPS]  # expiries of a previous session are not ours to report
        self._ack = q[shm.WD_TRIPS]
        self._writes = q[shm.WRITES]
        q[shm.DRIVER_PID] = os.getpid()

    def stop(self) -> None:
        self.disarm_watchdog()

    def close(self) -> None:
        regs, self.regs, self._q = self.regs, None, None
        if regs is not None:
            regs.q[shm.WD_TIMEOUT_NS] = 0
            regs.q[shm.DRIVER_PID] = 0
            regs.close()

    # ---- RT path -----------------------------------------------------------------------------------
    def write_dac_code(self, channel: int, code: int) -> None:
        """RT path: the DAC register, then the write count and time (the watchdog's feed)."""
        if channel != self.dac_channel:
            raise ValueError(f"DAC channel {channel} is not wired (the amplifier is on {self.dac_channel})")
        q = self._q
        q[DAC_CODE] = code
        w = self._writes + 1
        self._writes = w
        q[WRITES] = w
        q[WRITE_NS] = self.clock_ns()

    def read_adc_code(self, channel: int) -> int:
        """RT path: a watchdog expiry or a stopped emulator raises; else the ADC register."""
        if channel != self.adc_channel:
            raise ValueError(f"ADC channel {channel} is not wired (the sensor is on {self.adc_channel})")
        q = self._q
        if q[WD_TRIPS] != self._ack:  # an expiry not reported yet
            self._report_expiry()
        if self.clock_ns() - q[EMU_NOW_NS] > self.stale_ns:
            raise BoardUnavailableError(f"the board emulator at {self.path} stopped: no heartbeat for "
                                        f"{(self.clock_ns() - q[EMU_NOW_NS]) * 1e-6:.0f} ms")
        return q[ADC_CODE]

    # ---- out of cycle -------------------------------------------------------------------------------
    def _report_expiry(self) -> None:
        q = self._q
        trips = q[shm.WD_TRIPS]
        self._ack = trips
        q[shm.WD_ACK] = trips  # acknowledged: the output follows the DAC again
        self.watchdog_reports += 1
        raise WatchdogExpired(f"output watchdog expired on the board: no write for "
                              f"{q[shm.WD_TRIP_GAP_NS] * 1e-6:.4g} ms (timeout {q[shm.WD_TIMEOUT_NS] * 1e-6:g} ms); "
                              f"the output went to the safe value")

    def arm_watchdog(self, timeout_ms: float) -> None:
        if not (isinstance(timeout_ms, (int, float)) and 0.0 < timeout_ms <= 60_000.0):
            raise ValueError(f"watchdog timeout_ms must be > 0 and <= 60000, got {timeout_ms!r}")
        q = self._q
        q[shm.WRITE_NS] = self.clock_ns()  # the timeout counts from now
        q[shm.WD_TIMEOUT_NS] = int(round(timeout_ms * 1e6))
        self.watchdog_ms = float(timeout_ms)

    def disarm_watchdog(self) -> None:
        if self._q is not None:
            self._q[shm.WD_TIMEOUT_NS] = 0
        self.watchdog_ms = None

    def applied_drive_v(self) -> float:
        return self._chain.dac_code_to_u_v(self._q[shm.APPLIED_CODE])

    def info(self) -> dict:
        d = {"board": self.name, "timing": "wallclock", "path": str(self.path), "dac_writes": self._writes,
             "watchdog": {"armed": self.watchdog_ms is not None, "timeout_ms": self.watchdog_ms,
                          "reports": self.watchdog_reports}}
        if self._q is not None:
            s = self.regs.snapshot()
            d.update(emulator_pid=s["emu_pid"], emulator_ticks=s["emu_ticks"], applied_code=s["applied_code"],
                     u_applied_v=s["u_applied_v"], plant_periods=s["plant_periods"])
            d["watchdog"].update(trips=s["wd_trips"], last_gap_ms=s["wd_trip_gap_ns"] * 1e-6 if s["wd_trips"] else None)
        return d


class MicroLabBoxBoard(BoardTransport):
    """The real dSPACE MicroLabBox. Not implemented in this stub: ``open()`` always fails, and says at once that
    only a real transport (not an installation step) would make it work."""

    name = "microlabbox"

    def __init__(self, dac_channel: int, adc_channel: int) -> None:
        self.dac_channel = dac_channel
        self.adc_channel = adc_channel

    @staticmethod
    def detect() -> list[str]:
        """What of a dSPACE installation is visible here (importable modules, the platform env var)."""
        found = []
        for mod in DSPACE_MODULES:
            try:
                if importlib.util.find_spec(mod) is not None:
                    found.append(f"module {mod}")
            except (ImportError, ValueError):  # parent package missing, or a broken namespace
                pass
        if os.environ.get(DSPACE_ENV):
            found.append(f"{DSPACE_ENV}={os.environ[DSPACE_ENV]}")
        return found

    def open(self) -> None:
        found = self.detect()
        # say first what no installation step can fix: this build has no transport to the real board
        stub = ("dSPACE board 'microlabbox' is not supported by this build: the driver is only a stub, with no "
                "transport to the real MicroLabBox, so installing dSPACE's Python API will not make it work. Use "
                "'hal: {dspace: {board: emulated}}' to run this driver on the emulated board, or implement a "
                "BoardTransport over dSPACE's XIL API (ControlDesk XIL API / RTI-RTLib, e.g. module dspace.xil) in "
                "hal/drivers/dspace.py.")
        if not found:
            raise BoardUnavailableError(
                f"{stub} (No dSPACE installation was found here either: neither of the Python modules "
                f"{', '.join(DSPACE_MODULES)} is importable and {DSPACE_ENV} is not set; a real transport would "
                f"need both, with the real-time application loaded on the board.)")
        raise BoardUnavailableError(f"{stub} (Found {', '.join(found)}.)")

    def close(self) -> None:
        pass  # never opened


class DspaceDriver(HardwareInterface):
    """DAC/ADC driver over a ``BoardTransport`` (see the module docstring)."""

    def __init__(self, board: BoardTransport, chain: ChainSpec = ChainSpec(), *, ts_s: float = 1e-4,
                 safe_u_v: float = 0.0, dac_channel: int = 1, adc_channel: int = 1) -> None:
        super().__init__()
        for name, ch, n in (("dac_channel", dac_channel, N_DAC_CHANNELS), ("adc_channel", adc_channel,
                                                                             N_ADC_CHANNELS)):
            if not (isinstance(ch, int) and not isinstance(ch, bool) and 1 <= ch <= n):
                raise ValueError(f"{name} must be an int in [1, {n}], got {ch!r}")
        if not ts_s > 0:
            raise ValueError(f"ts_s must be > 0, got {ts_s!r}")
        self.board = board
        self.chain = ConverterChain(chain)
        self.ts_s = float(ts_s)
        self.safe_u_v = float(safe_u_v)
        self._safe_code = self.chain.u_v_to_dac_code(self.safe_u_v)  # raises when outside the drive range
        self.dac_channel = dac_channel
        self.adc_channel = adc_channel
        self.lockstep = bool(board.lockstep)
        self.capabilities = frozenset(board.capabilities)
        self.injection_kinds = tuple(getattr(board, "injection_kinds", ()))
        self.last_dac_code: int | None = None
        # bound once: one attribute lookup fewer per tick
        self._write_dac = board.write_dac_code
        self._read_adc = board.read_adc_code

    # ---- capabilities: the board's ---------------------------------------------------------------------------
    def set_load(self, load_g: float) -> None:
        if CAP_SETTABLE_LOAD not in self.capabilities:
            raise self._refuse(CAP_SETTABLE_LOAD, f"set_load on board '{self.board.name}'")
        self.board.set_load(load_g)

    def applied_drive_v(self) -> float:
        if CAP_APPLIED_DRIVE not in self.capabilities:
            raise self._refuse(CAP_APPLIED_DRIVE, f"applied_drive_v on board '{self.board.name}'")
        return self.board.applied_drive_v()

    def true_load_g(self) -> float:
        if CAP_TRUE_LOAD not in self.capabilities:
            raise self._refuse(CAP_TRUE_LOAD, f"true_load_g on board '{self.board.name}'")
        return self.board.true_load_g()

    def inject_fault(self, kind: str, duration_s: float, value: float | None = None) -> dict:
        if CAP_FAULT_INJECTION not in self.capabilities:
            raise self._refuse(CAP_FAULT_INJECTION, f"inject_fault on board '{self.board.name}'")
        return self.board.inject_fault(kind, duration_s, value)

    def arm_watchdog(self, timeout_ms: float) -> None:
        if CAP_WATCHDOG not in self.capabilities:
            raise self._refuse(CAP_WATCHDOG, f"arm_watchdog on board '{self.board.name}'")
        self.board.arm_watchdog(timeout_ms)

    def disarm_watchdog(self) -> None:
        if CAP_WATCHDOG not in self.capabilities:
            raise self._refuse(CAP_WATCHDOG, f"disarm_watchdog on board '{self.board.name}'")
        self.board.disarm_watchdog()

    # ---- lifecycle hooks --------------------------------------------------------------------------------
    def _on_configure(self) -> None:
        self.board.open()  # may raise BoardUnavailableError: the driver then stays unconfigured

    def _on_activate(self) -> None:
        self.board.start()

    def _on_deactivate(self) -> None:
        self.board.stop()

    def _on_close(self) -> None:
        self.board.close()

    def _on_safe_state(self) -> None:
        self.board.hold_dac_code(self.dac_channel, self._safe_code)
        self.last_dac_code = self._safe_code

    # ---- per tick (RT path) ----------------------------------------------------------------------------
    def read(self) -> float:
        """RT path: ADC code -> um. A code on a rail counts as an ADC saturation; a code the converter
        cannot produce raises ``ValueError`` (``TypeError`` for a non-integer)."""
        if not self.active:
            raise LifecycleError(f"read() needs state active, is {self.state.value}")
        code = self._read_adc(self.adc_channel)
        if type(code) is not int:
            code = operator.index(code)
        chain = self.chain
        y = chain.adc_code_to_y_um(code)  # strict: raises when out of range
        if code == 0 or code == chain.adc_full_code:
            chain.adc_saturations += 1
        return y

    def write(self, u_v: float) -> None:
        """RT path: non-finite ``u_v`` raises ``ValueError`` with nothing sent; otherwise clamp (counted),
        convert to the nearest DAC code and send it."""
        if not self.active:
            raise LifecycleError(f"write() needs state active, is {self.state.value}")
        chain = self.chain
        code = chain.u_v_to_dac_code(chain.clamp_u_v(u_v))
        self._write_dac(self.dac_channel, code)
        self.last_dac_code = code

    # ---- introspection -------------------------------------------------------------------------------------
    def info(self) -> dict:
        d = super().info()
        d.update({"board": self.board.name, "lockstep": self.lockstep, "ts_s": self.ts_s,
                  "channels": {"dac": self.dac_channel, "adc": self.adc_channel},
                  "dac_saturations": self.chain.dac_saturations, "adc_saturations": self.chain.adc_saturations,
                  "last_dac_code": self.last_dac_code, "safe_u_v": self.safe_u_v})
        d["board_info"] = self.board.info()
        return d


def build(settings: DspaceSettings, ctx) -> DspaceDriver:
    """Registry factory: the emulated board runs the ``hal.sil`` section's stage (``ctx.make_plant()``)."""
    dac, adc = settings.dac_channel, settings.adc_channel
    if settings.board == "emulated":
        if ctx.make_plant is None:
            raise ValueError("dSPACE board 'emulated' needs an emulated plant (DriverContext.make_plant)")
        sil = ctx.sections.get("sil")
        kw = {"compute_delay_samples": ctx.compute_delay_samples, "safe_u_v": ctx.safe_u_v}
        if sil is not None:
            kw.update(timing=sil.timing, initial_u_v=sil.initial_u_v, inject=sil.inject, inject_seed=sil.seed)
        board: BoardTransport = EmulatedBoard(ctx.chain, dac, adc, ctx.ts_s, ctx.make_plant(), kw)
    elif settings.board == "shm":
        board = ShmBoard(ctx.chain, dac, adc, settings.shm_name, ctx.safe_u_v, settings.shm_stale_ms)
    else:
        board = MicroLabBoxBoard(dac, adc)
    return DspaceDriver(board, ctx.chain, ts_s=ctx.ts_s, safe_u_v=ctx.safe_u_v, dac_channel=dac, adc_channel=adc)


SPEC = register(DriverSpec("dspace", DspaceSettings, build, "dSPACE MicroLabBox-style DAC/ADC driver (board: "
                                                            "emulated, or the real board: a stub)"))
