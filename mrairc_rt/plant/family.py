"""Load-dependent stage models: a family ``load (g) -> second-order model`` interpolated between anchor
models (identified loads), and the paper's reconstruction rule as one instance of it.

``LoadFamily`` interpolates each segment between neighbouring anchors in physical coordinates (every
choice is an argument, docs/method.md section 6):

* frequency (``frequency``): ``"mass"`` = 1/f^2 linear in load, i.e. an effective moving mass
  (f^2 = k / (M + a m): exact for a spring-mass stage whose load adds to the moving mass), or ``"linear"``;
  applied to the natural frequency (``frequency_of="natural"``) or to the Bode peak frequency (``"peak"``);
* damping (``damping``): ``"loglinear"`` = ln(xi) linear in load (damping ratios of loaded stages change by
  factors, the paper's by 12x from 0 to 1000 g), ``"linear"`` = xi linear, or ``"peak_db"`` = the Bode peak
  magnitude in dB linear in load (the paper's rule);
* DC gain: linear in load.

Outside the anchors (below the first, above the last, up to ``MAX_LOAD_G``) the frequency keeps the law of the
nearest segment (extrapolated) if along it a load lowers the frequency, else it is held; damping and DC gain are
held at the end anchor's values. One anchor: the same model for every load.

The paper's rule (``LoadRule``; Sec. II.B.2 gives only 205 Hz / 18.5 dB at 0 g and 98.4 Hz / -1.73 dB at
1000 g, with "minor changes" of the low-frequency gain) is the family of those two anchors with
``frequency="mass", frequency_of="peak", damping="peak_db"`` and the DC gain of Eq. 1:

* f_peak(m) = f0 * sqrt(m0 / (m0 + m)) (1/f^2 linear in load), m0 = 299.4 g so that 1000 g gives 98.4 Hz;
* peak magnitude in dB linear in load between (0 g, 18.5 dB) and (1000 g, -1.73 dB); xi and wn solved from
  that peak and the DC gain (``model_from_peak``);
* beyond m1 (up to 1500 g): the peak is held (a linear dB line would fall below the DC gain at ~1058 g, where
  no second-order peak exists), i.e. xi is held, and the peak frequency keeps following the mass law.

Offline code (not RT path).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

from mrairc_rt.plant.models import EQ1, SecondOrderModel, model_from_peak

MAX_LOAD_G = 1500.0

FREQUENCY_LAWS = ("mass", "linear")
FREQUENCY_OF = ("natural", "peak")
DAMPING_LAWS = ("loglinear", "linear", "peak_db")


def peak_of(m: SecondOrderModel) -> tuple[float, float]:
    """Closed-form Bode peak (Hz, dB) of a second-order model with xi < 1/sqrt(2)."""
    if not m.xi < 1 / math.sqrt(2):
        raise ValueError(f"xi = {m.xi:.4g} >= 1/sqrt(2): the model has no resonant peak")
    f = m.wn_rad_s / (2 * math.pi) * math.sqrt(1 - 2 * m.xi**2)
    return f, 20 * math.log10(m.dc_gain / (2 * m.xi * math.sqrt(1 - m.xi**2)))


class LoadFamily:
    """``family(load_g) -> SecondOrderModel``, interpolated between anchor models (module docstring)."""

    def __init__(self, anchors: Sequence[tuple[float, SecondOrderModel]], frequency: str = "mass",
                 frequency_of: str = "natural", damping: str = "loglinear") -> None:
        if frequency not in FREQUENCY_LAWS or frequency_of not in FREQUENCY_OF or damping not in DAMPING_LAWS:
            raise ValueError(f"frequency in {FREQUENCY_LAWS}, frequency_of in {FREQUENCY_OF}, damping in "
                             f"{DAMPING_LAWS}; got {frequency!r}, {frequency_of!r}, {damping!r}")
        pts = sorted((check_load_g(g), m) for g, m in anchors)
        if not pts:
            raise ValueError("a load family needs at least one anchor model")
        if len({g for g, _ in pts}) != len(pts):
            raise ValueError("anchor loads must be distinct")
        self.frequency, self.frequency_of, self.damping = frequency, frequency_of, damping
        self.loads_g = tuple(g for g, _ in pts)
        self.anchors = tuple(m for _, m in pts)
        # per anchor: (frequency Hz in the interpolated sense, damping coordinate, DC gain)
        self._f = tuple(peak_of(m)[0] if frequency_of == "peak" else m.wn_rad_s / (2 * math.pi)
                        for m in self.anchors)
        self._d = tuple(peak_of(m)[1] if damping == "peak_db" else
                        (math.log(m.xi) if damping == "loglinear" else m.xi) for m in self.anchors)
        self._dc = tuple(m.dc_gain for m in self.anchors)
        if damping == "loglinear" and any(m.xi <= 0 for m in self.anchors):
            raise ValueError("log-linear damping needs xi > 0 at every anchor")

    def __call__(self, load_g: float) -> SecondOrderModel:
        return self.model(load_g)

    def _segment(self, g: float) -> tuple[int, float]:
        L = self.loads_g
        i = 0
        while i < len(L) - 2 and g > L[i + 1]:
            i += 1
        return i, (g - L[i]) / (L[i + 1] - L[i])

    def model(self, load_g: float) -> SecondOrderModel:
        g = check_load_g(load_g)
        if len(self.loads_g) == 1:
            return self.anchors[0]
        if g in self.loads_g:  # an identified load: its model exactly
            return self.anchors[self.loads_g.index(g)]
        i, t = self._segment(g)
        f0, f1 = self._f[i], self._f[i + 1]
        if (t < 0 or t > 1) and f1 > f0:
            # outside the anchors the end segment's law is followed only while a load lowers the frequency (a
            # mass law); an end segment whose frequency rises with load (the paper's heavily damped 1000 g natural
            # frequency) is not extrapolated: the end anchor's frequency is held
            t = 0.0 if t < 0 else 1.0
        if self.frequency == "mass":
            inv = (1 - t) / f0**2 + t / f1**2  # extrapolated outside [0, 1]
            if not inv > 0:
                raise ValueError(f"the mass law of the load family has no frequency at {g:g} g")
            f = 1 / math.sqrt(inv)
        else:
            f = (1 - t) * f0 + t * f1
            if not f > 0:
                raise ValueError(f"the linear frequency law of the load family is <= 0 at {g:g} g")
        tc = min(max(t, 0.0), 1.0)  # damping and DC gain are held outside the anchors
        dc = (1 - tc) * self._dc[i] + tc * self._dc[i + 1]
        dv = (1 - tc) * self._d[i] + tc * self._d[i + 1]
        if self.damping == "peak_db":
            q = (dc / 10 ** (dv / 20)) ** 2  # = 4 xi^2 (1 - xi^2)
            if not q < 1:
                raise ValueError(f"peak {dv:.3f} dB at {g:g} g is not above the DC gain: no second-order model")
            xi = math.sqrt((1 - math.sqrt(1 - q)) / 2)
        elif self.damping == "loglinear":
            xi = math.exp(dv)
        else:
            xi = dv
        if self.frequency_of == "peak":
            if self.damping == "peak_db":
                return model_from_peak(dc, f, dv)
            if not xi < 1 / math.sqrt(2):
                raise ValueError(f"xi = {xi:.4g} at {g:g} g has no peak frequency")
            wn = 2 * math.pi * f / math.sqrt(1 - 2 * xi * xi)
        else:
            wn = 2 * math.pi * f
        return SecondOrderModel(sigma2=dc * wn * wn, xi=xi, wn_rad_s=wn)

    def check_envelope(self, lo_g: float = 0.0, hi_g: float = MAX_LOAD_G, n: int = 61) -> None:
        """Raise unless a model exists at every load of [lo_g, hi_g] (a grid plus the anchors)."""
        for k in range(n):
            self.model(lo_g + (hi_g - lo_g) * k / (n - 1))


@dataclass(frozen=True)
class LoadRule:
    """The paper's reconstruction rule (module docstring): a two-anchor ``LoadFamily``."""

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

    @cached_property
    def family(self) -> LoadFamily:
        return LoadFamily([(0.0, model_from_peak(self.dc_gain, self.f0_hz, self.peak0_db)),
                           (self.m1_g, model_from_peak(self.dc_gain, self.f1_hz, self.peak1_db))],
                          frequency="mass", frequency_of="peak", damping="peak_db")

    def model(self, load_g: float) -> SecondOrderModel:
        return self.family.model(load_g)


