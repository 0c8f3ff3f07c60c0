"""The default adaptive law: multiple models, switching and tuning (MMST, docs/method.md section 4).

A bank of output predictors, one per load of the identified family, estimates the load online; kd and kt slew
to a gain schedule (fixed gains per load and scan frequency, computed by ``mrairc-rt tune``) always inside
the gain set that is stable for every load of the envelope.
"""

from __future__ import annotations

import math
from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from mrairc_rt.control import kernels
from mrairc_rt.control.discrete import DiscreteDesign, Tf
from mrairc_rt.control.irc import Iir, Irc, Limits
from mrairc_rt.control.laws.base import AdaptiveIrc, MraircParams
from mrairc_rt.plant.family import MAX_LOAD_G
from mrairc_rt.plant.models import zoh_second_order


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ScheduleConfig(_Strict):
    """Gains (kd, kt) over (load, scan frequency): written by ``mrairc-rt tune``."""

    loads_g: tuple[float, ...]
    freqs_hz: tuple[float, ...]
    kd: tuple[tuple[float, ...], ...]
    kt: tuple[tuple[float, ...], ...]
    # information only: each row's worst RMS ratio to the oracle over its cell of loads
    worst_ratio: tuple[tuple[float, ...], ...] | None = None
    note: str = ""

    @model_validator(mode="after")
    def _shape(self) -> "ScheduleConfig":
        if list(self.loads_g) != sorted(set(self.loads_g)) or list(self.freqs_hz) != sorted(set(self.freqs_hz)):
            raise ValueError("loads_g and freqs_hz must be strictly increasing")
        if any(f <= 0 for f in self.freqs_hz) or any(g < 0 for g in self.loads_g):
            raise ValueError("freqs_hz must be > 0 and loads_g >= 0")
        for name in ("kd", "kt"):
            tab = getattr(self, name)
            if len(tab) != len(self.loads_g) or any(len(r) != len(self.freqs_hz) for r in tab):
                raise ValueError(f"{name} must be a len(loads_g) x len(freqs_hz) table")
            if any(not (v > 0 and math.isfinite(v)) for r in tab for v in r):
                raise ValueError(f"{name} entries must be finite and > 0")
        return self


