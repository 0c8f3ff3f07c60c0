"""Fits to a frequency response (``frf.Frf``): Eq. 1's second-order model around the first resonance, and a modal
model (the first mode and the higher ones) for the emulator. Offline code.

Second-order fit (``fit_second_order``), the choices (each an argument; docs/method.md section 6):

1. **Bins**: the FRF's valid bins (excited, coherence >= the estimator's threshold), f > 0 for the peak search.
2. **First resonance** (``find_first_resonance``): the lowest-frequency peak of the magnitude (smoothed by a
   5-bin running median) with a prominence of at least ``min_prominence_db`` (0.5 dB: the paper's 1000 g stage
   rises only 1.2 dB above its DC gain); no peak (xi > 0.707) -> the -90 degree phase crossing (the delay and
   the zero-order hold's half sample removed).
3. **Band** (automatic unless ``band_hz`` is given): from the lowest valid frequency to
   f_peak * (f_next / f_peak)^``band_next_frac`` (0.5: half-way in log frequency to the next anti-resonance or
   mode, whichever is lower), at most ``band_max_ratio`` (3) x f_peak.
4. **Model**: sigma^2 / (s^2 + 2 xi wn s + wn^2) + D: the constant D (``residual=True``) absorbs the quasi-static
   response of the modes above the band, which would otherwise distort the first mode (the paper's stage with
   two 0.02 um/V modes at 1.2 and 3 kHz: DC gain -2.0 % without D, -0.1 % with it; tests/unit/ident/test_fit.py). For a response measured through the loop (``Frf.ts_s`` set) the
   model is the exact zero-order-hold discretisation times z^-delay (D times the hold's half-sample delay), so
   the continuous parameters are recovered without the hold's and the delay's bias.
5. **Weights**: weighted complex least squares, w_k = 1 / (|H_k|^2 (eps^2 + (1 - gamma_k^2) / (2 n gamma_k^2))),
   i.e. relative errors (every bin counts like a dB error) with H1's variance (1 - gamma^2) / (2 n gamma^2)
   (n averages) and a model-error floor eps (``rel_floor`` 1 %).
6. **Start**: ``model_from_peak`` (peak frequency and height, DC gain = median of the 8 lowest valid bins), then
   Levenberg-Marquardt in (ln wn, ln xi, ln sigma^2, D/dc).
7. **Confidence intervals** (95 %): from the Jacobian at the optimum, cov = s^2 (J^T J)^-1 with s^2 the weighted
   residual variance (as a least-squares toolbox reports them), on the log parameters.
8. **Fit percentage** (as MATLAB's System Identification Toolbox reports it, ``compare``/``fitpercent``):
   100 (1 - ||G - G_fit|| / ||G - mean(G)||) over the band's valid bins, complex, unweighted.

Modal fit (``fit_modal``): the first mode from the second-order fit, every further peak of prominence
>= ``modal_prominence_db`` (3 dB) as a mode (start: its frequency, xi 0.02, the residue from the residual
response at the peak), then one joint least-squares fit of all modes (+ D) over every valid bin.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage, optimize
from scipy.signal import find_peaks

from mrairc_rt.ident.frf import Frf
from mrairc_rt.plant.models import SecondOrderModel, model_from_peak, zoh_second_order

Z95 = 1.959963984540054


# ---- model responses ---------------------------------------------------------------------------------------
def mode_response(sigma2: float, xi: float, wn: float, f_hz: np.ndarray, ts_s: float | None = None,
                  delay_samples: int = 0) -> np.ndarray:
    """sigma2 / (s^2 + 2 xi wn s + wn^2) at f_hz: continuous (ts_s None) or its exact ZOH discretisation times
    z^-delay (what a loop sampling at ts_s with that compute delay measures)."""
    f = np.asarray(f_hz, float)
    if ts_s is None:
        s = 2j * np.pi * f
        return sigma2 / (s * s + 2 * xi * wn * s + wn * wn)
    a11, a12, a21, a22, b1, b2 = zoh_second_order(sigma2, 2 * xi * wn, wn * wn, ts_s)
    z = np.exp(2j * np.pi * f * ts_s)
    return ((z - a22) * b1 + a12 * b2) / ((z - a11) * (z - a22) - a12 * a21) * z ** (-delay_samples)


def static_response(d: float, f_hz: np.ndarray, ts_s: float | None = None, delay_samples: int = 0) -> np.ndarray:
    """A static gain D as the loop sees it: D, or D e^{-j w ts/2} z^-delay through a ZOH."""
    f = np.asarray(f_hz, float)
    if ts_s is None:
        return np.full(f.shape, d, complex)
    return d * np.exp(-2j * np.pi * f * ts_s * (0.5 + delay_samples))


def model_response(model: SecondOrderModel, f_hz, residual: float = 0.0, modes=(), ts_s=None, delay_samples=0):
    """The response of a model (+ static residual + higher modes (freq_hz, xi, dc_gain)) at f_hz."""
    h = mode_response(model.sigma2, model.xi, model.wn_rad_s, f_hz, ts_s, delay_samples)
    for fm, xm, gm in modes:
        wm = 2 * math.pi * fm
        h = h + mode_response(gm * wm * wm, xm, wm, f_hz, ts_s, delay_samples)
    return h + static_response(residual, f_hz, ts_s, delay_samples) if residual else h


def fit_percent(h: np.ndarray, g: np.ndarray) -> float:
    """100 (1 - ||h - g|| / ||h - mean(h)||), complex (MATLAB's fit percentage, NRMSE)."""
    h, g = np.asarray(h), np.asarray(g)
    return float(100.0 * (1.0 - np.linalg.norm(h - g) / np.linalg.norm(h - np.mean(h))))


# ---- peaks -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Resonance:
    f_peak_hz: float
    peak_db: float
    dc_gain: float
    f_next_hz: float | None  # the next anti-resonance or mode above the peak (None: none in the data)
    next_kind: str  # "anti-resonance" | "mode" | ""
    by: str  # "peak" | "phase"


def _smoothed_db(frf: Frf, sel: np.ndarray) -> np.ndarray:
    return ndimage.median_filter(20 * np.log10(np.abs(frf.h[sel])), size=5, mode="nearest")


def _undelayed_phase(frf: Frf, sel: np.ndarray) -> np.ndarray:
    ph = np.unwrap(np.angle(frf.h[sel]))
    if frf.ts_s is not None:
        ph = ph + 2 * np.pi * frf.f_hz[sel] * frf.ts_s * (0.5 + frf.delay_samples)
    return ph


def find_first_resonance(frf: Frf, min_prominence_db: float = 0.5, next_prominence_db: float = 1.0) -> Resonance:
    sel = frf.valid & (frf.f_hz > 0)
    if np.count_nonzero(sel) < 8:
        raise ValueError(f"only {np.count_nonzero(sel)} valid bins in the response (coherence too low, or too "
                         f"few points): nothing to fit")
    f = frf.f_hz[sel]
    db = _smoothed_db(frf, sel)
    dc = float(np.median(np.abs(frf.h[sel][:8])))
    pk, _ = find_peaks(db, prominence=min_prominence_db)
    pk = [i for i in pk if db[i] > 20 * math.log10(dc) + min_prominence_db]
    if pk:
        i = int(pk[0])
        fp, pdb, by = float(f[i]), float(db[i]), "peak"
        # refine on the raw magnitude around the smoothed peak (+-2 bins)
        lo, hi = max(0, i - 2), min(len(f), i + 3)
        j = lo + int(np.argmax(np.abs(frf.h[sel][lo:hi])))
        fp, pdb = float(f[j]), float(20 * np.log10(np.abs(frf.h[sel][j])))
    else:
        ph = _undelayed_phase(frf, sel)
        k = np.flatnonzero(ph < -np.pi / 2)
        if not len(k):
            raise ValueError("no resonant peak and no -90 degree phase crossing in the response: no second-order "
                             "mode to fit (extend the frequency range)")
        i, by = int(k[0]), "phase"
        fp, pdb = float(f[i]), float(db[i])
    # the next feature above the peak: an anti-resonance (a dip) or another peak
    above = f > fp
    nxt, kind = None, ""
    dips, _ = find_peaks(-db, prominence=next_prominence_db)
    dips = [d for d in dips if above[d]]
    peaks2, _ = find_peaks(db, prominence=next_prominence_db)
    peaks2 = [p for p in peaks2 if above[p] and f[p] > fp * 1.05]
    cands = [(f[d], "anti-resonance") for d in dips[:1]] + [(f[p], "mode") for p in peaks2[:1]]
    if cands:
        nxt, kind = min(cands)
        nxt = float(nxt)
    return Resonance(fp, pdb, dc, nxt, kind, by)


# ---- second-order fit -----------------------------------------------------------------------------------------
@dataclass
class SecondOrderFit:
    model: SecondOrderModel
    residual: float  # D, um/V
    band_hz: tuple[float, float]
    n_bins: int
    fit_percent: float
    ci95: dict  # name -> (lo, hi)
    std: dict  # name -> standard error (log parameters: relative)
    resonance: Resonance
    start: SecondOrderModel
    cost: float
    ts_s: float | None
    delay_samples: int
    meta: dict = field(default_factory=dict)

    def response(self, f_hz, with_residual: bool = True) -> np.ndarray:
        return model_response(self.model, f_hz, self.residual if with_residual else 0.0, (), self.ts_s,
                              self.delay_samples)

    def as_dict(self) -> dict:
        m = self.model
        return {"sigma2": m.sigma2, "xi": m.xi, "wn_rad_s": m.wn_rad_s, "fn_hz": m.wn_rad_s / (2 * math.pi),
                "dc_gain": m.dc_gain, "residual_um_per_v": self.residual, "band_hz": list(self.band_hz),
                "n_bins": self.n_bins, "fit_percent": self.fit_percent,
                "ci95": {k: list(v) for k, v in self.ci95.items()},
                "start": {"f_peak_hz": self.resonance.f_peak_hz, "peak_db": self.resonance.peak_db,
                          "dc_gain": self.resonance.dc_gain, "by": self.resonance.by,
                          "next_hz": self.resonance.f_next_hz, "next": self.resonance.next_kind}}


def _weights(frf: Frf, sel: np.ndarray, rel_floor: float) -> np.ndarray:
    mag2 = np.abs(frf.h[sel]) ** 2
    var = np.full(mag2.shape, rel_floor**2)
    if frf.coherence is not None and frf.n_avg > 1:
        g2 = np.clip(frf.coherence[sel], 1e-6, 1 - 1e-12)
        var = var + (1 - g2) / (2 * frf.n_avg * g2)
    return 1.0 / (mag2 * var)


def _exp(v: float) -> float:
    return math.exp(min(v, 700.0))  # a wild trial step must not raise OverflowError


def _finite(e: np.ndarray) -> np.ndarray:
    """Stacked real and imaginary residuals; a diverged trial step (overflow) costs a large finite value."""
    r = np.concatenate([e.real, e.imag])
    return np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6)


