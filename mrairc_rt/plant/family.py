"""Load-dependent stage models: the reconstruction rule for loads the paper does not tabulate.

The paper (Sec. II.B.2) gives only the end points: 205 Hz / 18.5 dB at 0 g and 98.4 Hz / -1.73 dB at
1000 g, with "minor changes" of the low-frequency gain. Default rule (every constant is configurable):

* DC gain fixed at Eq. 1's (0.7161 um/V);
* peak frequency from an effective moving mass, f_peak(m) = f0 * sqrt(m0 / (m0 + m)), with m0 fitted so
  that m1 = 1000 g gives f1 = 98.4 Hz (m0 = 299.4 g);
* peak magnitude in dB linear in load between (0 g, 18.5 dB) and (1000 g, -1.73 dB);
* xi and wn solved from that peak and the DC gain (``model_from_peak``);
* beyond m1 (outside the paper's data, up to 1500 g): the linear dB line would fall below the DC gain at
  ~1058 g, where no second-order peak exists, so xi is held at its m1 value and the peak frequency keeps
  following the mass law (the peak then stays at -1.73 dB).

Offline code (not RT path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mrairc_rt.plant.models import EQ1, SecondOrderModel, model_from_peak

MAX_LOAD_G = 1500.0


@dataclass(frozen=True)
class LoadRule:
    dc_gain: float = EQ1.dc_gain
    f0_hz: float = 205.0
    peak0_db: float = 18.5
    f1_hz: float = 98.4
    peak1_db: float = -1.73
    m1_g: float = 1000.0

    @property
    def m0_g(self) -> float:
        r = (self.f1_hz / self.f0_hz) ** 2
        return r * self.m1_g / (1.0 - r)

    def peak_hz(self, load_g: float) -> float:
        return self.f0_hz * math.sqrt(self.m0_g / (self.m0_g + load_g))

    def peak_db(self, load_g: float) -> float:
        m = min(load_g, self.m1_g)
        return self.peak0_db + (self.peak1_db - self.peak0_db) * m / self.m1_g

    def model(self, load_g: float) -> SecondOrderModel:
        check_load_g(load_g)
        return model_from_peak(self.dc_gain, self.peak_hz(load_g), self.peak_db(load_g))


def check_load_g(load_g: float) -> float:
    if isinstance(load_g, bool) or not (isinstance(load_g, (int, float)) and math.isfinite(load_g)
                                        and 0.0 <= load_g <= MAX_LOAD_G):
        raise ValueError(f"load_g must be a number in [0, {MAX_LOAD_G:g}] g, got {load_g!r}")
    return float(load_g)
