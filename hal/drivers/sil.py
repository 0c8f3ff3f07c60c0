"""Software-in-the-loop stage behind the hardware interface: the converter chain, the compute delay and the
timing of a real ADC -> compute -> DAC loop around an emulated plant that is *given* to it.

The plant is any object with the ``Plant`` interface below (the project's is
``mrairc_rt.plant.emulator.PiezoStage``, built by ``mrairc_rt.wiring``): the HAL knows nothing of stage
models, so ``hal`` never imports ``mrairc_rt``.

Per tick: ``read()`` samples the sensor through the ADC chain; ``write(u_v)`` saturates and (optionally)
quantises the drive through the DAC chain, then advances the plant. With ``compute_delay_samples=1``
(default) the command written at tick k is applied from tick k+1, as on a real ADC -> compute -> DAC loop
where the DAC updates once the computation is done: the sample that the command was computed from is
already in the past when it takes effect. With 0 it is applied over the sample that follows the write.
The delay is the loop's (``loop.compute_delay_samples``), which the controller design also uses; the SIL
only emulates it.

Timing modes:
* ``lockstep`` (default): each ``write()`` advances the plant one sample. Deterministic.
* ``wallclock``: each ``write()`` advances the plant by the whole periods that really elapsed since the
  previous one (at least one), so an overrun of the loop shows in the plant exactly as on hardware.

Fault injection (``CAP_FAULT_INJECTION``, ``hal/inject.py``): NaN, stuck, clipped, dropout, noise burst, a
disconnected drive, by command (``inject_fault``) or scheduled in ``hal.sil.inject``. The plant is called through
two hooks (``_measure``, ``_step``) that an injection swaps, so it costs nothing when off.

Output watchdog (``CAP_WATCHDOG``): once armed (``arm_watchdog(timeout_ms)``, the loop does it at activation with
``hal.watchdog_ms``), a gap of more than the timeout between writes (CLOCK_MONOTONIC) sends the output to the safe
value; writes are ignored (the safe value is applied) until the next ``read()`` has reported it by raising
``WatchdogExpired``. In wallclock timing the plant sees the old drive up to the moment of expiry and the safe value
after it; in lockstep (no time passes without writes) the safe value from the next sample. A process that dies
takes this in-process emulator with it: for a watchdog that outlives the daemon see the shared-memory board
(``hal/shm.py``, ``hal.dspace.board: shm``).
"""

from __future__ import annotations

import math
import time
from typing import Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field

from hal.base import (CAP_APPLIED_DRIVE, CAP_FAULT_INJECTION, CAP_SETTABLE_LOAD, CAP_TRUE_LOAD, CAP_WATCHDOG,
                      HardwareInterface, LifecycleError, WatchdogExpired)
from hal.converters import ChainSpec, ConverterChain
from hal.inject import KINDS, InjectionSettings, Injector


class Plant(Protocol):
    """What the SIL needs from an emulated stage (volts at the piezo in, micrometres out)."""

    load_g: float

    def settle_at(self, u_v: float) -> None: ...

    def step(self, u_v: float) -> None: ...  # RT path: one sample with u_v held

    def measure(self) -> float: ...  # RT path: what the sensor sees now

    def set_load(self, load_g: float) -> None: ...

    @property
    def y_true_um(self) -> float: ...


# ---- configuration (the driver's own section, ``hal.sil``) -----------------------------------------------------
class HysteresisSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    alpha: float = Field(0.25, ge=0, le=1)
    beta: float = Field(0.02, ge=0)
    gamma: float = 0.005


class ExtraModeSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    freq_hz: float = Field(gt=0, le=4999)
    xi: float = Field(0.02, gt=0, lt=1)
    dc_gain: float = Field(0.02, gt=0)


