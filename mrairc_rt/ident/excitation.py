"""Excitation signals for identification, as sans-I/O step objects: ``next()`` gives the next sample of the
drive *deviation* from the operating point, in volts (RT path: floats only, no allocation beyond floats).
Everything else (the multisine's table, the description) is computed at construction, offline.

* ``LogSweep``: exponential (logarithmic) swept sine from f_start to f_stop over ``duration_s``, constant
  amplitude (as the paper's 200 mV sweep), raised-cosine fade-in and fade-out. Equal time per octave.
  Phase phi(t) = 2 pi f_start L (exp(t/L) - 1), L = T / ln(f_stop/f_start).
* ``Multisine``: a periodic sum of sines on the DFT bins of one period (leakage-free when whole periods are
  analysed), flat amplitude, Schroeder phases (``schroeder_phases``) refined by ``crest_iterations`` of
  clipping at 80 % of the peak with the amplitudes restored (crest factor, every bin of 2 Hz - 4 kHz in a 1 s
  period: 1.66 with Schroeder's phases, 1.45 after 30 iterations; a log grid of 100 lines per decade stays
  near 3.6: Schroeder's phases assume a slow chirp, which a sparse low-frequency grid is not), scaled to a peak amplitude; every bin between f_lo and f_hi (``lines="linear"``) or a log
  grid of bins (``lines="log"``). The table of one period is precomputed; ``next()`` reads it. A fade-in over
  the first ``fade_s`` (inside the first period, which the estimator discards as transient).
"""

from __future__ import annotations

import math

import numpy as np


class Excitation:
    """Base: ``n_samples`` samples, then zeros. ``kind`` names the estimator to use."""

    kind = "abstract"
    __slots__ = ("ts_s", "n_samples", "amplitude_v", "k")

    def reset(self) -> None:
        self.k = 0

    def next(self) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def duration_s(self) -> float:
        return self.n_samples * self.ts_s

    def describe(self) -> dict:
        raise NotImplementedError  # pragma: no cover

    def band_hz(self) -> tuple[float, float]:
        raise NotImplementedError  # pragma: no cover

    def spec(self) -> dict:
        """What rebuilds this excitation cheaply (``from_spec``): its parameters, and for a multisine its table
        (float64 bytes): the expensive part is computed once, e.g. in the daemon's helper process."""
        raise NotImplementedError  # pragma: no cover

    def signal(self) -> np.ndarray:
        """The whole excitation (offline helper, for tests and plots): ``next()`` from a fresh start."""
        k = self.k
        self.reset()
        x = np.array([self.next() for _ in range(self.n_samples)])
        self.k = k
        return x


def _check(ts_s: float, amplitude_v: float, f_lo: float, f_hi: float) -> None:
    if not (ts_s > 0 and math.isfinite(ts_s)):
        raise ValueError(f"ts_s must be > 0, got {ts_s}")
    if not (amplitude_v > 0 and math.isfinite(amplitude_v)):
        raise ValueError(f"amplitude_v must be > 0, got {amplitude_v}")
    if not (0 < f_lo < f_hi <= 0.5 / ts_s):
        raise ValueError(f"need 0 < f_lo ({f_lo}) < f_hi ({f_hi}) <= Nyquist ({0.5 / ts_s:g} Hz)")


