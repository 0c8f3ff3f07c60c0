"""Discrete-time realisation of the IRC loop, the reference models and the MIT-rule sensitivity filters.

Offline (configure-time) code; the RT path only ever sees the (b, a) coefficient tuples built here.
Polynomials here are in z^-1, lowest delay first, ``a[0] == 1``.

The implemented loop, at sample k (this is exactly what ``controllers.py`` computes):

    e2[k]      = y_d[k] - y[k]
    y_track[k] = y_track[k-1] + Ts*kt*e2[k]                  (backward-Euler tracking integrator, gain inside)
    v[k]       = y_track[k] + y[k] + d*u[k-1]                (integrator input: y_track + y_hat)
    u[k]       = sat(u[k-1] + Ts*kd*v[k])                    (damping integrator, gain inside, state is u)

``d*u[k-1]`` is the feedthrough of the drive that is being applied (with the one-sample compute delay the
piezo sees u[k-1] while y[k] is sampled), and it keeps the law explicit (no algebraic loop). Gains sit in
front of the integrators, so a change of kd or kt (adaptation, ``set_gains``, a controller switch) moves
the rate of u, never u itself: bumpless by construction.

The plant seen by the controller is P(z) = z^-delay * ZOH{G(s)}.

Reference models (``reference_discretisation``):
* ``loop`` (default): M_damp(z), M_track(z) are the closed loops above with the nominal plant and the
  designed gains, computed exactly. On the nominal plant with the designed gains eps1 = eps2 = 0 to
  rounding, so the design gains are an exact equilibrium of the adaptation (Fig. 6 converges to kd, kt
  themselves, not to a discretisation-biased neighbour).
* ``zoh`` / ``tustin``: Eqs. 8 and 9 discretised directly (ignores the compute delay and the controller's
  own discretisation; kept to show the bias).

Sensitivity filters (MIT rule, Eqs. 12-16): for the loop above, exactly,
    dy/dkd = (1/kd) T_damp[v]      and      dy/dkt = (1/kt) T_track[e2],
and the paper's approximation replaces the unknown closed loops by the reference models. So
    F_d = M_damp/kd0 (Eq. 15's sigma^2/D_m)   and   F_t0 = M_track/(kt0*kd0) (Eq. 16's sigma^2/D_n; the
    factor kd is applied to its output at run time, with the current kd).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import signal

from mrairc_rt.control.design import IrcDesign, SecondOrderModel

Poly = tuple[float, ...]


@dataclass(frozen=True)
class Tf:
    """A discrete transfer function b(z^-1)/a(z^-1), a[0] = 1."""

    b: Poly
    a: Poly

    @property
    def dc_gain(self) -> float:
        return float(sum(self.b) / sum(self.a))

    def order(self) -> int:
        return max(len(self.a), len(self.b)) - 1


def _tf(b: np.ndarray, a: np.ndarray) -> Tf:
    b = np.atleast_1d(np.asarray(b, float))
    a = np.atleast_1d(np.asarray(a, float))
    a0 = a[0]
    n = max(len(a), len(b))
    b = np.pad(b, (0, n - len(b))) / a0
    a = np.pad(a, (0, n - len(a))) / a0
    return Tf(tuple(float(x) for x in b), tuple(float(x) for x in a))


def c2d(num_s: np.ndarray, den_s: np.ndarray, ts_s: float, method: str = "zoh") -> Tf:
    """Continuous num/den (powers of s, highest first) -> discrete Tf in z^-1."""
    bz, az, _ = signal.cont2discrete((np.asarray(num_s, float), np.asarray(den_s, float)), ts_s,
                                     method="bilinear" if method == "tustin" else method)
    bz = np.atleast_1d(np.squeeze(bz))
    az = np.atleast_1d(np.squeeze(az))
    # polynomials in z, highest power first; left-pad the numerator to the denominator's length so that the
    # same coefficients read as polynomials in z^-1
    bz = np.concatenate([np.zeros(len(az) - len(bz)), bz])
    return _tf(bz, az)


def plant_z(g: SecondOrderModel, ts_s: float, delay_samples: int = 1) -> Tf:
    """P(z) = z^-delay ZOH{G}(z)."""
    p = c2d(g.num, g.den, ts_s, "zoh")
    b = np.concatenate([np.zeros(delay_samples), p.b])
    a = np.concatenate([p.a, np.zeros(delay_samples)])
    return _tf(b, a)


def damping_loop_z(p: Tf, d: float, kd: float, ts_s: float) -> Tf:
    """y/y_track of the implemented loop: Ts kd Np / (A_c Dp - Ts kd Np), A_c = 1 - (1 + Ts kd d) z^-1."""
    np_, dp = np.array(p.b), np.array(p.a)
    ac = np.array([1.0, -(1.0 + ts_s * kd * d)])
    den = np.polysub(np.convolve(ac, dp), np.concatenate([ts_s * kd * np_, [0.0]]))
    num = np.concatenate([ts_s * kd * np_, [0.0]])
    return _trim(_tf(num, den))


def tracking_loop_z(md: Tf, kt: float, ts_s: float) -> Tf:
    """y/y_d: Ts kt Nd / ((1 - z^-1) Dd + Ts kt Nd) (backward-Euler tracking integrator)."""
    nd, dd = np.array(md.b), np.array(md.a)
    den = np.convolve([1.0, -1.0], dd)
    num = np.concatenate([ts_s * kt * nd, [0.0]])
    den = den + num
    return _trim(_tf(num, den))


def _trim(t: Tf) -> Tf:
    """Drop trailing coefficient pairs that are zero in both b and a (pure padding)."""
    b, a = list(t.b), list(t.a)
    while len(a) > 1 and abs(a[-1]) < 1e-300 and abs(b[-1]) < 1e-300:
        a.pop()
        b.pop()
    return Tf(tuple(b), tuple(a))


@dataclass(frozen=True)
class DiscreteDesign:
    """Everything the RT controllers need, as plain coefficient tuples."""

    ts_s: float
    delay_samples: int
    d: float
    kd0: float
    kt0: float
    m_damp: Tf
    m_track: Tf
    f_damp: Tf  # sensitivity filter for kd: ~ (1/kd0) M_damp
    f_track0: Tf  # sensitivity filter for kt, before the run-time factor kd: ~ M_track/(kt0 kd0)
    method: str


def discretise(des: IrcDesign, ts_s: float, delay_samples: int = 1, method: str = "loop",
               m_track_a0: float | None = None) -> DiscreteDesign:
    """Build the discrete reference models and sensitivity filters from an analytical design.

    ``m_track_a0`` overrides the constant term of M_track's denominator and numerator (e.g. the paper's
    printed 3.847e11 instead of kt*kd*sigma^2); only meaningful for ``zoh``/``tustin``.
    """
    if ts_s <= 0:
        raise ValueError("ts_s must be > 0")
    if method == "loop":
        if m_track_a0 is not None:
            raise ValueError("m_track_a0 applies to the zoh/tustin reference models only")
        p = plant_z(des.model, ts_s, delay_samples)
        md = damping_loop_z(p, des.d, des.kd, ts_s)
        mt = tracking_loop_z(md, des.kt, ts_s)
    elif method in ("zoh", "tustin"):
        md = c2d(des.m_damp_num, des.m_damp_den, ts_s, method)
        mt_num, mt_den = np.array(des.m_track_num), np.array(des.m_track_den)
        if m_track_a0 is not None:
            mt_num = np.array([m_track_a0])
            mt_den = mt_den.copy()
            mt_den[-1] = m_track_a0
        mt = c2d(mt_num, mt_den, ts_s, method)
    else:
        raise ValueError(f"reference discretisation must be loop, zoh or tustin; got {method!r}")
    fd = Tf(tuple(x / des.kd for x in md.b), md.a)
    ft0 = Tf(tuple(x / (des.kt * des.kd) for x in mt.b), mt.a)
    return DiscreteDesign(ts_s=ts_s, delay_samples=delay_samples, d=des.d, kd0=des.kd, kt0=des.kt,
                          m_damp=md, m_track=mt, f_damp=fd, f_track0=ft0, method=method)


@lru_cache(maxsize=256)
def _plant_z_cached(g: SecondOrderModel, ts_s: float, delay_samples: int) -> Tf:
    return plant_z(g, ts_s, delay_samples)


def closed_loop_poles(g: SecondOrderModel, d: float, kd: float, kt: float, ts_s: float,
                      delay_samples: int = 1) -> np.ndarray:
    """Poles (in z) of the implemented discrete IRC loop on plant ``g`` with fixed gains."""
    p = _plant_z_cached(g, ts_s, delay_samples)
    mt = tracking_loop_z(damping_loop_z(p, d, kd, ts_s), kt, ts_s)
    a = np.array(mt.a)
    return np.roots(a)  # a is in z^-1 lowest-first == polynomial in z highest-first


def is_stable(g: SecondOrderModel, d: float, kd: float, kt: float, ts_s: float, delay_samples: int = 1,
              margin: float = 0.0) -> bool:
    return bool(np.all(np.abs(closed_loop_poles(g, d, kd, kt, ts_s, delay_samples)) < 1.0 - margin))