class SilSettings(BaseModel):
    """``hal.sil``: the emulated stage and its timing. The plant fields (load, noise, hysteresis, extra modes,
    seed) are read by whoever builds the plant (``mrairc_rt.wiring``); the driver uses the rest."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    timing: Literal["lockstep", "wallclock"] = "lockstep"
    load_g: float = Field(0.0, ge=0, le=1500.0)
    quantize: bool = False
    noise_nm_rms: float = Field(0.0, ge=0, le=1000)
    seed: int = 0
    initial_u_v: float = 0.0
    hysteresis: HysteresisSettings | None = None
    extra_modes: tuple[ExtraModeSettings, ...] = ()
    #: the emulated stage apart from the controller's belief (``stage``): a stage file of its own (its load
    #: family and its higher modes; None = the configured stage), and perturbations of that family's main mode
    #: at every load: natural frequency, damping ratio and gain (sigma^2 at fixed wn) in per cent
    stage_file: str | None = None
    resonance_pct: float = Field(0.0, gt=-50, lt=100)
    damping_pct: float = Field(0.0, gt=-100, lt=1000)
    gain_pct: float = Field(0.0, gt=-100, lt=1000)
    #: faults injected at given times (plant time after activation; hal/inject.py), e.g.
    #: ``[{kind: stuck, at_s: 2.0, duration_s: 0.5}]``; also on the emulated dSPACE board (all kinds but nan)
    inject: tuple[InjectionSettings, ...] = ()


class SilStage(HardwareInterface):
    capabilities = frozenset({CAP_SETTABLE_LOAD, CAP_APPLIED_DRIVE, CAP_TRUE_LOAD, CAP_FAULT_INJECTION, CAP_WATCHDOG})

    def __init__(self, plant: Plant, ts_s: float = 1e-4, *, chain: ChainSpec = ChainSpec(),
                 quantize: bool = False, compute_delay_samples: int = 1, timing: str = "lockstep",
                 safe_u_v: float = 0.0, initial_u_v: float = 0.0, max_catchup_periods: int = 10000,
                 inject=(), injection_kinds: tuple[str, ...] = KINDS, inject_seed: int = 0) -> None:
        super().__init__()
        if timing not in ("lockstep", "wallclock"):
            raise ValueError(f"timing must be 'lockstep' or 'wallclock', got {timing!r}")
        if compute_delay_samples not in (0, 1):
            raise ValueError(f"compute_delay_samples must be 0 or 1, got {compute_delay_samples!r}")
        self.plant = plant
        self.ts_s = float(ts_s)
        self.timing = timing
        self.lockstep = timing == "lockstep"
        self.chain_spec = chain
        self.quantize = bool(quantize)
        self.delay = compute_delay_samples
        self.safe_u_v = float(safe_u_v)
        self.initial_u_v = float(initial_u_v)
        self.max_catchup_periods = int(max_catchup_periods)
        self.chain: ConverterChain | None = None
        self.u_applied_v = 0.0  # what the piezo sees over the current sample
        self._u_pending_v = 0.0  # written, takes effect next sample (delay 1)
        self.periods_advanced = 0
        self.skipped_periods = 0  # wallclock: periods that elapsed beyond one per write
        self._t_last_ns = 0
        self._period_ns = int(round(self.ts_s * 1e9))
        self._now_ns = time.monotonic_ns  # wallclock timing and the watchdog (a test may replace it)
        # the plant through hooks that fault injection swaps (hal/inject.py)
        self._measure = plant.measure
        self._step = plant.step
        self.injection_kinds = tuple(injection_kinds)
        self.injector = Injector(self, plant.measure, plant.step, self.ts_s, (chain.y_min_um, chain.y_max_um),
                                 (chain.u_min_v, chain.u_max_v), kinds=self.injection_kinds, schedule=inject,
                                 seed=inject_seed)
        # output watchdog: 0 = disarmed
        self._wd_ns = 0
        self._wd_last_ns = 0
        self._wd_tripped = False
        self.watchdog_trips = 0
        self.watchdog_last: dict | None = None

    @property
    def load_g(self) -> float:
        return self.plant.load_g

    # ---- capabilities ---------------------------------------------------------------------------------------
    def set_load(self, load_g: float) -> None:
        """Change the load live (between ticks); position and velocity stay continuous."""
        self.plant.set_load(load_g)

    def applied_drive_v(self) -> float:
        return self.u_applied_v

    def true_load_g(self) -> float:
        return self.plant.load_g

    def inject_fault(self, kind: str, duration_s: float, value: float | None = None) -> dict:
        """Inject ``kind`` from the next read/write on, for ``duration_s`` of plant time (hal/inject.py)."""
        if self.chain is None:
            raise LifecycleError("inject_fault() needs a configured SIL")
        return self.injector.inject(kind, duration_s, value)

    def arm_watchdog(self, timeout_ms: float) -> None:
        """Arm the output watchdog from now on (see the module docstring)."""
        if not (isinstance(timeout_ms, (int, float)) and 0.0 < timeout_ms <= 60_000.0):
            raise ValueError(f"watchdog timeout_ms must be > 0 and <= 60000, got {timeout_ms!r}")
        self._wd_last_ns = self._now_ns()
        self._wd_tripped = False
        self._wd_ns = int(round(timeout_ms * 1e6))

    def disarm_watchdog(self) -> None:
        self._wd_ns = 0
        self._wd_tripped = False

    # ---- watchdog (rare: not RT path) ---------------------------------------------------------------------------
    def _watchdog_trip(self, now: int) -> None:
        """The timeout passed since the last write: the output goes to the safe value (wallclock: after the periods
        up to the moment of expiry, with the drive that was applied)."""
        gap = now - self._wd_last_ns
        if not self.lockstep:
            t_exp = self._wd_last_ns + self._wd_ns
            n = (t_exp - self._t_last_ns) // self._period_ns
            if n > 0:
                n = min(n, self.max_catchup_periods)
                ua = self._u_pending_v if self.delay else self.u_applied_v
                for _ in range(n):
                    self._step(ua)
                self.u_applied_v = ua
                self._t_last_ns += n * self._period_ns
                self.periods_advanced += n
        self.u_applied_v = self._u_pending_v = self.safe_u_v
        self._wd_tripped = True
        self.watchdog_trips += 1
        self.watchdog_last = {"gap_ms": gap * 1e-6, "timeout_ms": self._wd_ns * 1e-6, "t_ns": now}

    def _watchdog_report(self, now: int) -> None:
        """Raise ``WatchdogExpired`` for a trip (tripping first when the read is the first to see the gap); the
        report acknowledges it, so writes reach the output again after it."""
        if not self._wd_tripped:
            self._watchdog_trip(now)
        self._wd_tripped = False
        self._wd_last_ns = now
        last = self.watchdog_last
        raise WatchdogExpired(f"output watchdog expired: no write for {last['gap_ms']:.4g} ms (timeout "
                              f"{last['timeout_ms']:g} ms); the output went to the safe value {self.safe_u_v:g} V")

    # ---- lifecycle -------------------------------------------------------------------------------------------
    def _on_configure(self) -> None:
        spec = self.chain_spec
        if not spec.u_min_v <= self.initial_u_v <= spec.u_max_v:
            raise ValueError(f"initial_u_v={self.initial_u_v} outside the drive range")
        if not (spec.u_min_v <= self.safe_u_v <= spec.u_max_v):
            raise ValueError(f"safe_u_v={self.safe_u_v} outside the drive range")
        self.chain = ConverterChain(spec)
        self.plant.settle_at(self.initial_u_v)
        self.u_applied_v = self._u_pending_v = self.initial_u_v

    def _on_activate(self) -> None:
        self._t_last_ns = self._now_ns()
        self.injector.activate()

    def _on_deactivate(self) -> None:
        self.disarm_watchdog()

    def _on_safe_state(self) -> None:
        self.u_applied_v = self._u_pending_v = self.safe_u_v

    # ---- per tick (RT path) ----------------------------------------------------------------------------
    def read(self) -> float:
        """RT path. The sensor through the ADC chain (clipped to its range, counted; quantised if asked)."""
        if not self.active:
            raise LifecycleError(f"read() needs state active, is {self.state.value}")
        if self._wd_ns:
            now = self._now_ns()
            if self._wd_tripped or now - self._wd_last_ns > self._wd_ns:
                self._watchdog_report(now)  # raises WatchdogExpired
        y = self._measure()
        chain = self.chain
        if self.quantize:
            return chain.adc_code_to_y_um(chain.y_um_to_adc_code(y))
        return chain.clamp_y_um(y)

    def write(self, u_v: float) -> None:
        """RT path. Saturate (counted) and quantise the drive, then advance the plant: one sample in lockstep,
        the periods that really elapsed in wallclock timing."""
        if not self.active:
            raise LifecycleError(f"write() needs state active, is {self.state.value}")
        chain = self.chain
        u = chain.clamp_u_v(u_v)  # raises on NaN/inf before anything moves
        if self.quantize:
            u = chain.dac_code_to_u_v(chain.u_v_to_dac_code(u))
        if self._wd_ns:
            now = self._now_ns()
            if self._wd_tripped or now - self._wd_last_ns > self._wd_ns:
                if not self._wd_tripped:
                    self._watchdog_trip(now)
                u = self.safe_u_v  # latched until a read has reported it
            else:
                self._wd_last_ns = now
        if self.lockstep:
            if self.delay:
                ua = self._u_pending_v
                self._step(ua)
                self.u_applied_v = ua
                self._u_pending_v = u
            else:
                self._step(u)
                self.u_applied_v = u
            self.periods_advanced += 1
            return
        # wallclock: the periods that elapsed since the last write (at least one)
        now = self._now_ns()
        n = (now - self._t_last_ns) // self._period_ns
        if n < 1:
            n = 1
        # never let the emulated clock run ahead of real time (fast back-to-back writes would build a lead that
        # later hides a real overrun)
        self._t_last_ns = min(self._t_last_ns + n * self._period_ns, now)
        if n > self.max_catchup_periods:  # a multi-second freeze: don't integrate for minutes
            self._t_last_ns = now
            n = self.max_catchup_periods
        self.skipped_periods += n - 1
        step = self._step
        if self.delay:
            # the previous command holds over the periods that elapsed, then this one takes over
            ua = self._u_pending_v
            for _ in range(n):
                step(ua)
            self.u_applied_v = ua
            self._u_pending_v = u
        else:
            for _ in range(n):
                step(u)
            self.u_applied_v = u
        self.periods_advanced += n

    def info(self) -> dict:
        d = super().info()
        d.update({"timing": self.timing, "load_g": self.plant.load_g, "quantize": self.quantize,
                  "u_applied_v": self.u_applied_v, "periods_advanced": self.periods_advanced,
                  "skipped_periods": self.skipped_periods,
                  "dac_saturations": self.chain.dac_saturations if self.chain else 0,
                  "adc_saturations": self.chain.adc_saturations if self.chain else 0,
                  "injection": self.injector.info(),
                  "watchdog": {"armed": bool(self._wd_ns), "timeout_ms": self._wd_ns * 1e-6 if self._wd_ns else None,
                               "trips": self.watchdog_trips, "last": self.watchdog_last}})
        return d

    @property
    def y_true_um(self) -> float:
        """Noise-free displacement (for tests and simulation logs, not the control path)."""
        return self.plant.y_true_um if self.chain is not None else math.nan


def build(settings: SilSettings, ctx) -> SilStage:
    """Registry factory (``hal.registry``): ``ctx.make_plant()`` gives the emulated stage."""
    if ctx.make_plant is None:
        raise ValueError("the SIL driver needs an emulated plant (DriverContext.make_plant)")
    return SilStage(ctx.make_plant(), ctx.ts_s, chain=ctx.chain, quantize=settings.quantize,
                    compute_delay_samples=ctx.compute_delay_samples, timing=settings.timing,
                    safe_u_v=ctx.safe_u_v, initial_u_v=settings.initial_u_v, inject=settings.inject,
                    inject_seed=settings.seed)


from hal.registry import DriverSpec, register  # noqa: E402 (the registry imports this module on first use)

SPEC = register(DriverSpec("sil", SilSettings, build, "software-in-the-loop stage: the emulated plant behind "
                                                      "the converter chain, lockstep or wallclock"))