def _ci(x: np.ndarray, jac: np.ndarray, resid: np.ndarray) -> np.ndarray:
    """Standard errors of x from the Jacobian of the weighted residuals at the optimum."""
    dof = max(1, resid.size - x.size)
    s2 = float(resid @ resid) / dof
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        return np.full(x.shape, np.inf)
    return np.sqrt(np.clip(np.diag(cov), 0, None))


def fit_second_order(frf: Frf, band_hz: tuple[float, float] | None = None, residual: bool = True,
                     rel_floor: float = 0.01, min_prominence_db: float = 0.5, band_next_frac: float = 0.5,
                     band_max_ratio: float = 3.0) -> SecondOrderFit:
    """Eq. 1's model fitted around the first resonance (module docstring)."""
    res = find_first_resonance(frf, min_prominence_db)
    f_all = frf.f_hz
    if band_hz is None:
        lo = float(np.min(f_all[frf.valid]))
        hi = res.f_peak_hz * band_max_ratio
        if res.f_next_hz is not None:
            hi = min(hi, res.f_peak_hz * (res.f_next_hz / res.f_peak_hz) ** band_next_frac)
        band_hz = (lo, hi)
    lo, hi = band_hz
    if not lo < res.f_peak_hz < hi:
        raise ValueError(f"the fit band {lo:g}-{hi:g} Hz does not contain the first resonance ({res.f_peak_hz:.1f} Hz)")
    sel = frf.valid & (f_all >= lo) & (f_all <= hi)
    n = int(np.count_nonzero(sel))
    if n < 6:
        raise ValueError(f"only {n} valid bins in the fit band {lo:g}-{hi:g} Hz")
    f, h = f_all[sel], frf.h[sel]
    sw = np.sqrt(_weights(frf, sel, rel_floor))
    try:
        start = model_from_peak(res.dc_gain, res.f_peak_hz, res.peak_db) if res.by == "peak" else None
    except ValueError:
        start = None
    if start is None:  # from the phase crossing: wn there, xi from |H(wn)| = dc / (2 xi)
        xi0 = min(2.0, max(0.05, res.dc_gain / (2 * 10 ** (res.peak_db / 20))))
        wn0 = 2 * math.pi * res.f_peak_hz
        start = SecondOrderModel(res.dc_gain * wn0**2, xi0, wn0)
    dc0 = start.dc_gain
    ts, dl = frf.ts_s, frf.delay_samples

    def unpack(x):
        wn, xi, s2 = _exp(x[0]), _exp(x[1]), _exp(x[2])
        return wn, xi, s2, (x[3] * dc0 if residual else 0.0)

    def resid(x):
        wn, xi, s2, d = unpack(x)
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            g = mode_response(s2, xi, wn, f, ts, dl)
            if residual:
                g = g + static_response(d, f, ts, dl)
        return _finite(sw * (h - g))

    x0 = [math.log(start.wn_rad_s), math.log(start.xi), math.log(start.sigma2)] + ([0.0] if residual else [])
    sol = optimize.least_squares(resid, x0, method="lm", x_scale="jac", max_nfev=2000)
    wn, xi, s2, d = unpack(sol.x)
    se = _ci(sol.x, sol.jac, sol.fun)
    model = SecondOrderModel(s2, xi, wn)
    g = mode_response(s2, xi, wn, f, ts, dl) + (static_response(d, f, ts, dl) if residual else 0.0)
    ci = {"wn_rad_s": (wn * math.exp(-Z95 * se[0]), wn * math.exp(Z95 * se[0])),
          "xi": (xi * math.exp(-Z95 * se[1]), xi * math.exp(Z95 * se[1])),
          "sigma2": (s2 * math.exp(-Z95 * se[2]), s2 * math.exp(Z95 * se[2]))}
    std = {"wn_rad_s": float(se[0]), "xi": float(se[1]), "sigma2": float(se[2])}
    # DC gain sigma2/wn^2: its log-variance from the covariance of (ln wn, ln sigma2)
    if residual:
        ci["residual_um_per_v"] = (d - Z95 * se[3] * dc0, d + Z95 * se[3] * dc0)
        std["residual_um_per_v"] = float(se[3] * dc0)
    return SecondOrderFit(model, float(d), (float(lo), float(hi)), n, fit_percent(h, g), ci, std, res, start,
                          float(sol.cost), ts, dl, meta={"nfev": int(sol.nfev), "status": int(sol.status)})


