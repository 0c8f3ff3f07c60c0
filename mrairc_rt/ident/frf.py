"""Frequency-response estimates from a recording: H1 from averaged cross- and auto-spectra (Welch), with the
coherence; bins with low coherence are marked invalid and left out of every fit. Offline code.

* open loop: H1 = S_uy / S_uu, coherence |S_uy|^2 / (S_uu S_yy);
* closed loop (the excitation r added to the drive of a low-gain IRC): the reference is the instrument,
  H = S_ry / S_ru — unbiased because r is uncorrelated with the sensor noise that the loop feeds back into u
  (H1 from u and y would be biased toward -1/C where the noise dominates); coherence gamma^2_ry * gamma^2_ru.

Segmenting: a log sweep is analysed in Hann-windowed segments of ``segment_s`` (default 1 s: 1 Hz resolution,
a windowing bias of (1/3)(B_e/B_r)^2, 0.3 % of the peak for the example stage's 16 Hz half-power band) with
50 % overlap; a multisine in whole periods (rectangular window, no overlap: leakage-free), the first period
discarded as transient, its own lines only.

A ``Frf`` is also what the importers produce (measured responses from elsewhere): ``ts_s`` is None for a
continuous-time response, or the sampling period of data measured through a zero-order hold and a compute delay
of ``delay_samples``, which the fits then model exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from mrairc_rt.ident.session import Recording


@dataclass
class Frf:
    f_hz: np.ndarray
    h: np.ndarray  # complex response, um/V
    coherence: np.ndarray | None = None
    valid: np.ndarray | None = None  # bool mask: bins the fits may use (None = all)
    n_avg: int = 1
    ts_s: float | None = None  # sampled through a ZOH (fits model it), None = continuous-time response
    delay_samples: int = 0
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.f_hz = np.asarray(self.f_hz, float)
        self.h = np.asarray(self.h, complex)
        if self.f_hz.ndim != 1 or self.f_hz.shape != self.h.shape:
            raise ValueError(f"frequency and response must be 1-D of equal length, got {self.f_hz.shape} and "
                             f"{self.h.shape}")
        if self.valid is None:
            self.valid = np.isfinite(self.h) & np.isfinite(self.f_hz)
        self.valid = np.asarray(self.valid, bool)
        if self.coherence is not None:
            self.coherence = np.asarray(self.coherence, float)

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.valid))


def _spectra(a: np.ndarray, b: np.ndarray, fs: float, nperseg: int, noverlap: int, window: str):
    f, p = signal.csd(a, b, fs=fs, window=window, nperseg=nperseg, noverlap=noverlap, detrend="constant")
    return f, p


def welch_h1(u: np.ndarray, y: np.ndarray, ts_s: float, nperseg: int, noverlap: int = 0, window="hann",
             r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(f_hz, H, coherence, averages): H1 = S_uy/S_uu, or S_ry/S_ru with an instrument ``r`` (module docstring)."""
    fs = 1.0 / ts_s
    if len(u) < nperseg:
        raise ValueError(f"a recording of {len(u)} samples is shorter than one segment ({nperseg})")
    n_avg = 1 + (len(u) - nperseg) // (nperseg - noverlap)
    if r is None:
        f, puy = _spectra(u, y, fs, nperseg, noverlap, window)
        _, puu = _spectra(u, u, fs, nperseg, noverlap, window)
        _, pyy = _spectra(y, y, fs, nperseg, noverlap, window)
        with np.errstate(divide="ignore", invalid="ignore"):
            h = puy / puu.real
            coh = np.abs(puy) ** 2 / (puu.real * pyy.real)
    else:
        f, pry = _spectra(r, y, fs, nperseg, noverlap, window)
        _, pru = _spectra(r, u, fs, nperseg, noverlap, window)
        _, prr = _spectra(r, r, fs, nperseg, noverlap, window)
        _, puu = _spectra(u, u, fs, nperseg, noverlap, window)
        _, pyy = _spectra(y, y, fs, nperseg, noverlap, window)
        with np.errstate(divide="ignore", invalid="ignore"):
            h = pry / pru
            coh = (np.abs(pry) ** 2 / (prr.real * pyy.real)) * (np.abs(pru) ** 2 / (prr.real * puu.real))
    return f, h, np.nan_to_num(coh, nan=0.0), n_avg


def estimate(rec: Recording, coherence_min: float = 0.9, segment_s: float = 1.0, overlap: float = 0.5,
             discard_periods: int = 1) -> Frf:
    """The frequency response of a session's recording (module docstring): bins inside the excitation's band,
    valid where excited and the coherence is at least ``coherence_min``."""
    exc = rec.excitation
    r = rec.r if rec.closed_loop else None
    if exc["kind"] == "multisine":
        N = int(round(exc["period_s"] / rec.ts_s))
        P = exc["periods"]
        if len(rec.u) < (discard_periods + 1) * N:
            raise ValueError(f"the recording holds {len(rec.u) / N:.2f} periods; need > {discard_periods} + 1")
        n_use = (min(len(rec.u) // N, P) - discard_periods) * N
        sl = slice(discard_periods * N, discard_periods * N + n_use)
        f, h, coh, n_avg = welch_h1(rec.u[sl], rec.y[sl], rec.ts_s, N, 0, "boxcar", None if r is None else r[sl])
        if n_avg < 2:  # one period: no averaging, no coherence
            coh = np.ones_like(coh)
        df = 1.0 / (N * rec.ts_s)
        lines = np.zeros(len(f), bool)
        k = np.round(f / df).astype(int)
        lines[np.isin(k, np.asarray(exc["bins"]))] = True
        excited = lines
    else:
        nper = int(round(segment_s / rec.ts_s))
        nover = int(round(overlap * nper))
        f, h, coh, n_avg = welch_h1(rec.u, rec.y, rec.ts_s, nper, nover, "hann", r)
        lo, hi = exc["f_start_hz"], exc["f_stop_hz"]
        excited = (f >= lo) & (f <= hi)
    keep = excited & (f > 0)
    f, h, coh = f[keep], h[keep], coh[keep]
    valid = np.isfinite(h) & (coh >= coherence_min)
    return Frf(f, h, coh, valid, n_avg, rec.ts_s, rec.delay_samples,
               source=f"{exc['kind']} ({'closed loop, reference as instrument' if rec.closed_loop else 'open loop'})",
               meta={"excitation": exc, "coherence_min": coherence_min, "stage_time_s": rec.stage_time_s,
                     "aborted": rec.aborted, "clamped": rec.clamped})