class LogSweep(Excitation):
    kind = "sweep"
    __slots__ = ("f_start_hz", "f_stop_hz", "_w1L", "_invL", "_nf", "fade_s")

    def __init__(self, ts_s: float, f_start_hz: float, f_stop_hz: float, duration_s: float, amplitude_v: float,
                 fade_s: float = 0.02) -> None:
        _check(ts_s, amplitude_v, f_start_hz, f_stop_hz)
        if not duration_s > 4 * fade_s:
            raise ValueError(f"duration_s ({duration_s}) must exceed 4 fade_s ({fade_s})")
        self.ts_s = float(ts_s)
        self.f_start_hz, self.f_stop_hz = float(f_start_hz), float(f_stop_hz)
        self.amplitude_v = float(amplitude_v)
        self.fade_s = float(fade_s)
        self.n_samples = int(round(duration_s / ts_s))
        L = duration_s / math.log(f_stop_hz / f_start_hz)
        self._w1L = 2 * math.pi * f_start_hz * L
        self._invL = 1.0 / L
        self._nf = max(1, int(round(fade_s / ts_s)))
        self.reset()

    def next(self) -> float:
        """RT path. The next sample (V, deviation from the operating point); 0.0 after the end."""
        k = self.k
        n = self.n_samples
        if k >= n:
            return 0.0
        self.k = k + 1
        t = k * self.ts_s
        x = self.amplitude_v * math.sin(self._w1L * (math.exp(t * self._invL) - 1.0))
        nf = self._nf
        if k < nf:
            x *= 0.5 - 0.5 * math.cos(math.pi * k / nf)
        elif k >= n - nf:
            x *= 0.5 - 0.5 * math.cos(math.pi * (n - k) / nf)
        return x

    def band_hz(self) -> tuple[float, float]:
        return self.f_start_hz, self.f_stop_hz

    def describe(self) -> dict:
        return {"kind": self.kind, "f_start_hz": self.f_start_hz, "f_stop_hz": self.f_stop_hz,
                "duration_s": self.duration_s, "amplitude_v": self.amplitude_v, "fade_s": self.fade_s}

    def spec(self) -> dict:
        return {"kind": self.kind, "ts_s": self.ts_s, "f_start_hz": self.f_start_hz, "f_stop_hz": self.f_stop_hz,
                "duration_s": self.n_samples * self.ts_s, "amplitude_v": self.amplitude_v, "fade_s": self.fade_s}


def schroeder_phases(bins) -> np.ndarray:
    """Schroeder's phases for equal-amplitude lines at harmonic numbers ``bins`` (increasing):
    phi_k = -2 pi sum_{l<k} (b_k - b_l) / K, the group delay growing with the cumulative power (a chirp in
    disguise). For consecutive bins 1..K this is the textbook -pi k (k - 1) / K."""
    b = np.asarray(bins, float)
    K = len(b)
    csum = np.concatenate(([0.0], np.cumsum(b)[:-1]))  # sum_{l<k} b_l
    idx = np.arange(K)
    return -2 * np.pi * (idx * b - csum) / K


