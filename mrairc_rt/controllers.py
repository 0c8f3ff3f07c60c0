"""IRC and MRAIRC controllers: one implementation of each law, updated once per sample, no I/O.

RT path: ``update()`` of both classes runs inside the 10 kHz loop. It uses floats, tuples and local
variables only: no logging, no pydantic, no numpy, no allocation beyond Python floats.

Both controllers realise the loop documented in ``discrete.py``; MRAIRC adds the reference models and
the adaptation of kd and kt (Eqs. 15-16, MIT rule). Sign convention of the adaptation gains is the
paper's: ``kd_dot = gamma_d * eps1 * s_d`` with the published gamma_d < 0 (Eq. 20). The paper's Eq. 14
gives dy/dkd the wrong sign (it is ~ +F_d[e1] at low frequency, not -F_d[e1]); its negative adaptation
gains undo that, so -gamma_d > 0 is the MIT-rule step size. See docs/method.md.

Law variants (``MraircParams.law``):
* ``paper``: Eqs. 15-16 as printed: s_d = F_d[e1], e1 = y_track - y; s_t = kd * F_t0[e2].
  No normalisation. Taken with the Eq. 20 gains it diverges on the heavily damped 1000 g stage.
* ``normalized`` (default): the exact sensitivity of the implemented loop, s_d = F_d[v] (v is the damping
  integrator's input y_track + y + d*u), normalised gradient steps
      kd_dot = gamma_d * eps1 * s_d / (1 + s_d^2 / rho_d^2)   (same for kt with rho_t),
  so the step is bounded whatever the excitation, and parameter projection onto the configured box and
  onto kt*kd <= kt_kd_max (the Routh-Hurwitz set of Eq. 7, scaled by a margin).
Adaptation also freezes while the drive is saturated (the gradient is meaningless there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mrairc_rt.discrete import DiscreteDesign, Tf
from mrairc_rt.safe_set import SafeSet


class Iir:
    """Transposed direct-form II IIR filter, explicit state. RT path."""

    __slots__ = ("b", "a", "s", "n", "y")

    def __init__(self, tf: Tf) -> None:
        b, a = list(tf.b), list(tf.a)
        n = max(len(a), len(b))
        b += [0.0] * (n - len(b))
        a += [0.0] * (n - len(a))
        if a[0] != 1.0:
            raise ValueError("a[0] must be 1")
        self.b = tuple(b)
        self.a = tuple(a)
        self.n = n - 1
        self.s = [0.0] * max(self.n, 1)
        self.y = 0.0

    def reset_steady(self, x: float) -> None:
        """State of the filter resting at a constant input ``x`` (output = DC gain * x)."""
        b, a, n = self.b, self.a, self.n
        yss = x * sum(b) / sum(a)
        s = self.s
        acc = 0.0
        for i in range(n, 0, -1):
            acc += b[i] * x - a[i] * yss
            s[i - 1] = acc
        self.y = yss

    def step(self, x: float) -> float:
        b = self.b
        a = self.a
        s = self.s
        y = b[0] * x + s[0]
        n = self.n
        for i in range(1, n):
            s[i - 1] = b[i] * x - a[i] * y + s[i]
        s[n - 1] = b[n] * x - a[n] * y
        self.y = y
        return y


@dataclass(frozen=True)
class Limits:
    """Drive range and gain box. Gains are always kept inside; kt*kd additionally below kt_kd_max."""

    u_min_v: float = 0.0
    u_max_v: float = 100.0
    kd_min: float = 100.0
    kd_max: float = 20000.0
    kt_min: float = 10.0
    kt_max: float = 2000.0
    kt_kd_max: float = math.inf
    safe: SafeSet | None = None  # projection onto the computed stable set kt <= kt_limit(kd)


class Irc:
    """Standard IRC with fixed gains (Fig. 4). Also runs the reference models for monitoring, so the
    same telemetry (y_m1, y_m2, eps1, eps2) is available whichever controller is active."""

    name = "irc"
    __slots__ = ("dd", "lim", "ts_s", "d", "kd", "kt", "u", "y_track", "v", "e1", "e2", "y_m1", "y_m2",
                 "eps1", "eps2", "saturated", "_md", "_mt", "kd_init", "kt_init")

    def __init__(self, dd: DiscreteDesign, limits: Limits = Limits(), kd: float | None = None,
                 kt: float | None = None) -> None:
        self.dd = dd
        self.lim = limits
        self.ts_s = dd.ts_s
        self.d = dd.d
        self.kd_init = dd.kd0 if kd is None else float(kd)
        self.kt_init = dd.kt0 if kt is None else float(kt)
        self._md = Iir(dd.m_damp)
        self._mt = Iir(dd.m_track)
        self.kd = self.kd_init
        self.kt = self.kt_init
        self.set_gains(kd=self.kd_init, kt=self.kt_init)
        self.reset(0.0, 0.0)

    # ---- offline helpers (not RT path) ------------------------------------------------------------------
    def set_gains(self, kd: float | None = None, kt: float | None = None) -> None:
        lim = self.lim
        for name, val, lo, hi in (("kd", kd, lim.kd_min, lim.kd_max), ("kt", kt, lim.kt_min, lim.kt_max)):
            if val is None:
                continue
            if not (isinstance(val, (int, float)) and math.isfinite(val) and lo <= val <= hi):
                raise ValueError(f"{name}={val!r} outside its bounds [{lo:g}, {hi:g}]")
        kd_ = self.kd if kd is None else float(kd)
        kt_ = self.kt if kt is None else float(kt)
        if kd_ * kt_ > lim.kt_kd_max:
            raise ValueError(f"kt*kd = {kd_ * kt_:.4g} exceeds the stability bound {lim.kt_kd_max:.4g}")
        if lim.safe is not None and not lim.safe.contains(kd_, kt_):
            raise ValueError(f"(kd={kd_:.6g}, kt={kt_:.6g}) is outside the stable set of the load envelope "
                             f"(kd in [{lim.safe.kd_min:.4g}, {lim.safe.kd_max:.4g}], "
                             f"kt <= {lim.safe.kt_limit(kd_):.4g} at this kd)")
        self.kd, self.kt = kd_, kt_

    def reset(self, y_um: float, u_v: float, y_d_um: float | None = None) -> None:
        """Bumpless start from rest at measurement ``y_um`` with the drive at ``u_v``: the integrator
        states are set so that the next output continues from ``u_v`` with zero rate (v = 0)."""
        self.u = float(u_v)
        self.y_track = -(y_um + self.d * u_v)
        self.v = 0.0
        self.e2 = 0.0 if y_d_um is None else y_d_um - y_um
        self.e1 = self.y_track - y_um
        self._md.reset_steady(self.y_track)
        self._mt.reset_steady(y_um if y_d_um is None else y_d_um)
        self.y_m1 = self._md.y
        self.y_m2 = self._mt.y
        self.eps1 = y_um - self.y_m1
        self.eps2 = y_um - self.y_m2
        self.saturated = False

    def take_over(self, other: "Irc") -> None:
        """Bumpless switch: continue from another controller's loop and reference-model states."""
        self.u = other.u
        self.y_track = other.y_track
        self.v, self.e1, self.e2 = other.v, other.e1, other.e2
        for mine, theirs in ((self._md, other._md), (self._mt, other._mt)):
            if mine.a == theirs.a and mine.b == theirs.b:
                mine.s[:] = theirs.s
                mine.y = theirs.y
        self.y_m1, self.y_m2, self.eps1, self.eps2 = other.y_m1, other.y_m2, other.eps1, other.eps2
        self.saturated = other.saturated

    def _project(self, kd: float, kt: float) -> tuple[float, float]:
        """Projection onto the box, then onto kt*kd <= kt_kd_max, then onto the computed stable set
        (kt gives way: it is the slower loop). RT path."""
        lim = self.lim
        if kd > lim.kd_max:
            kd = lim.kd_max
        elif kd < lim.kd_min:
            kd = lim.kd_min
        if kt > lim.kt_max:
            kt = lim.kt_max
        elif kt < lim.kt_min:
            kt = lim.kt_min
        if kt * kd > lim.kt_kd_max:
            kt = lim.kt_kd_max / kd
        safe = lim.safe
        if safe is not None:
            if kd > safe.kd_max:
                kd = safe.kd_max
            elif kd < safe.kd_min:
                kd = safe.kd_min
            ktl = safe.kt_limit(kd)
            if kt > ktl:
                kt = ktl
        return kd, kt

    # ---- RT path ----------------------------------------------------------------------------------------------
    def update(self, y_um: float, y_d_um: float) -> float:
        """One sample of the IRC law; returns the drive voltage u_v to write."""
        ts = self.ts_s
        e2 = y_d_um - y_um
        yt = self.y_track + ts * self.kt * e2
        v = yt + y_um + self.d * self.u
        u = self.u + ts * self.kd * v
        lim = self.lim
        # conditional integration: while the drive is at a limit, the tracking integrator is held only when
        # the error pushes further into that limit (holding it regardless latches the drive at the rail)
        if u > lim.u_max_v:
            u = lim.u_max_v
            self.saturated = True
            if e2 > 0.0:
                yt = self.y_track
        elif u < lim.u_min_v:
            u = lim.u_min_v
            self.saturated = True
            if e2 < 0.0:
                yt = self.y_track
        else:
            self.saturated = False
        self.y_track = yt
        self.u = u
        self.v = v
        self.e2 = e2
        self.e1 = yt - y_um
        ym1 = self._md.step(yt)
        ym2 = self._mt.step(y_d_um)
        self.y_m1 = ym1
        self.y_m2 = ym2
        self.eps1 = y_um - ym1
        self.eps2 = y_um - ym2
        return u