# ---- modal fit ------------------------------------------------------------------------------------------------
@dataclass
class ModalFit:
    first: SecondOrderModel
    modes: tuple[tuple[float, float, float], ...]  # (freq_hz, xi, dc_gain) of the higher modes
    residual: float
    band_hz: tuple[float, float]
    fit_percent: float
    ts_s: float | None
    delay_samples: int

    def response(self, f_hz) -> np.ndarray:
        return model_response(self.first, f_hz, self.residual, self.modes, self.ts_s, self.delay_samples)

    def as_dict(self) -> dict:
        return {"first": {"sigma2": self.first.sigma2, "xi": self.first.xi, "wn_rad_s": self.first.wn_rad_s},
                "modes": [{"freq_hz": a, "xi": b, "dc_gain": c} for a, b, c in self.modes],
                "residual_um_per_v": self.residual, "band_hz": list(self.band_hz), "fit_percent": self.fit_percent}


def fit_modal(frf: Frf, first: SecondOrderFit | None = None, max_modes: int = 4, modal_prominence_db: float = 3.0,
              rel_floor: float = 0.01) -> ModalFit:
    """The first mode and every further clear peak as modes (module docstring)."""
    first = first or fit_second_order(frf)
    sel = frf.valid & (frf.f_hz > 0)
    f, h = frf.f_hz[sel], frf.h[sel]
    ts, dl = frf.ts_s, frf.delay_samples
    db = _smoothed_db(frf, sel)
    pk, _ = find_peaks(db, prominence=modal_prominence_db)
    f_first = first.model.wn_rad_s / (2 * math.pi)
    pk = [int(i) for i in pk if f[i] > 1.2 * f_first][: max_modes - 1]
    m1 = first.model
    rest = h - mode_response(m1.sigma2, m1.xi, m1.wn_rad_s, f, ts, dl)
    starts = []
    for i in pk:
        # at its resonance a mode g wm^2/(s^2 + 2 xi wm s + wm^2) is -j g/(2 xi): g from the imaginary part
        ri = rest[i] * (np.exp(2j * np.pi * f[i] * ts * (0.5 + dl)) if ts is not None else 1.0)
        xi0 = 0.02
        g0 = float(-2 * xi0 * ri.imag) or 1e-3
        starts.append((f[i], xi0, g0))
    sw = np.sqrt(_weights(frf, sel, rel_floor))
    dc0 = m1.dc_gain

    def unpack(x):
        first_m = (_exp(x[2]), _exp(x[1]), _exp(x[0]))
        modes = [(_exp(x[3 + 3 * k]) / (2 * math.pi), _exp(x[4 + 3 * k]), x[5 + 3 * k] * dc0)
                 for k in range(len(starts))]
        return first_m, modes, x[-1] * dc0

    def resid(x):
        (s2, xi, wn), modes, d = unpack(x)
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            try:
                g = model_response(SecondOrderModel(s2, xi, wn), f, d, modes, ts, dl)
            except ValueError:  # a step of the search left the model's domain
                g = np.full(f.shape, np.inf, complex)
        return _finite(sw * (h - g))

    x0 = [math.log(m1.wn_rad_s), math.log(m1.xi), math.log(m1.sigma2)]
    for fm, xm, gm in starts:
        x0 += [math.log(2 * math.pi * fm), math.log(xm), gm / dc0]
    x0.append(first.residual / dc0 if starts else 0.0)
    sol = optimize.least_squares(resid, x0, method="lm", x_scale="jac", max_nfev=5000)
    (s2, xi, wn), modes, d = unpack(sol.x)
    model = SecondOrderModel(s2, xi, wn)
    g = model_response(model, f, d, modes, ts, dl)
    modes = tuple(sorted((float(a), float(b), float(c)) for a, b, c in modes))
    return ModalFit(model, modes, float(d), (float(f[0]), float(f[-1])), fit_percent(h, g), ts, dl)