class Multisine(Excitation):
    kind = "multisine"
    __slots__ = ("period_samples", "periods", "bins", "_table", "crest_factor", "f_lo_hz", "f_hi_hz", "_nf",
                 "lines", "fade_s", "lines_per_decade")

    def __init__(self, ts_s: float, f_lo_hz: float, f_hi_hz: float, period_s: float, periods: int,
                 amplitude_v: float, lines: str = "linear", lines_per_decade: int = 100, fade_s: float = 0.02,
                 crest_iterations: int = 30) -> None:
        _check(ts_s, amplitude_v, f_lo_hz, f_hi_hz)
        if not (isinstance(periods, int) and periods >= 2):
            raise ValueError(f"periods must be an int >= 2 (the first is discarded as transient), got {periods!r}")
        if lines not in ("linear", "log"):
            raise ValueError(f"lines must be 'linear' or 'log', got {lines!r}")
        self.ts_s = float(ts_s)
        N = int(round(period_s / ts_s))
        df = 1.0 / (N * ts_s)
        k_lo, k_hi = max(1, math.ceil(f_lo_hz / df - 1e-9)), min(N // 2 - 1, math.floor(f_hi_hz / df + 1e-9))
        if k_hi < k_lo:
            raise ValueError(f"no DFT bin of a {period_s} s period lies in [{f_lo_hz}, {f_hi_hz}] Hz")
        if lines == "linear":
            bins = np.arange(k_lo, k_hi + 1)
        else:
            n = max(2, int(math.ceil(lines_per_decade * math.log10(k_hi / k_lo))) + 1)
            bins = np.unique(np.round(np.geomspace(k_lo, k_hi, n)).astype(int))
        X = np.zeros(N // 2 + 1, complex)
        X[bins] = np.exp(1j * schroeder_phases(bins))
        x = np.fft.irfft(X, N)
        for _ in range(int(crest_iterations)):  # clip at 80 % of the peak, keep the phases, restore flat amplitudes
            c = 0.8 * np.max(np.abs(x))
            ph = np.angle(np.fft.rfft(np.clip(x, -c, c))[bins])
            X[:] = 0.0
            X[bins] = np.exp(1j * ph)
            x = np.fft.irfft(X, N)
        peak = float(np.max(np.abs(x)))
        x *= amplitude_v / peak
        self.crest_factor = float(amplitude_v / np.sqrt(np.mean(x * x)))
        self._table = tuple(float(v) for v in x)
        self.period_samples = N
        self.periods = periods
        self.bins = tuple(int(b) for b in bins)
        self.amplitude_v = float(amplitude_v)
        self.f_lo_hz, self.f_hi_hz = float(bins[0] * df), float(bins[-1] * df)
        self.lines = lines
        self.lines_per_decade = int(lines_per_decade)
        self.fade_s = float(fade_s)
        self._nf = max(1, min(N // 2, int(round(fade_s / ts_s))))
        self.n_samples = N * periods
        self.reset()

    def next(self) -> float:
        """RT path. The next sample (V, deviation from the operating point); 0.0 after the last period."""
        k = self.k
        if k >= self.n_samples:
            return 0.0
        self.k = k + 1
        x = self._table[k % self.period_samples]
        nf = self._nf
        if k < nf:
            x *= 0.5 - 0.5 * math.cos(math.pi * k / nf)
        return x

    def band_hz(self) -> tuple[float, float]:
        return self.f_lo_hz, self.f_hi_hz

    def spec(self) -> dict:
        d = self.describe()
        d.update(ts_s=self.ts_s, table=np.asarray(self._table, dtype=np.float64).tobytes(),
                 period_samples=self.period_samples)
        return d

    @classmethod
    def from_spec(cls, d: dict) -> "Multisine":
        """The multisine of ``spec()`` without recomputing its table (a copy and a check: ~0.1 ms)."""
        self = cls.__new__(cls)
        table = np.frombuffer(bytes(d["table"]), dtype=np.float64)
        N = int(d["period_samples"])
        if len(table) != N or N < 2 or not int(d["periods"]) >= 2:
            raise ValueError("multisine spec: the table does not match period_samples, or fewer than 2 periods")
        if not (np.all(np.isfinite(table)) and np.max(np.abs(table)) <= 1.0001 * float(d["amplitude_v"])):
            raise ValueError("multisine spec: table values outside the amplitude")
        self.ts_s = float(d["ts_s"])
        self._table = tuple(table.tolist())
        self.period_samples = N
        self.periods = int(d["periods"])
        self.bins = tuple(int(b) for b in d["bins"])
        self.amplitude_v = float(d["amplitude_v"])
        self.crest_factor = float(d["crest_factor"])
        self.f_lo_hz, self.f_hi_hz = float(d["f_lo_hz"]), float(d["f_hi_hz"])
        self.lines = str(d["lines"])
        self.lines_per_decade = int(d["lines_per_decade"] or 0)
        self.fade_s = float(d["fade_s"])
        self._nf = max(1, min(N // 2, int(round(self.fade_s / self.ts_s))))
        self.n_samples = N * self.periods
        self.reset()
        return self

    def describe(self) -> dict:
        return {"kind": self.kind, "f_lo_hz": self.f_lo_hz, "f_hi_hz": self.f_hi_hz, "lines": self.lines,
                "n_lines": len(self.bins), "period_s": self.period_samples * self.ts_s, "periods": self.periods,
                "amplitude_v": self.amplitude_v, "crest_factor": self.crest_factor, "fade_s": self.fade_s,
                "lines_per_decade": self.lines_per_decade if self.lines == "log" else None,
                "bins": list(self.bins)}  # the excited DFT bins of one period (the estimator's lines)


def excitation_from_spec(d: dict) -> Excitation:
    """Rebuild an excitation from ``Excitation.spec()`` (raises ValueError for a bad spec)."""
    kind = d.get("kind")
    if kind == LogSweep.kind:
        return LogSweep(float(d["ts_s"]), float(d["f_start_hz"]), float(d["f_stop_hz"]), float(d["duration_s"]),
                        float(d["amplitude_v"]), fade_s=float(d["fade_s"]))
    if kind == Multisine.kind:
        return Multisine.from_spec(d)
    raise ValueError(f"unknown excitation kind {kind!r}")