def perturbed_family(family, resonance_pct: float = 0.0, damping_pct: float = 0.0, gain_pct: float = 0.0):
    """``family`` with every load's main mode perturbed: wn x (1 + resonance_pct/100), xi x (1 + damping_pct/100),
    sigma^2 x (1 + gain_pct/100) at that wn (so the DC gain moves by gain_pct). The family itself when all are 0."""
    if not (resonance_pct or damping_pct or gain_pct):
        return family
    kw, kx, kg = 1 + resonance_pct / 100, 1 + damping_pct / 100, 1 + gain_pct / 100
    if not (kw > 0 and kx > 0 and kg > 0):
        raise ValueError("perturbations must leave wn, xi and the gain > 0 (each > -100 %)")

    def true_model(load_g: float) -> SecondOrderModel:
        m = family(load_g)
        wn = m.wn_rad_s * kw
        return SecondOrderModel(sigma2=m.dc_gain * kg * wn * wn, xi=m.xi * kx, wn_rad_s=wn)

    return true_model


def check_load_g(load_g: float) -> float:
    if isinstance(load_g, bool) or not (isinstance(load_g, (int, float)) and math.isfinite(load_g)
                                        and 0.0 <= load_g <= MAX_LOAD_G):
        raise ValueError(f"load_g must be a number in [0, {MAX_LOAD_G:g}] g, got {load_g!r}")
    return float(load_g)
