"""The DAC/ADC signal chain of the paper's Fig. 1(b), as its own layer (shared by the SIL stage and the
dSPACE-style driver stub).

    controller u_v (piezo volts, 0-100 V) --/amp_gain--> DAC volts (0-10 V) --16 bit--> dac code
    stage y_um (0-100 um) --sensor 10 V/100 um--> ADC volts (0-10 V) --16 bit--> adc code

Strict conversions (``*_to_code`` / ``code_to_*``) raise ``ValueError`` on non-finite or out-of-range
input: they are the unit edge. ``clamp_*`` helpers saturate, and the chain counts how often, for the
drivers that must saturate rather than fail (a real DAC cannot output 11 V, a real ADC clips).
Everything per-sample here is RT path: floats and ints only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_INF = math.inf


@dataclass(frozen=True)
class ChainSpec:
    dac_bits: int = 16
    dac_min_v: float = 0.0
    dac_max_v: float = 10.0
    amp_gain: float = 10.0
    adc_bits: int = 16
    adc_min_v: float = 0.0
    adc_max_v: float = 10.0
    sensor_um_per_v: float = 10.0  # 0-100 um over 0-10 V

    def __post_init__(self) -> None:
        for name in ("dac_bits", "adc_bits"):
            b = getattr(self, name)
            if not (isinstance(b, int) and 2 <= b <= 32):
                raise ValueError(f"{name} must be an int in [2, 32], got {b!r}")
        if not self.dac_max_v > self.dac_min_v:
            raise ValueError("dac_max_v must exceed dac_min_v")
        if not self.adc_max_v > self.adc_min_v:
            raise ValueError("adc_max_v must exceed adc_min_v")
        if not (self.amp_gain > 0 and self.sensor_um_per_v > 0):
            raise ValueError("amp_gain and sensor_um_per_v must be > 0")

    @property
    def u_min_v(self) -> float:
        return self.dac_min_v * self.amp_gain

    @property
    def u_max_v(self) -> float:
        return self.dac_max_v * self.amp_gain

    @property
    def y_min_um(self) -> float:
        return self.adc_min_v * self.sensor_um_per_v

    @property
    def y_max_um(self) -> float:
        return self.adc_max_v * self.sensor_um_per_v


class ConverterChain:
    """Unit conversions, clamping and saturation counts for one actuator channel and one sensor channel."""

    __slots__ = ("spec", "dac_full_code", "adc_full_code", "_dac_lsb_v", "_adc_lsb_v", "u_min_v", "u_max_v",
                 "y_min_um", "y_max_um", "dac_saturations", "adc_saturations")

    def __init__(self, spec: ChainSpec = ChainSpec()) -> None:
        self.spec = spec
        self.dac_full_code = (1 << spec.dac_bits) - 1
        self.adc_full_code = (1 << spec.adc_bits) - 1
        self._dac_lsb_v = (spec.dac_max_v - spec.dac_min_v) / self.dac_full_code
        self._adc_lsb_v = (spec.adc_max_v - spec.adc_min_v) / self.adc_full_code
        self.u_min_v = spec.u_min_v
        self.u_max_v = spec.u_max_v
        self.y_min_um = spec.y_min_um
        self.y_max_um = spec.y_max_um
        self.dac_saturations = 0
        self.adc_saturations = 0

    # ---- actuator side ----------------------------------------------------------------------------
    def clamp_u_v(self, u_v: float) -> float:
        """RT path. Saturate a drive voltage to the chain's range, counting saturations. Non-finite raises."""
        if not -_INF < u_v < _INF:  # NaN fails every comparison
            raise ValueError(f"drive voltage is not finite: {u_v!r}")
        if u_v < self.u_min_v:
            self.dac_saturations += 1
            return self.u_min_v
        if u_v > self.u_max_v:
            self.dac_saturations += 1
            return self.u_max_v
        return u_v

    def u_v_to_dac_code(self, u_v: float) -> int:
        """Strict: piezo volts -> DAC code (nearest). Raises when outside [u_min_v, u_max_v]."""
        if not (self.u_min_v <= u_v <= self.u_max_v):  # also catches NaN
            raise ValueError(f"u_v={u_v!r} outside the DAC chain range [{self.u_min_v}, {self.u_max_v}] V")
        return int(round((u_v / self.spec.amp_gain - self.spec.dac_min_v) / self._dac_lsb_v))

    def dac_code_to_u_v(self, code: int) -> float:
        if not (0 <= code <= self.dac_full_code):
            raise ValueError(f"dac code {code!r} outside [0, {self.dac_full_code}]")
        return (self.spec.dac_min_v + code * self._dac_lsb_v) * self.spec.amp_gain

    # ---- sensor side ------------------------------------------------------------------------------
    def y_um_to_adc_code(self, y_um: float) -> int:
        """What the ADC produces for a displacement: clipped to the converter's range (counted)."""
        v = y_um / self.spec.sensor_um_per_v
        if v != v:
            raise ValueError("sensor voltage is NaN")
        if v < self.spec.adc_min_v:
            self.adc_saturations += 1
            return 0
        if v > self.spec.adc_max_v:
            self.adc_saturations += 1
            return self.adc_full_code
        return int(round((v - self.spec.adc_min_v) / self._adc_lsb_v))

    def adc_code_to_y_um(self, code: int) -> float:
        """Strict: ADC code -> micrometres. Raises for a code the converter cannot produce."""
        if not (0 <= code <= self.adc_full_code):
            raise ValueError(f"adc code {code!r} outside [0, {self.adc_full_code}]")
        return (self.spec.adc_min_v + code * self._adc_lsb_v) * self.spec.sensor_um_per_v

    def clamp_y_um(self, y_um: float) -> float:
        """Ideal (unquantised) sensor: clip to range, counting; NaN passes through for the fault check."""
        if y_um < self.y_min_um:
            self.adc_saturations += 1
            return self.y_min_um
        if y_um > self.y_max_um:
            self.adc_saturations += 1
            return self.y_max_um
        return y_um
