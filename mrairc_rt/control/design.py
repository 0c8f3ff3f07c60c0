"""Analytical IRC design (paper Sec. III) and the MRAIRC reference models (Eqs. 8, 9).

Sans-I/O, offline (not RT path). All polynomials are numpy coefficient arrays, highest power first,
in the Laplace variable s.

Sign conventions (as the paper's Fig. 4 and Eq. 13):
    y_hat   = y + d*u                       (feedthrough added to the measured output)
    u       = (kd/s) * (y_track + y_hat)    (damping integrator in POSITIVE feedback)
    y_track = (kt/s) * (y_d - y)            (tracking integrator, negative feedback)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mrairc_rt.plant.models import EQ1, SecondOrderModel  # noqa: F401  (re-exported)

# Published values, kept only to report where the paper disagrees with its own equations.
PAPER_KD_TEXT = 1098.0  # Eq. 17
PAPER_KT_TEXT = 258.0  # Eq. 17
PAPER_D_TEXT = -1.43  # Eq. 17
PAPER_MDAMP_DEN = (1.0, 1648.0, 1.842e6, 1.286e9)  # Eq. 18
PAPER_MTRACK_A0 = 3.847e11  # Eq. 18, constant term of M_track's denominator (and its numerator)


def feedthrough_d(g: SecondOrderModel) -> float:
    """Eq. 3: d = -2 sigma^2 / wn^2."""
    return -2.0 * g.dc_gain


def xi_max(g: SecondOrderModel, d: float) -> float:
    """Eq. 5: the largest damping ratio the damping loop can reach."""
    inner = g.wn_rad_s**2 + g.sigma2 / d
    if inner <= 0:
        raise ValueError("Eq. 5 undefined: wn^2 + sigma^2/d <= 0 (d too small in magnitude)")
    return 0.5 * (g.wn_rad_s / math.sqrt(inner) - 1.0)


def kd_at_xi_max(g: SecondOrderModel, d: float) -> float:
    """Eq. 6: the damping gain that attains xi_max."""
    inner = g.wn_rad_s**2 + g.sigma2 / d
    if inner <= 0:
        raise ValueError("Eq. 6 undefined: wn^2 + sigma^2/d <= 0")
    return (1.0 / abs(d)) * g.wn_rad_s * math.sqrt(g.wn_rad_s / math.sqrt(inner))


def kt_kd_bound(g: SecondOrderModel, d: float) -> float:
    """Eq. 7: kt*kd < -(sigma^2 + d wn^2)/d^2 (light-damping Routh-Hurwitz bound)."""
    return -(g.sigma2 + d * g.wn_rad_s**2) / d**2


def damping_loop(g: SecondOrderModel, d: float, kd: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 4/8/13: y/y_track = C G / (1 - C G_hat), C = kd/s, G_hat = G + d. Returns (num, den)."""
    den = np.polysub(np.polymul([1.0, 0.0], g.den), kd * np.polyadd(g.num, d * g.den))
    num = kd * g.num
    return _monic(num, den)


