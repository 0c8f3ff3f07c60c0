"""The fixed-gain IRC loop as a linear time-invariant discrete system, evaluated exactly and batched (offline).

With kd and kt constant, the loop that ``control/irc.py`` (``Irc.update``) computes and the SIL stage closes
(``hal/drivers/sil.py``: ZOH plant, one-sample compute delay) is linear and time-invariant as long as nothing
saturates. Its state at tick k, before the sample is read:

    s[k] = (x_1[k], ..., x_M[k], u[k-1], y_track[k-1])      x_m = (position, velocity) of plant mode m

and one tick (exactly the sequence of ``Irc.update`` and ``SilStage.write``):

    y[k]        = sum_m x_m,1[k]                              (what the sensor reads)
    y_track[k]  = y_track[k-1] + Ts kt (r[k] - y[k])
    u[k]        = u[k-1] + Ts kd (y_track[k] + y[k] + d u[k-1])
    x_m[k+1]    = A_m x_m[k] + B_m u[k-1]     (compute delay 1: the drive written at k acts from k+1)
    x_m[k+1]    = A_m x_m[k] + B_m u[k]       (compute delay 0)

so s[k+1] = A s[k] + B r[k], y[k] = Cy s[k], u[k] = Cu s[k] + Du r[k]. With one plant mode the poles of A
are those of ``discrete.closed_loop_poles`` (the same loop as a transfer function).

The response is computed in modal form: A = V diag(lambda) V^-1, and each complex-conjugate pair (or pair of
real poles) becomes one real second-order all-pole filter run by ``scipy.signal.lfilter`` (C speed), the
initial state as the filter's initial conditions, every output a two-tap combination of its result. A section of two poles is as well conditioned as the poles
themselves, unlike the closed loop's single high-order transfer function (poles clustered near z = 1 at
10 kHz: its direct-form coefficients lose ~1e-9 um in a 1 s run, measured). Where the eigenvectors are
ill-conditioned (near-repeated poles) the state recursion itself runs instead (numpy, exact, slower).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

#: eigenvector condition number above which the modal form is not trusted (error ~ cond * 1e-16 * |y|)
MAX_MODAL_COND = 1e8


@dataclass(frozen=True)
class LoopSS:
    """A batch of closed loops: ``a`` (B, n, n), ``b`` (B, n); outputs ``c`` (B, 2, n) and ``dr`` (B, 2) for
    (y, u), y[k] = c[:, 0] s[k], u[k] = c[:, 1] s[k] + dr[:, 1] r[k]."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    dr: np.ndarray

    @property
    def n(self) -> int:
        return self.a.shape[-1]

    def __len__(self) -> int:
        return self.a.shape[0]


def closed_loop(zoh: np.ndarray, d: float, kd: np.ndarray, kt: np.ndarray, ts_s: float,
                delay_samples: int = 1) -> LoopSS:
    """The fixed-gain loops of a batch. ``zoh`` (B, M, 6): per candidate and plant mode the ZOH coefficients
    (a11, a12, a21, a22, b1, b2) of ``plant.models.zoh_second_order``; ``kd``, ``kt`` (B,)."""
    zoh = np.asarray(zoh, float)
    if zoh.ndim != 3 or zoh.shape[-1] != 6:
        raise ValueError(f"zoh must be (batch, modes, 6), got {zoh.shape}")
    if delay_samples not in (0, 1):
        raise ValueError(f"delay_samples must be 0 or 1, got {delay_samples!r}")
    nb, nm, _ = zoh.shape
    kd = np.broadcast_to(np.asarray(kd, float), (nb,))
    kt = np.broadcast_to(np.asarray(kt, float), (nb,))
    n = 2 * nm + 2
    iu, it = n - 2, n - 1
    cd, ct = ts_s * kd, ts_s * kt
    cy = np.zeros((nb, n))
    cy[:, 0:2 * nm:2] = 1.0
    # the controller: u[k] = (1 + cd d) u[k-1] + cd y_track[k-1] + cd (1 - ct) y[k] + cd ct r[k]
    a = np.zeros((nb, n, n))
    b = np.zeros((nb, n))
    a[:, it, :] = -ct[:, None] * cy
    a[:, it, it] = 1.0
    b[:, it] = ct
    urow = (cd * (1.0 - ct))[:, None] * cy
    urow[:, iu] = 1.0 + cd * d
    urow[:, it] = cd
    ur = cd * ct
    a[:, iu, :] = urow
    b[:, iu] = ur
    for m in range(nm):
        a11, a12, a21, a22, b1, b2 = (zoh[:, m, j] for j in range(6))
        p, v = 2 * m, 2 * m + 1
        a[:, p, p], a[:, p, v], a[:, v, p], a[:, v, v] = a11, a12, a21, a22
        if delay_samples == 1:
            a[:, p, iu] += b1
            a[:, v, iu] += b2
        else:  # the drive computed now acts over this sample: x' = A x + B_m u[k]
            a[:, p, :] += b1[:, None] * urow
            a[:, v, :] += b2[:, None] * urow
            b[:, p] += b1 * ur
            b[:, v] += b2 * ur
    c = np.stack([cy, a[:, iu, :]], axis=1)
    dr = np.stack([np.zeros(nb), b[:, iu]], axis=1)
    return LoopSS(a, b, c, dr)