@dataclass(frozen=True)
class MraircParams:
    law: str = "normalized"  # "paper" | "normalized"
    gamma_d: float = -8.4e9  # Eq. 20
    gamma_t: float = -1.2e9  # Eq. 20
    rho_d: float = 4.6e-5  # normalisation scale of s_d; inf = no normalisation
    rho_t: float = 5.6e-4  # normalisation scale of s_t; inf = no normalisation
    freeze_when_saturated: bool = True

    def __post_init__(self) -> None:
        if self.law not in ("paper", "normalized"):
            raise ValueError(f"law must be 'paper' or 'normalized', got {self.law!r}")
        for name in ("gamma_d", "gamma_t"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        for name in ("rho_d", "rho_t"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")


class Mrairc(Irc):
    """MRAIRC (Fig. 5): the IRC law with kd, kt adapted by the MIT rule."""

    name = "mrairc"
    __slots__ = ("p", "_fd", "_ft", "s_d", "s_t", "adapting", "_exact", "_inv_rd2", "_inv_rt2")

    def __init__(self, dd: DiscreteDesign, params: MraircParams = MraircParams(), limits: Limits = Limits(),
                 kd: float | None = None, kt: float | None = None) -> None:
        self.p = params
        self._fd = Iir(dd.f_damp)
        self._ft = Iir(dd.f_track0)
        self._exact = params.law == "normalized"
        self._inv_rd2 = 0.0 if math.isinf(params.rho_d) else 1.0 / params.rho_d**2
        self._inv_rt2 = 0.0 if math.isinf(params.rho_t) else 1.0 / params.rho_t**2
        self.adapting = True
        self.s_d = 0.0
        self.s_t = 0.0
        super().__init__(dd, limits, kd, kt)

    def reset(self, y_um: float, u_v: float, y_d_um: float | None = None) -> None:
        super().reset(y_um, u_v, y_d_um)
        self._fd.reset_steady(self.v if self._exact else self.e1)
        self._ft.reset_steady(self.e2)
        self.s_d = self._fd.y
        self.s_t = self.kd * self._ft.y

    def take_over(self, other: Irc) -> None:
        super().take_over(other)
        if isinstance(other, Mrairc) and other._exact == self._exact and other._fd.a == self._fd.a:
            for mine, theirs in ((self._fd, other._fd), (self._ft, other._ft)):
                mine.s[:] = theirs.s
                mine.y = theirs.y
        else:
            self._fd.reset_steady(self.v if self._exact else self.e1)
            self._ft.reset_steady(self.e2)
        self.kd, self.kt = other.kd, other.kt

    def reset_gains(self) -> None:
        self.kd, self.kt = self.kd_init, self.kt_init

    # ---- RT path ----------------------------------------------------------------------------------------------
    def update(self, y_um: float, y_d_um: float) -> float:
        u = Irc.update(self, y_um, y_d_um)
        s_d = self._fd.step(self.v if self._exact else self.e1)
        s_t0 = self._ft.step(self.e2)
        kd = self.kd
        s_t = kd * s_t0
        self.s_d = s_d
        self.s_t = s_t
        if self.adapting and not (self.saturated and self.p.freeze_when_saturated):
            p = self.p
            ts = self.ts_s
            kd += ts * p.gamma_d * self.eps1 * s_d / (1.0 + s_d * s_d * self._inv_rd2)
            kt = self.kt + ts * p.gamma_t * self.eps2 * s_t / (1.0 + s_t * s_t * self._inv_rt2)
            kd, kt = self._project(kd, kt)
            if kd == kd and kt == kt:  # NaN guard: never let a NaN into the gains
                self.kd = kd
                self.kt = kt
        return u


# ---- multiple models, switching and tuning (MMST) ---------------------------------------------------------------
class LoadBank:
    """A bank of output predictors, one per load of the identified family (the paper's Step 1 identifies the
    nominal AND the loaded models). Each predictor is the ZOH plant of its load in complex modal form,
    ``z <- lam*z + beta*u``, ``y_hat = Re z`` (one complex multiply-add per model and tick), driven by the drive
    that is actually applied. ``J_i`` is an exponentially weighted mean of the squared prediction error
    ``e_i = y - y_hat_i``, ``C_i`` the same mean of ``e_i * e_(i+1)`` (neighbouring models).
    ``estimate()`` (called every few ms, not every tick) returns the load whose response explains the measured
    output best: for each neighbouring pair (a, b) the least-squares weight ``w`` of
    ``y ~ (1 - w) y_hat_a + w y_hat_b``, i.e. ``w = (J_a - C_ab) / (J_a + J_b - 2 C_ab)``; load =
    ``load_a + w (load_b - load_a)`` in the pair the present estimate walks to (or, clearly better, jumps to). Sensor noise cancels in
    ``e_a - e_b`` and is uncorrelated with it, so the estimate is unbiased under noise (a fit through the J
    values alone is pulled toward the middle of a cell by the noise floor). None when the bank cannot tell
    the models apart (no excitation: a hold, a slow scan under noise). RT path: ``step``."""

    __slots__ = ("loads_g", "lam", "beta", "z", "J", "C", "alpha", "n", "spread_floor", "hysteresis", "_pu",
                 "_py", "rel_spread")

    def __init__(self, loads_g: tuple[float, ...], poles_residues: tuple[tuple[complex, complex], ...],
                 ts_s: float, tau_s: float = 0.2, spread_floor_um2: float = 1e-8, hysteresis: float = 0.1,
                 prefilter: Tf | None = None, rel_spread: float = 0.05) -> None:
        if len(loads_g) < 2 or list(loads_g) != sorted(set(loads_g)):
            raise ValueError("the bank needs at least two loads, strictly increasing")
        if len(poles_residues) != len(loads_g):
            raise ValueError("one (pole, residue) pair per load")
        if not tau_s > 0:
            raise ValueError("tau_s must be > 0")
        self.loads_g = tuple(float(x) for x in loads_g)
        self.lam = [pr[0] for pr in poles_residues]
        self.beta = [pr[1] for pr in poles_residues]
        self.n = len(loads_g)
        self.z = [0j] * self.n
        self.J = [0.0] * self.n
        self.C = [0.0] * (self.n - 1)
        self.alpha = min(1.0, ts_s / tau_s)
        self.spread_floor = spread_floor_um2
        self.rel_spread = rel_spread
        self.hysteresis = hysteresis
        # the same band-pass on the drive and on the measurement (it commutes with every linear predictor), so
        # the models are compared only in the band where they differ: DC offsets and an unmodelled high mode are
        # kept out
        self._pu = Iir(prefilter) if prefilter is not None else None
        self._py = Iir(prefilter) if prefilter is not None else None

    def settle(self, u_v: float, y_um: float | None = None) -> None:
        """Predictors at rest for a constant drive; errors forgotten."""
        self.z = [b * u_v / (1.0 - lam) for lam, b in zip(self.lam, self.beta)]
        self.J = [0.0] * self.n
        self.C = [0.0] * (self.n - 1)
        if self._pu is not None:
            # the band-pass removes DC: the predictors then work on deviations and start at rest at zero
            self._pu.reset_steady(u_v)
            self._py.reset_steady(self.z[0].real if y_um is None else y_um)
            self.z = [0j] * self.n

    def step(self, y_um: float, u_applied_v: float) -> None:
        """Score the predictions of this sample against ``y_um``, then advance with the drive applied over the
        next sample. RT path."""
        if self._pu is not None:
            y_um = self._py.step(y_um)
            u_applied_v = self._pu.step(u_applied_v)
        z, J, C, lam, beta, a = self.z, self.J, self.C, self.lam, self.beta, self.alpha
        zi = z[0]
        e_prev = y_um - zi.real
        J[0] += a * (e_prev * e_prev - J[0])
        z[0] = lam[0] * zi + beta[0] * u_applied_v
        for i in range(1, self.n):
            zi = z[i]
            e = y_um - zi.real
            J[i] += a * (e * e - J[i])
            C[i - 1] += a * (e_prev * e - C[i - 1])
            z[i] = lam[i] * zi + beta[i] * u_applied_v
            e_prev = e

    def pair_fit(self, i: int) -> tuple[float, float]:
        """(w, residual) of the least-squares fit of the output by models i and i + 1, w clamped to [0, 1]."""
        ja, jb, c = self.J[i], self.J[i + 1], self.C[i]
        dd = ja + jb - 2.0 * c  # mean square of e_a - e_b = y_hat_b - y_hat_a
        if not dd > 0.0:
            return 0.0, ja
        w = (ja - c) / dd
        w = 0.0 if w < 0.0 else 1.0 if w > 1.0 else w
        return w, ja - 2.0 * w * (ja - c) + w * w * dd

    def estimate(self, current_g: float) -> float | None:
        J = self.J
        jmin = min(J)
        if max(J) - jmin < self.spread_floor + self.rel_spread * jmin:
            return None
        fits = [self.pair_fit(i) for i in range(self.n - 1)]  # (w, residual) per neighbouring pair
        best_i = min(range(self.n - 1), key=lambda k: fits[k][1])
        # from the pair that holds the present estimate, walk to a neighbouring pair while the fit is clamped
        # toward it and it fits no worse (the estimate is continuous across the model two pairs share) ...
        loads = self.loads_g
        i = 0
        while i < self.n - 2 and loads[i + 1] < current_g:
            i += 1
        w, r = fits[i]
        step = 1 if w >= 1.0 else -1 if w <= 0.0 else 0  # one direction only: no walking back and forth
        while step:
            j = i + step
            if not 0 <= j <= self.n - 2 or fits[j][1] > r:
                break
            i, (w, r) = j, fits[j]
            if not (w >= 1.0 if step > 0 else w <= 0.0):
                break
        # ... and jump to a distant pair only if it fits clearly better (switching hysteresis on the residual;
        # under noise every residual carries the same noise floor, so a hysteresis between NEIGHBOURING pairs
        # would pin the estimate to the edge of the old pair)
        if best_i != i and fits[best_i][1] < (1.0 - self.hysteresis) * r:
            i, w = best_i, fits[best_i][0]
        return loads[i] + w * (loads[i + 1] - loads[i])


class GainSchedule:
    """Fixed gains (kd, kt) tabulated over (load, scan frequency), bilinear in load and log-frequency,
    clamped at the table's edges. RT path: ``lookup`` (pure Python)."""

    __slots__ = ("loads_g", "log_f", "kd", "kt")

    def __init__(self, loads_g: tuple[float, ...], freqs_hz: tuple[float, ...], kd: tuple[tuple[float, ...], ...],
                 kt: tuple[tuple[float, ...], ...]) -> None:
        if list(loads_g) != sorted(loads_g) or list(freqs_hz) != sorted(freqs_hz) or not freqs_hz:
            raise ValueError("schedule loads and frequencies must be increasing")
        for name, tab in (("kd", kd), ("kt", kt)):
            if len(tab) != len(loads_g) or any(len(r) != len(freqs_hz) for r in tab):
                raise ValueError(f"schedule {name} must be a {len(loads_g)} x {len(freqs_hz)} table")
            if any(not (math.isfinite(v) and v > 0) for r in tab for v in r):
                raise ValueError(f"schedule {name} entries must be finite and > 0")
        self.loads_g = tuple(float(x) for x in loads_g)
        self.log_f = tuple(math.log(f) for f in freqs_hz)
        self.kd = tuple(tuple(float(v) for v in r) for r in kd)
        self.kt = tuple(tuple(float(v) for v in r) for r in kt)

    @staticmethod
    def _bracket(grid: tuple[float, ...], x: float) -> tuple[int, int, float]:
        if x <= grid[0] or len(grid) == 1:
            return 0, 0, 0.0
        if x >= grid[-1]:
            return len(grid) - 1, len(grid) - 1, 0.0
        i = 0
        while grid[i + 1] < x:
            i += 1
        return i, i + 1, (x - grid[i]) / (grid[i + 1] - grid[i])

    def lookup(self, load_g: float, freq_hz: float) -> tuple[float, float]:
        i0, i1, wl = self._bracket(self.loads_g, load_g)
        j0, j1, wf = self._bracket(self.log_f, math.log(freq_hz))
        out = []
        for tab in (self.kd, self.kt):
            a = tab[i0][j0] + wf * (tab[i0][j1] - tab[i0][j0])
            b = tab[i1][j0] + wf * (tab[i1][j1] - tab[i1][j0])
            out.append(a + wl * (b - a))
        return out[0], out[1]


class Mmst(Mrairc):
    """MRAIRC with the MIT rule replaced by multiple models, switching and tuning: the load bank identifies the
    present plant, and kd, kt move (slew-limited, so bumplessly) to the oracle gains tabulated for that load and
    the present scan frequency, projected onto the stable set of the whole load envelope — so whatever the load
    does next, the frozen gains are stable. Same API as Mrairc (adapt run/freeze/reset, telemetry)."""

    name = "mrairc"
    __slots__ = ("bank", "schedule", "load_est_g", "scan_freq_hz", "_every", "_count", "_slew", "_kd_target",
                 "_kt_target", "_delay")

    def __init__(self, dd: DiscreteDesign, params: MraircParams, limits: Limits, bank: LoadBank,
                 schedule: GainSchedule, kd: float | None = None, kt: float | None = None,
                 decide_every: int = 50, gain_slew_s: float = 0.02, initial_load_g: float = 0.0,
                 scan_freq_hz: float = 10.0) -> None:
        self.bank = bank
        self.schedule = schedule
        self.load_est_g = float(initial_load_g)
        self.scan_freq_hz = float(scan_freq_hz)
        self._every = int(decide_every)
        self._count = 0
        self._slew = min(1.0, dd.ts_s / gain_slew_s) if gain_slew_s > 0 else 1.0
        self._delay = dd.delay_samples
        super().__init__(dd, params, limits, kd, kt)
        self._retarget()

    def _retarget(self) -> None:
        kd, kt = self.schedule.lookup(self.load_est_g, self.scan_freq_hz)
        self._kd_target, self._kt_target = self._project(kd, kt)

    def set_scan_freq(self, freq_hz: float) -> None:
        if not (math.isfinite(freq_hz) and freq_hz > 0):
            raise ValueError(f"scan frequency must be > 0, got {freq_hz!r}")
        self.scan_freq_hz = float(freq_hz)
        self._retarget()

    def reset(self, y_um: float, u_v: float, y_d_um: float | None = None) -> None:
        super().reset(y_um, u_v, y_d_um)
        self.bank.settle(u_v, y_um)

    def take_over(self, other: Irc) -> None:
        super().take_over(other)
        self.bank.settle(other.u)

    def reset_gains(self) -> None:
        super().reset_gains()
        self.load_est_g = 0.0
        self._retarget()

    # ---- RT path ----------------------------------------------------------------------------------------------
    def update(self, y_um: float, y_d_um: float) -> float:
        u_prev = self.u
        u = Irc.update(self, y_um, y_d_um)
        self.bank.step(y_um, u_prev if self._delay else u)
        if self.adapting:
            c = self._count + 1
            if c >= self._every:
                c = 0
                est = self.bank.estimate(self.load_est_g)
                if est is not None and est != self.load_est_g:
                    self.load_est_g = est
                    self._retarget()
            self._count = c
            dk = self._kd_target - self.kd
            dt = self._kt_target - self.kt
            if dk or dt:
                if -1e-3 < dk < 1e-3 and -1e-4 < dt < 1e-4:
                    self.kd, self.kt = self._kd_target, self._kt_target
                else:
                    # every step of the slew is projected too: the straight path between two stable gain
                    # points can leave the stable set (kd rising before kt has come down)
                    a = self._slew
                    self.kd, self.kt = self._project(self.kd + a * dk, self.kt + a * dt)
        return u


def modal_form(a11: float, a12: float, a21: float, a22: float, b1: float, b2: float) -> tuple[complex, complex]:
    """(lam, beta) with y[k] = Re z[k], z[k+1] = lam z[k] + beta u[k], equal to the 2-state ZOH model's
    output (complex-pole case). Offline helper."""
    import numpy as np  # noqa: PLC0415 (offline)

    A = np.array([[a11, a12], [a21, a22]])
    B = np.array([b1, b2])
    w, V = np.linalg.eig(A)
    k = int(np.argmax(w.imag))
    if abs(w[k].imag) < 1e-12:
        raise ValueError("modal_form needs complex poles (an underdamped model)")
    Vi = np.linalg.inv(V)
    r = V[0, k] * (Vi[k] @ B)
    return complex(w[k]), complex(2.0 * r)