def tracking_loop(g: SecondOrderModel, d: float, kd: float, kt: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 9: y/y_d = Ct Cd G / (1 - Cd G_hat + Ct Cd G), Ct = kt/s. Returns (num, den)."""
    num_d, den_d = damping_loop(g, d, kd)
    den = np.polyadd(np.polymul([1.0, 0.0], den_d), kt * num_d)
    num = kt * num_d
    return _monic(num, den)


def _monic(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lead = den[0]
    return np.asarray(num, float) / lead, np.asarray(den, float) / lead


@dataclass(frozen=True)
class IrcDesign:
    """The complete analytical design: gains and both reference models."""

    model: SecondOrderModel
    d: float
    kd: float
    kt: float
    xi_max: float
    kt_kd_max: float
    m_damp_num: np.ndarray = field(repr=False)
    m_damp_den: np.ndarray = field(repr=False)
    m_track_num: np.ndarray = field(repr=False)
    m_track_den: np.ndarray = field(repr=False)

    @property
    def kt_max(self) -> float:
        """Eq. 7 solved for kt at the designed kd."""
        return self.kt_kd_max / self.kd

    def as_dict(self) -> dict:
        return {
            "d": self.d,
            "kd": self.kd,
            "kt": self.kt,
            "kt_max": self.kt_max,
            "xi_max": self.xi_max,
            "m_damp": {"num": self.m_damp_num.tolist(), "den": self.m_damp_den.tolist()},
            "m_track": {"num": self.m_track_num.tolist(), "den": self.m_track_den.tolist()},
        }


def design_irc(g: SecondOrderModel, kt: float = PAPER_KT_TEXT, kd: float | None = None,
               d: float | None = None) -> IrcDesign:
    """Steps (2)-(3) of the paper: d, kd, kt and the reference models for model ``g``.

    ``kd`` and ``d`` default to Eqs. 6 and 3; ``kt`` defaults to the paper's 258 (Eq. 7 only bounds it).
    """
    d_ = feedthrough_d(g) if d is None else float(d)
    if not d_ < 0:
        raise ValueError(f"feedthrough d must be negative, got {d_}")
    kd_ = kd_at_xi_max(g, d_) if kd is None else float(kd)
    if not (math.isfinite(kt) and kt > 0 and math.isfinite(kd_) and kd_ > 0):
        raise ValueError(f"kd and kt must be finite and > 0, got kd={kd_}, kt={kt}")
    md_num, md_den = damping_loop(g, d_, kd_)
    mt_num, mt_den = tracking_loop(g, d_, kd_, kt)
    return IrcDesign(model=g, d=d_, kd=kd_, kt=float(kt), xi_max=xi_max(g, d_),
                     kt_kd_max=kt_kd_bound(g, d_), m_damp_num=md_num, m_damp_den=md_den,
                     m_track_num=mt_num, m_track_den=mt_den)


def paper_discrepancies(des: IrcDesign) -> list[dict]:
    """Where the paper's printed numbers disagree with its own equations (for the nominal Eq. 1 design)."""
    g = des.model
    out = []
    md_den_paper_kd = damping_loop(g, des.d, PAPER_KD_TEXT)[1]
    out.append({
        "what": "kd (Eq. 17 text) vs Eq. 6",
        "paper": PAPER_KD_TEXT,
        "equations": des.kd,
        "rel_diff": PAPER_KD_TEXT / des.kd - 1.0,
        "note": ("Eq. 18's printed M_damp denominator (1648, 1.842e6, 1.286e9) is reproduced by kd = "
                 f"{des.kd:.1f}; kd = 1098 would give ({md_den_paper_kd[1]:.0f}, {md_den_paper_kd[2]:.4g}, "
                 f"{md_den_paper_kd[3]:.4g})."),
    })
    kt_implied = PAPER_MTRACK_A0 / (des.kd * g.sigma2)
    out.append({
        "what": "M_track constant term (Eq. 18) vs kt*kd*sigma^2",
        "paper": PAPER_MTRACK_A0,
        "equations": des.kt * des.kd * g.sigma2,
        "rel_diff": PAPER_MTRACK_A0 / (des.kt * des.kd * g.sigma2) - 1.0,
        "note": (f"3.847e11 = kt*kd*sigma^2 needs kt = {kt_implied:.1f}, not the printed {PAPER_KT_TEXT:g}; "
                 f"kt = {des.kt:g} gives {des.kt * des.kd * g.sigma2:.4g}."),
    })
    for i, name in ((1, "s^2"), (2, "s^1"), (3, "s^0")):
        out.append({
            "what": f"M_damp denominator {name} coefficient (Eq. 18) vs Eq. 8",
            "paper": PAPER_MDAMP_DEN[i],
            "equations": float(des.m_damp_den[i]),
            "rel_diff": PAPER_MDAMP_DEN[i] / float(des.m_damp_den[i]) - 1.0,
            "note": "agrees to the printed precision" if abs(PAPER_MDAMP_DEN[i] / des.m_damp_den[i] - 1) < 2e-3
            else "disagrees",
        })
    out.append({
        "what": "d (Eq. 17) vs Eq. 3",
        "paper": PAPER_D_TEXT,
        "equations": des.d,
        "rel_diff": PAPER_D_TEXT / des.d - 1.0,
        "note": "rounding only",
    })
    return out