def poles(loop: LoopSS) -> np.ndarray:
    """Closed-loop poles, (B, n)."""
    return np.linalg.eigvals(loop.a)


def _recursion(loop: LoopSS, i: int, s0: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(2, N) outputs of candidate ``i`` by the state recursion itself (exact; for ill-conditioned modes)."""
    a, b, c, dr = loop.a[i], loop.b[i], loop.c[i], loop.dr[i]
    s = s0.astype(float).copy()
    out = np.empty((2, len(r)))
    for k, rk in enumerate(r.tolist()):
        out[:, k] = c @ s + dr * rk
        s = a @ s + b * rk
    return out


def _groups(lam: np.ndarray) -> list[tuple[int, ...]]:
    """Pole groups of one all-pole filter each: a complex pair (its member of positive imaginary part), or two
    real poles that are well apart, or one real pole."""
    groups: list[tuple[int, ...]] = [(j,) for j in np.nonzero(lam.imag > 0.0)[0]]
    reals = sorted(np.nonzero(lam.imag == 0.0)[0], key=lambda j: lam[j].real)
    while reals:
        j = reals.pop()
        far = [k for k in reals if abs(lam[j].real - lam[k].real) > 1e-3 * max(abs(lam[j]), abs(lam[k]), 1e-300)]
        if far:
            k = far[0]
            reals.remove(k)
            groups.append((j, k))
        else:
            groups.append((j,))
    return groups


def _modal(lam: np.ndarray, beta: np.ndarray, z0: np.ndarray, cv: np.ndarray, x: np.ndarray,
           out: np.ndarray) -> bool:
    """Adds the outputs cv @ z of the modal system z[k+1] = lam z[k] + beta x[k], z[0] = z0 (one candidate) to
    ``out`` (2, N); False (``out`` untouched) when a mode is not driven by the input (beta = 0: this form cannot
    carry its state).

    Each complex-conjugate pair (or pair of real poles, or single real pole) is one all-pole ``lfilter`` run
    w = x / a(q), a = (1 - lam q)(1 - lam' q): the modal state of lam is z[k] = beta (w[k-1] - lam' w[k-2]) (a
    single real pole: beta w[k-1]), so every output is a two-tap combination of w, and the initial state sets
    w[-1], w[-2]."""
    groups = _groups(lam)
    if any(beta[j] == 0.0 for g in groups for j in g):
        return False
    n_rows = sum(1 if len(g) == 1 and lam[g[0]].imag == 0.0 else 2 for g in groups)
    w = np.empty((n_rows, len(x)))
    coef = np.zeros((out.shape[0], n_rows))
    r = 0
    for g in groups:
        if len(g) == 1 and lam[g[0]].imag == 0.0:  # one real pole: z = beta w[k-1]
            j = g[0]
            lr, wm1 = lam[j].real, (z0[j] / beta[j]).real
            f = signal.lfilter([1.0], [1.0, -lr], x, zi=[lr * wm1])[0]
            w[r, 0], w[r, 1:] = wm1, f[:-1]
            coef[:, r] = (cv[:, j] * beta[j]).real
            r += 1
            continue
        if len(g) == 1:  # a complex pair: z = beta (w[k-1] - conj(lam) w[k-2]), y += 2 Re(c z)
            j = g[0]
            lm = lam[j]
            a1, a2 = -2.0 * lm.real, lm.real * lm.real + lm.imag * lm.imag
            q = z0[j] / beta[j]
            wm2 = q.imag / lm.imag
            wm1 = q.real + lm.real * wm2
            cb = cv[:, j] * beta[j]
            c1, c2 = 2.0 * cb.real, -2.0 * (cb * np.conj(lm)).real
        else:  # two real poles: z1 = b1 (w[k-1] - l2 w[k-2]), z2 = b2 (w[k-1] - l1 w[k-2])
            j, k = g
            l1, l2 = lam[j].real, lam[k].real
            a1, a2 = -(l1 + l2), l1 * l2
            q1, q2 = (z0[j] / beta[j]).real, (z0[k] / beta[k]).real
            wm2 = (q1 - q2) / (l1 - l2)
            wm1 = q1 + l2 * wm2
            cb1, cb2 = (cv[:, j] * beta[j]).real, (cv[:, k] * beta[k]).real
            c1, c2 = cb1 + cb2, -(cb1 * l2 + cb2 * l1)
        f = signal.lfilter([1.0], [1.0, a1, a2], x, zi=[-a1 * wm1 - a2 * wm2, -a2 * wm1])[0]
        w[r, 0], w[r, 1:] = wm1, f[:-1]  # w[k-1]
        w[r + 1, 0], w[r + 1, 1], w[r + 1, 2:] = wm2, wm1, f[:-2]  # w[k-2]
        coef[:, r], coef[:, r + 1] = c1, c2
        r += 2
    out += coef @ w
    return True


def response(loop: LoopSS, s0: np.ndarray, r: np.ndarray, skip: np.ndarray | None = None) -> np.ndarray:
    """Outputs (y, u) of every loop of the batch from initial states ``s0`` (B, n) along the input ``r`` (N,):
    an array (B, 2, N), exact to rounding (modal form, see the module docstring). Candidates where ``skip``
    is True are not computed (NaN)."""
    r = np.asarray(r, float)
    s0 = np.asarray(s0, float)
    nb, n = loop.b.shape
    r0 = float(r[0])
    x = r - r0
    out = np.full((nb, 2, len(r)), np.nan)
    todo = np.ones(nb, bool) if skip is None else ~np.asarray(skip, bool)
    if not todo.any():
        return out
    idx = np.nonzero(todo)[0]
    a, b, c, dr = loop.a[idx], loop.b[idx], loop.c[idx], loop.dr[idx]
    s0 = s0[idx]
    # deviation from the equilibrium at the first input value keeps the modal states small
    with np.errstate(all="ignore"):
        try:
            s_eq = np.linalg.solve(np.eye(n)[None] - a, (b * r0)[..., None])[..., 0]
        except np.linalg.LinAlgError:
            s_eq = np.full((len(idx), n), np.nan)
        s_eq[~np.isfinite(s_eq).all(axis=1)] = 0.0
        lam, v = np.linalg.eig(a)
        try:
            vi = np.linalg.inv(v)
        except np.linalg.LinAlgError:  # some candidate's eigenvectors are singular: invert one by one
            vi = np.stack([np.linalg.pinv(m) if np.linalg.matrix_rank(m) < n else np.linalg.inv(m) for m in v])
        # Frobenius norms bound the 2-norm condition number from above
        cond = np.linalg.norm(v, axis=(1, 2)) * np.linalg.norm(vi, axis=(1, 2))
    ok = np.isfinite(cond) & (cond < MAX_MODAL_COND)
    beta = np.einsum("bij,bj->bi", vi, b)
    z0 = np.einsum("bij,bj->bi", vi, s0 - s_eq)
    cv = np.einsum("boi,bij->boj", c, v)
    base = np.einsum("boi,bi->bo", c, s_eq) + dr * r0
    # a run that starts at rest at its first input value (the raster's hold) stays there until the input
    # moves: the modal filters start at the first sample that differs (with a deviation state of rounding size)
    moving = np.nonzero(x)[0]
    k0 = int(moving[0]) if len(moving) else len(x)
    at_rest = np.max(np.abs(s0 - s_eq), axis=1) <= 1e-12 * (1.0 + np.max(np.abs(s_eq), axis=1))
    for m, i in enumerate(idx):
        ks = k0 if at_rest[m] else 0
        o = out[i]
        o[:, :ks] = base[m][:, None]
        o[:, ks:] = base[m][:, None] + dr[m][:, None] * x[None, ks:]
        if not (ok[m] and _modal(lam[m], beta[m], z0[m] * (ks == 0), cv[m], x[ks:], o[:, ks:])):
            out[i] = _recursion(loop, int(i), s0[m], r)
    return out
