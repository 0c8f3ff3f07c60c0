"""Linear stage models: the second-order form of the paper's Eq. 2, and Eq. 1 itself.

Offline code (not RT path). ``hal`` is the lower layer: it never imports ``mrairc_rt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm


@dataclass(frozen=True)
class SecondOrderModel:
    """G(s) = sigma2 / (s^2 + 2 xi wn s + wn^2), u in volts (amplifier output), y in micrometres."""

    sigma2: float
    xi: float
    wn_rad_s: float

    def __post_init__(self) -> None:
        for name in ("sigma2", "wn_rad_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.xi) and self.xi >= 0):
            raise ValueError(f"xi must be finite and >= 0, got {self.xi!r}")

    @classmethod
    def from_coefficients(cls, b0: float, a1: float, a0: float) -> "SecondOrderModel":
        """From G(s) = b0 / (s^2 + a1 s + a0), the form of the paper's Eq. 1."""
        if not (a0 > 0 and b0 > 0 and a1 >= 0):
            raise ValueError(f"need b0 > 0, a1 >= 0, a0 > 0; got b0={b0}, a1={a1}, a0={a0}")
        wn = math.sqrt(a0)
        return cls(sigma2=float(b0), xi=float(a1) / (2.0 * wn), wn_rad_s=wn)

    @property
    def dc_gain(self) -> float:
        return self.sigma2 / self.wn_rad_s**2

    @property
    def num(self) -> np.ndarray:
        return np.array([self.sigma2])

    @property
    def den(self) -> np.ndarray:
        return np.array([1.0, 2.0 * self.xi * self.wn_rad_s, self.wn_rad_s**2])



# The paper's Eq. 1: the nominal (0 g) stage, u in volts at the piezo, y in micrometres.
EQ1 = SecondOrderModel.from_coefficients(1.198e6, 110.0, 1.673e6)


def freq_response(model: SecondOrderModel, f_hz: np.ndarray) -> np.ndarray:
    """Complex G(j 2 pi f)."""
    s = 2j * np.pi * np.asarray(f_hz, float)
    return model.sigma2 / (s * s + 2.0 * model.xi * model.wn_rad_s * s + model.wn_rad_s**2)


def measure_peak(model: SecondOrderModel, f_lo_hz: float = 1.0, f_hi_hz: float = 5000.0) -> tuple[float, float]:
    """Bode peak (frequency in Hz, magnitude in dB) measured numerically on the model's own frequency
    response: a log grid, then golden-section refinement around the largest sample. Independent of the
    closed-form peak used to build the models."""
    f = np.geomspace(f_lo_hz, f_hi_hz, 4000)
    mag = np.abs(freq_response(model, f))
    i = int(np.argmax(mag))
    lo, hi = f[max(i - 1, 0)], f[min(i + 1, len(f) - 1)]
    gr = (math.sqrt(5) - 1) / 2
    for _ in range(80):
        a = hi - gr * (hi - lo)
        b = lo + gr * (hi - lo)
        if abs(freq_response(model, np.array([a]))[0]) > abs(freq_response(model, np.array([b]))[0]):
            hi = b
        else:
            lo = a
    fp = 0.5 * (lo + hi)
    return float(fp), float(20 * np.log10(abs(freq_response(model, np.array([fp]))[0])))


def model_from_peak(dc_gain: float, peak_hz: float, peak_db: float) -> SecondOrderModel:
    """Solve xi and wn of Eq. 2 from a DC gain and a Bode peak (frequency, absolute magnitude in dB).

    |G|max / dc = 1 / (2 xi sqrt(1 - xi^2)) and f_peak = f_n sqrt(1 - 2 xi^2), valid for xi < 1/sqrt(2)
    (a resonant peak above the DC gain must exist)."""
    if not (dc_gain > 0 and peak_hz > 0 and math.isfinite(peak_db)):
        raise ValueError(f"need dc_gain > 0, peak_hz > 0; got {dc_gain}, {peak_hz}")
    ratio = 10 ** (peak_db / 20) / dc_gain
    if ratio <= 1.0:
        raise ValueError(f"peak {peak_db} dB is not above the DC gain {20 * math.log10(dc_gain):.2f} dB: "
                         "a second-order model with that peak does not exist")
    q = 1.0 / ratio**2  # = 4 xi^2 (1 - xi^2)
    xi2 = (1.0 - math.sqrt(1.0 - q)) / 2.0
    xi = math.sqrt(xi2)
    wn = 2 * math.pi * peak_hz / math.sqrt(1.0 - 2.0 * xi2)
    return SecondOrderModel(sigma2=dc_gain * wn * wn, xi=xi, wn_rad_s=wn)

def zoh_second_order(sigma2: float, two_xi_wn: float, wn2: float, ts_s: float) -> tuple[float, ...]:
    """Exact ZOH of y'' + 2 xi wn y' + wn^2 y = sigma2 u with state (y, y'); returns a11 a12 a21 a22 b1 b2."""
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0] = -wn2
    m[1, 1] = -two_xi_wn
    m[1, 2] = sigma2
    e = expm(m * ts_s)
    return (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]), float(e[0, 2]), float(e[1, 2]))
