"""Software-in-the-loop piezo stage behind the hardware interface.

Per tick: ``read()`` samples the sensor through the ADC chain; ``write(u_v)`` saturates and (optionally)
quantises the drive through the DAC chain, then advances the plant. With ``compute_delay_samples=1``
(default) the command written at tick k is applied from tick k+1, as on a real ADC -> compute -> DAC loop
where the DAC updates once the computation is done: the sample that the command was computed from is
already in the past when it takes effect. With 0 it is applied over the sample that follows the write.

Timing modes:
* ``lockstep`` (default): each ``write()`` advances the plant one sample. Deterministic.
* ``wallclock``: each ``write()`` advances the plant by the whole periods that really elapsed since the
  previous one (at least one), so an overrun of the loop shows in the plant exactly as on hardware.
"""

from __future__ import annotations

import math
import time

from hal.base import HardwareInterface, LifecycleError
from hal.converters import ChainSpec, ConverterChain
from hal.models import SecondOrderModel
from hal.presets import LoadRule, check_load_g
from hal.stage import BoucWen, ExtraMode, PiezoStage


class SilStage(HardwareInterface):
    def __init__(self, ts_s: float = 1e-4, load_g: float = 0.0, *,
                 models: dict[float, SecondOrderModel] | None = None, rule: LoadRule = LoadRule(),
                 chain: ChainSpec = ChainSpec(), quantize: bool = False, noise_nm_rms: float = 0.0,
                 seed: int = 0, hysteresis: BoucWen | None = None, extra_modes: tuple[ExtraMode, ...] = (),
                 compute_delay_samples: int = 1, timing: str = "lockstep", safe_u_v: float = 0.0,
                 initial_u_v: float = 0.0, max_catchup_periods: int = 10000) -> None:
        super().__init__()
        if timing not in ("lockstep", "wallclock"):
            raise ValueError(f"timing must be 'lockstep' or 'wallclock', got {timing!r}")
        if compute_delay_samples not in (0, 1):
            raise ValueError(f"compute_delay_samples must be 0 or 1, got {compute_delay_samples!r}")
        self.ts_s = float(ts_s)
        self.timing = timing
        self.lockstep = timing == "lockstep"
        self._models = dict(models or {})
        self._rule = rule
        self.load_g = check_load_g(load_g)
        self.chain_spec = chain
        self.quantize = bool(quantize)
        self.noise_nm_rms = noise_nm_rms
        self.seed = seed
        self.hysteresis = hysteresis
        self.extra_modes = extra_modes
        self.delay = compute_delay_samples
        self.safe_u_v = float(safe_u_v)
        self.initial_u_v = float(initial_u_v)
        self.max_catchup_periods = int(max_catchup_periods)
        self.stage: PiezoStage | None = None
        self.chain: ConverterChain | None = None
        self.u_applied_v = 0.0  # what the piezo sees over the current sample
        self._u_pending_v = 0.0  # written, takes effect next sample (delay 1)
        self.periods_advanced = 0
        self.skipped_periods = 0  # wallclock: periods that elapsed beyond one per write
        self._t_last_ns = 0
        self._period_ns = int(round(self.ts_s * 1e9))

    # ---- models per load ------------------------------------------------------------------------------
    def model_for(self, load_g: float) -> SecondOrderModel:
        load_g = check_load_g(load_g)
        m = self._models.get(load_g)
        return m if m is not None else self._rule.model(load_g)

    def set_load(self, load_g: float) -> None:
        """Change the load live (between ticks); position and velocity stay continuous."""
        model = self.model_for(load_g)
        self.load_g = float(load_g)
        if self.stage is not None:
            self.stage.set_model(model)

    # ---- lifecycle -------------------------------------------------------------------------------------------
    def _on_configure(self) -> None:
        u0 = self.chain_spec.u_min_v <= self.initial_u_v <= self.chain_spec.u_max_v
        if not u0:
            raise ValueError(f"initial_u_v={self.initial_u_v} outside the drive range")
        if not (self.chain_spec.u_min_v <= self.safe_u_v <= self.chain_spec.u_max_v):
            raise ValueError(f"safe_u_v={self.safe_u_v} outside the drive range")
        self.chain = ConverterChain(self.chain_spec)
        self.stage = PiezoStage(self.model_for(self.load_g), self.ts_s, extra_modes=self.extra_modes,
                                hysteresis=self.hysteresis, noise_nm_rms=self.noise_nm_rms, seed=self.seed)
        self.stage.settle_at(self.initial_u_v)
        self.u_applied_v = self._u_pending_v = self.initial_u_v

    def _on_activate(self) -> None:
        self._t_last_ns = time.monotonic_ns()

    def _on_safe_state(self) -> None:
        self.u_applied_v = self._u_pending_v = self.safe_u_v

    # ---- per tick (RT path) ----------------------------------------------------------------------------
    def read(self) -> float:
        if not self.active:
            raise LifecycleError(f"read() needs state active, is {self.state.value}")
        y = self.stage.measure()
        chain = self.chain
        if self.quantize:
            return chain.adc_code_to_y_um(chain.y_um_to_adc_code(y))
        return chain.clamp_y_um(y)

    def write(self, u_v: float) -> None:
        if not self.active:
            raise LifecycleError(f"write() needs state active, is {self.state.value}")
        chain = self.chain
        u = chain.clamp_u_v(u_v)  # raises on NaN/inf before anything moves
        if self.quantize:
            u = chain.dac_code_to_u_v(chain.u_v_to_dac_code(u))
        n = 1
        if not self.lockstep:
            now = time.monotonic_ns()
            n = (now - self._t_last_ns) // self._period_ns
            if n < 1:
                n = 1
            # never let the emulated clock run ahead of real time (fast back-to-back writes would build a
            # lead that later hides a real overrun)
            self._t_last_ns = min(self._t_last_ns + n * self._period_ns, now)
            if n > self.max_catchup_periods:  # a multi-second freeze: don't integrate for minutes
                self._t_last_ns = now
                n = self.max_catchup_periods
            self.skipped_periods += n - 1
        stage = self.stage
        if self.delay:
            # the previous command holds over the periods that elapsed, then this one takes over
            ua = self._u_pending_v
            for _ in range(n):
                stage.step(ua)
            self.u_applied_v = ua
            self._u_pending_v = u
        else:
            for _ in range(n):
                stage.step(u)
            self.u_applied_v = u
        self.periods_advanced += n

    def info(self) -> dict:
        d = super().info()
        d.update({"timing": self.timing, "load_g": self.load_g, "quantize": self.quantize,
                  "u_applied_v": self.u_applied_v, "periods_advanced": self.periods_advanced,
                  "skipped_periods": self.skipped_periods,
                  "dac_saturations": self.chain.dac_saturations if self.chain else 0,
                  "adc_saturations": self.chain.adc_saturations if self.chain else 0})
        return d

    @property
    def y_true_um(self) -> float:
        """Noise-free displacement (for tests and simulation logs, not the control path)."""
        s = self.stage
        return s.x1 + sum(x[0] for x in s._xe) if s is not None else math.nan