class MmstConfig(_Strict):
    """``controller.mmst``: multiple models, switching and tuning (law: mmst); see ``Mmst`` and docs/method.md."""

    # dense where the dynamics change fastest with load (light loads), sparse where they hardly change; a model
    # at 1000 g, where the load rule has a kink (the damping is held above it): the estimate interpolates
    # responses linearly between neighbouring models, which is exact only if the family is smooth between them
    bank_loads_g: tuple[float, ...] = (0.0, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0, 400.0, 500.0, 600.0, 700.0,
                                       800.0, 900.0, 1000.0, 1100.0, 1300.0, 1500.0)
    # tau_s, gain_slew_s, hysteresis, prefilter_hz: chosen by `mrairc-rt tune` (seed 0, 55 scenarios;
    # configs/tuned.yaml)
    tau_s: float = Field(0.1, gt=0, le=10)
    decide_every: int = Field(50, ge=1, le=100000)
    gain_slew_s: float = Field(0.01, ge=0, le=10)
    hysteresis: float = Field(0.05, ge=0, lt=1)
    spread_floor_um2: float = Field(1e-8, ge=0)
    # band-pass (Butterworth, 2nd order each side) on u and y before the models are compared: keeps out DC-gain
    # mismatch (creep, hysteresis offsets, an extra mode's static gain) and unmodelled high modes. None = off
    prefilter_hz: tuple[float, float] | None = (10.0, 300.0)  # chosen by `mrairc-rt tune` against (5, 300)
    rel_spread: float = Field(0.05, ge=0, le=10)  # models are told apart only if J spreads by this fraction
    schedule: ScheduleConfig | None = None  # inline; else read from schedule_file
    schedule_file: str = "schedule.yaml"  # relative to the configs/ directory unless absolute

    @model_validator(mode="after")
    def _bank(self) -> "MmstConfig":
        if self.prefilter_hz is not None and not 0 < self.prefilter_hz[0] < self.prefilter_hz[1]:
            raise ValueError("prefilter_hz must be [low, high] with 0 < low < high")
        if len(self.bank_loads_g) < 2 or list(self.bank_loads_g) != sorted(set(self.bank_loads_g)):
            raise ValueError("bank_loads_g needs at least two strictly increasing loads")
        if any(not 0 <= g <= MAX_LOAD_G for g in self.bank_loads_g):
            raise ValueError(f"bank_loads_g must lie in [0, {MAX_LOAD_G:g}]")
        return self

    def load_schedule(self, config_dir: Path | None = None) -> ScheduleConfig:
        """The inline schedule, else the one in ``schedule_file`` (relative to ``config_dir``)."""
        if self.schedule is not None:
            return self.schedule
        p = Path(self.schedule_file)
        if not p.is_absolute():
            if config_dir is None:
                raise FileNotFoundError(f"gain schedule {p}: relative, and no configs directory given")
            p = Path(config_dir) / p
        if not p.exists():
            raise FileNotFoundError(f"gain schedule not found: {p} (write one with `mrairc-rt tune`; a relative "
                                    f"controller.mmst.schedule_file is looked up in the configs directory, "
                                    f"$MRAIRC_CONFIG_DIR if set)")
        data = yaml.safe_load(p.read_text()) or {}
        if isinstance(data, dict) and "controller" in data:  # a config overlay (as configs/schedule.yaml)
            data = data["controller"].get("mmst", {})
        if not isinstance(data, dict) or "schedule" not in data:
            raise ValueError(f"{p}: no schedule (expected controller.mmst.schedule)")
        return ScheduleConfig.model_validate(data["schedule"])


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
    the models apart (no excitation: a hold, a slow scan under noise). RT path: ``step`` (the scoring itself is
    a kernel specialised to the bank's size, ``control.kernels.bank``)."""

    __slots__ = ("loads_g", "lam", "beta", "alpha", "n", "spread_floor", "hysteresis", "_pu", "_py", "rel_spread",
                 "step", "_kget", "_kset")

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
        self.alpha = min(1.0, ts_s / tau_s)
        self.spread_floor = spread_floor_um2
        self.rel_spread = rel_spread
        self.hysteresis = hysteresis
        # the same band-pass on the drive and on the measurement (it commutes with every linear predictor), so
        # the models are compared only in the band where they differ: DC offsets and an unmodelled high mode are
        # kept out
        self._pu = Iir(prefilter) if prefilter is not None else None
        self._py = Iir(prefilter) if prefilter is not None else None
        kstep, self._kget, self._kset = kernels.bank(self.lam, self.beta, self.alpha)
        if self._pu is None:
            self.step = kstep
        else:
            py, pu = self._py.step, self._pu.step

            def step(y_um: float, u_applied_v: float) -> None:
                """RT path. The band-passed sample scored by the bank."""
                kstep(py(y_um), pu(u_applied_v))

            self.step = step
        # step(y_um, u_applied_v), RT path: score the predictions of this sample against y_um, then advance with
        # the drive applied over the next sample

    # the predictors' states and the error means (copies; for estimate, tests and plots)
    z = property(lambda self: self._kget()[0])
    J = property(lambda self: self._kget()[1])
    C = property(lambda self: self._kget()[2])

    def settle(self, u_v: float, y_um: float | None = None) -> None:
        """Predictors at rest for a constant drive; errors forgotten."""
        z = [b * u_v / (1.0 - lam) for lam, b in zip(self.lam, self.beta)]
        if self._pu is not None:
            # the band-pass removes DC: the predictors then work on deviations and start at rest at zero
            self._pu.reset_steady(u_v)
            self._py.reset_steady(z[0].real if y_um is None else y_um)
            z = [0j] * self.n
        self._kset(z, [0.0] * self.n, [0.0] * (self.n - 1))

    def pair_fit(self, i: int, J: list[float] | None = None, C: list[float] | None = None) -> tuple[float, float]:
        """(w, residual) of the least-squares fit of the output by models i and i + 1, w clamped to [0, 1]."""
        if J is None:
            _, J, C = self._kget()
        ja, jb, c = J[i], J[i + 1], C[i]
        dd = ja + jb - 2.0 * c  # mean square of e_a - e_b = y_hat_b - y_hat_a
        if not dd > 0.0:
            return 0.0, ja
        w = (ja - c) / dd
        w = 0.0 if w < 0.0 else 1.0 if w > 1.0 else w
        return w, ja - 2.0 * w * (ja - c) + w * w * dd

    def estimate(self, current_g: float) -> float | None:
        """RT path, every ``decide_every`` ticks (not every tick: it builds a short list of pair fits)."""
        _, J, C = self._kget()
        jmin = min(J)
        if max(J) - jmin < self.spread_floor + self.rel_spread * jmin:
            return None
        fits = [self.pair_fit(i, J, C) for i in range(self.n - 1)]  # (w, residual) per neighbouring pair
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
        """The scheduled (kd, kt) (called when the estimate changes, not every tick)."""
        i0, i1, wl = self._bracket(self.loads_g, load_g)
        j0, j1, wf = self._bracket(self.log_f, math.log(freq_hz))
        out = []
        for tab in (self.kd, self.kt):
            a = tab[i0][j0] + wf * (tab[i0][j1] - tab[i0][j0])
            b = tab[i1][j0] + wf * (tab[i1][j1] - tab[i1][j0])
            out.append(a + wl * (b - a))
        return out[0], out[1]


class Mmst(AdaptiveIrc):
    """MRAIRC with the MIT rule replaced by multiple models, switching and tuning: the load bank identifies the
    present plant, and kd, kt move (slew-limited, so bumplessly) to the oracle gains tabulated for that load and
    the present scan frequency, projected onto the stable set of the whole load envelope — so whatever the load
    does next, the frozen gains are stable. Same API as Mrairc (adapt run/freeze/reset, telemetry)."""

    law = "mmst"
    status_keys = ("load_est_g",)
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

    def status_fields(self) -> dict:
        return {"load_est_g": self.load_est_g}

    def on_scan(self, freq_hz: float) -> None:
        self.set_scan_freq(freq_hz)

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
        self.kd, self.kt = other.kd, other.kt  # then slew to the schedule
        self.bank.settle(other.u)

    def reset_gains(self) -> None:
        super().reset_gains()
        self.load_est_g = 0.0
        self._retarget()

    # ---- RT path ----------------------------------------------------------------------------------------------
    def update(self, y_um: float, y_d_um: float) -> float:
        """RT path. The IRC law; the bank scores the sample; every ``decide_every`` samples a new load estimate
        retargets the gains, which slew to the target (each step projected onto the stable set)."""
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


# ---- construction (configure time) ---------------------------------------------------------------------------------
def build_bank(settings: MmstConfig, family, ts_s: float) -> LoadBank:
    """The bank: one ZOH predictor per ``bank_loads_g`` of ``family`` (load -> SecondOrderModel)."""
    pr = []
    for load in settings.bank_loads_g:
        g = family(load)
        pr.append(modal_form(*zoh_second_order(g.sigma2, 2 * g.xi * g.wn_rad_s, g.wn_rad_s**2, ts_s)))
    pre = None
    if settings.prefilter_hz is not None:
        if not settings.prefilter_hz[1] < 0.5 / ts_s:
            raise ValueError(f"controller.mmst.prefilter_hz={settings.prefilter_hz} must be below Nyquist "
                             f"({0.5 / ts_s:g} Hz)")
        from scipy import signal  # noqa: PLC0415 (configure time)

        b, a = signal.butter(2, list(settings.prefilter_hz), btype="bandpass", fs=1.0 / ts_s)
        pre = Tf(tuple(float(x) for x in b), tuple(float(x) for x in a))
    return LoadBank(settings.bank_loads_g, tuple(pr), ts_s, settings.tau_s, settings.spread_floor_um2,
                    settings.hysteresis, pre, settings.rel_spread)


def build_schedule(settings: MmstConfig, config_dir: Path | None) -> GainSchedule:
    s = settings.load_schedule(config_dir)
    return GainSchedule(s.loads_g, s.freqs_hz, s.kd, s.kt)


def build(ctx, settings: MmstConfig, kd: float | None = None, kt: float | None = None) -> Mmst:
    """Law registry builder (``control.laws``)."""
    return Mmst(ctx.dd, ctx.params, ctx.limits, build_bank(settings, ctx.family, ctx.dd.ts_s),
                build_schedule(settings, ctx.config_dir), kd=kd, kt=kt, decide_every=settings.decide_every,
                gain_slew_s=settings.gain_slew_s)
