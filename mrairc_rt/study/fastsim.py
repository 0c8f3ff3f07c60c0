"""The fast path: fixed-gain IRC scenarios evaluated exactly as an LTI system (``control.lti``), batched over
gains and loads, instead of tick by tick. Offline code.

It answers exactly what ``sim.simulate`` answers for ``controller="irc"`` (the same raster, start at rest at
the offset, divergence rule, Eqs. 21-22 over the last two periods; MAX/RMS equal to rounding, the same k*),
and only where that run is linear and time-invariant. What is and is not LTI, precisely:

* LTI, evaluated here: fixed gains (kd, kt constant), the ZOH plant of any load, unmodelled extra modes in
  parallel (``hal.sil.extra_modes``, ``Scenario.second_mode_hz``: linear), compute delay 0 or 1, ideal
  converters while the drive stays inside the DAC range and the position inside the sensor range.
* Refused with ``NotLti`` (callers fall back to ``sim.simulate``):
  - an adaptive law (``controller`` other than ``irc``): the gains change every tick;
  - a live load step (``load_steps``): the plant changes at an instant (piecewise LTI, not LTI);
  - DAC/ADC quantisation: a nonlinear rounding;
  - Bouc-Wen hysteresis: nonlinear;
  - sensor noise: additive, so linear in itself, but the answer is one realisation of the emulator's seeded
    Python RNG stream, which this path does not reproduce;
  - saturation: the drive leaving 0-100 V or the position the sensor range (clamped, and the tracking
    integrator held). Known only once the response is computed: the run is then refused as well, never
    answered with the unclamped response.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from mrairc_rt.config import Config
from mrairc_rt.control import lti
from mrairc_rt.control.metrics import delay_compensated_batch, scan_window
from mrairc_rt.control.references import raster
from mrairc_rt.plant.models import zoh_second_order
from mrairc_rt.study.sim import Scenario

OK, DIVERGED, SATURATED, REJECTED = 0, 1, 2, 3


class NotLti(Exception):
    """The scenario (or this run of it) is not a linear time-invariant loop: use ``sim.simulate``."""


def nonlti_reason(cfg: Config, sc: Scenario) -> str | None:
    """Why ``sc`` cannot be evaluated as an LTI loop before it runs (None: it can; saturation is checked on
    the response)."""
    sil = cfg.hal.sil
    if sc.controller != "irc":
        return f"controller {sc.controller!r} adapts its gains (only fixed-gain irc is LTI)"
    if sc.load_steps:
        return "a live load step changes the plant during the run"
    if (sil.quantize if sc.quantize is None else sc.quantize):
        return "DAC/ADC quantisation is nonlinear"
    if (sil.noise_nm_rms if sc.noise_nm is None else sc.noise_nm) > 0:
        return "sensor noise: the run is one realisation of the emulator's random stream"
    if sil.hysteresis is not None:
        return "Bouc-Wen hysteresis is nonlinear"
    return None


def _modes(cfg: Config, sc: Scenario) -> tuple[tuple[float, float, float], ...]:
    """The extra modes of the run (sigma2, 2 xi wn, wn^2), as ``sim.simulate`` adds them to ``hal.sil``."""
    ms = [(m.freq_hz, m.xi, m.dc_gain) for m in cfg.hal.sil.extra_modes]
    if sc.second_mode_hz is not None:
        from hal.drivers.sil import ExtraModeSettings  # noqa: PLC0415

        e = ExtraModeSettings(freq_hz=sc.second_mode_hz)
        ms.append((e.freq_hz, e.xi, e.dc_gain))
    out = []
    for f, xi, g in ms:
        w = 2 * math.pi * f
        out.append((g * w * w, 2 * xi * w, w * w))
    return tuple(out)


@lru_cache(maxsize=64)
def _raster(ts_s: float, freq_hz: float, amplitude_um: float, offset_um: float, periods: int,
            hold_s: float) -> np.ndarray:
    y = raster(ts_s, freq_hz, amplitude_um, offset_um, periods, hold_s)
    y.flags.writeable = False
    return y


@lru_cache(maxsize=16)
def _built(cfg_json: str):
    from mrairc_rt.wiring import build  # noqa: PLC0415

    return build(Config.model_validate_json(cfg_json))


def built_for(cfg: Config):
    """``wiring.build(cfg)``, cached per process by the config's content (jobs build the same config often)."""
    return _built(cfg.model_dump_json())


@lru_cache(maxsize=4096)
def _zoh(sigma2: float, two_xi_wn: float, wn2: float, ts_s: float) -> tuple[float, ...]:
    return zoh_second_order(sigma2, two_xi_wn, wn2, ts_s)


class FixedGainEvaluator:
    """One scenario (raster, offset, extra modes) for any batch of (load, kd, kt): ``run`` returns per candidate
    its status (``OK``, ``DIVERGED`` as ``simulate`` would report it, ``SATURATED`` = not LTI), MAX, RMS, k*.
    The scenario's own load and gains are ignored; ``evaluate`` is the one-scenario form."""

    def __init__(self, cfg: Config, sc: Scenario, built=None, chunk: int = 64, require_lti: bool = True) -> None:
        self.why_not = nonlti_reason(cfg, sc)
        if self.why_not is not None and require_lti:
            raise NotLti(self.why_not)
        self.cfg, self.sc, self.chunk = cfg, sc, int(chunk)
        built = built or built_for(cfg)
        self.built = built
        self.d = built.design.d
        self.ts_s = cfg.ts_s
        self.delay = cfg.loop.compute_delay_samples
        spec = cfg.hal.chain.spec()
        self.u_range = (spec.u_min_v, spec.u_max_v)
        self.y_range = (spec.y_min_um, spec.y_max_um)
        self.y_d = _raster(self.ts_s, sc.freq_hz, sc.amplitude_um, sc.offset_um, sc.periods, sc.hold_s)
        self.window, self.k_max = scan_window(self.ts_s, sc.freq_hz)
        self.diverge_um = max(2.0, 5 * sc.amplitude_um)
        self.extra = _modes(cfg, sc)
        self.evaluations = 0
        self._plants: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def _plant(self, load_g: float) -> tuple[np.ndarray, np.ndarray]:
        """(M, 6) ZOH coefficients of the run's modes and the initial state (n,) at rest at the offset."""
        hit = self._plants.get(load_g)
        if hit is None:
            hit = self._plants[load_g] = self._make_plant(load_g)
        return hit

    def _make_plant(self, load_g: float) -> tuple[np.ndarray, np.ndarray]:
        model = self.cfg.stage.model_for(load_g)
        ts = self.ts_s
        main = _zoh(model.sigma2, 2 * model.xi * model.wn_rad_s, model.wn_rad_s ** 2, ts)
        zs = [main] + [_zoh(*m, ts) for m in self.extra]
        u0 = self.sc.offset_um / model.dc_gain  # as sim.simulate: the main mode's equilibrium drive
        lo, hi = self.u_range
        if not lo <= u0 <= hi:
            raise ValueError(f"initial_u_v={u0} outside the drive range")
        x = [model.dc_gain * u0, 0.0]  # PiezoStage.settle_at
        for a11, a12, a21, a22, b1, b2 in zs[1:]:
            det = (1 - a11) * (1 - a22) - a12 * a21
            x += [((1 - a22) * b1 + a12 * b2) * u0 / det, (a21 * b1 + (1 - a11) * b2) * u0 / det]
        y0 = sum(x[0::2])
        y0 = min(max(y0, self.y_range[0]), self.y_range[1])  # the first read, through the sensor chain
        return np.array(zs), np.array(x + [u0, -(y0 + self.d * u0)])

    def loops(self, loads_g, kd, kt) -> tuple[lti.LoopSS, np.ndarray]:
        """The closed loops of a batch (the linear part of the run: main mode + extra modes) and their initial
        states. Available for a non-LTI scenario too (``require_lti=False``): its poles are the linear part's."""
        loads_g, kd, kt = (a.ravel() for a in np.broadcast_arrays(np.asarray(loads_g, float),
                                                                  np.asarray(kd, float), np.asarray(kt, float)))
        plants = [self._plant(float(g)) for g in loads_g]
        zoh = np.stack([p[0] for p in plants])
        s0 = np.stack([p[1] for p in plants])
        return lti.closed_loop(zoh, self.d, kd, kt, self.ts_s, self.delay), s0

    def stable(self, loads_g, kd, kt, margin: float = 0.0) -> np.ndarray:
        """Every closed-loop pole inside |z| < 1 - margin (``discrete.is_stable`` for the same loops)."""
        loop, _ = self.loops(loads_g, kd, kt)
        return np.all(np.abs(lti.poles(loop)) < 1.0 - margin, axis=1)

    def response(self, loads_g, kd, kt) -> np.ndarray:
        """(B, 2, N) position y and drive u, unclamped (the LTI response)."""
        if self.why_not is not None:
            raise NotLti(self.why_not)
        loop, s0 = self.loops(loads_g, kd, kt)
        return lti.response(loop, s0, self.y_d)

    def run(self, loads_g, kd, kt, pole_margin: float | None = None) -> dict[str, np.ndarray]:
        """Evaluate every (load, kd, kt) (broadcast together). Arrays: ``status``, ``max_um``, ``rms_um``
        (inf unless OK), ``k_star`` (-1 unless OK), ``diverged_at_s`` (nan unless DIVERGED),
        ``saturated_at`` (sample index, -1 unless SATURATED). With ``pole_margin``, candidates with a pole
        outside |z| < 1 - pole_margin are not run (status REJECTED)."""
        loads_g, kd, kt = (a.ravel() for a in np.broadcast_arrays(np.asarray(loads_g, float),
                                                                  np.asarray(kd, float), np.asarray(kt, float)))
        nb = len(kd)
        out = {"status": np.zeros(nb, int), "max_um": np.full(nb, math.inf), "rms_um": np.full(nb, math.inf),
               "k_star": np.full(nb, -1), "diverged_at_s": np.full(nb, math.nan), "saturated_at": np.full(nb, -1)}
        yd = self.y_d
        n = len(yd)
        (ulo, uhi), (ylo, yhi) = self.u_range, self.y_range
        for c0 in range(0, nb, self.chunk):
            sl = slice(c0, min(nb, c0 + self.chunk))
            if self.why_not is not None:
                raise NotLti(self.why_not)
            loop, s0 = self.loops(loads_g[sl], kd[sl], kt[sl])
            rej = np.zeros(len(s0), bool)
            if pole_margin is not None:
                rej = ~np.all(np.abs(lti.poles(loop)) < 1.0 - pole_margin, axis=1)
            with np.errstate(over="ignore", invalid="ignore"):
                resp = lti.response(loop, s0, self.y_d, skip=rej)
                y, u = resp[:, 0], resp[:, 1]
                # sim.run stops at the first sample with |y - y_d| >= diverge_um (or not finite)
                ok_err = np.max(np.abs(y - yd), axis=1) < self.diverge_um  # NaN compares False
                in_range = ((y.min(axis=1) >= ylo) & (y.max(axis=1) <= yhi)
                            & (u.min(axis=1) >= ulo) & (u.max(axis=1) <= uhi))
            st = np.where(rej, REJECTED, OK)
            for i in np.nonzero(~(ok_err & in_range) & ~rej)[0]:
                with np.errstate(invalid="ignore"):
                    bad = ~(np.abs(y[i] - yd) < self.diverge_um)
                    last = int(bad.argmax()) if bad.any() else n - 1
                    # the clamps change the loop only if they act: on the position read at samples 0..last, on
                    # the drive computed at 0..last-1 (the drive of the last sample acts after the run)
                    ysat = np.nonzero(~((y[i, :last + 1] >= ylo) & (y[i, :last + 1] <= yhi)))[0]
                    usat = np.nonzero(~((u[i, :last] >= ulo) & (u[i, :last] <= uhi)))[0]
                if len(ysat) or len(usat):
                    st[i] = SATURATED
                    out["saturated_at"][c0 + i] = min(int(a[0]) for a in (ysat, usat) if len(a))
                elif bad.any():
                    st[i] = DIVERGED
                    out["diverged_at_s"][c0 + i] = last * self.ts_s
            out["status"][sl] = st
            good = np.nonzero(st == OK)[0]
            if len(good):
                m = delay_compensated_batch(yd, y[good], self.window, self.k_max)
                for key, val in (("max_um", m.max_um), ("rms_um", m.rms_um), ("k_star", m.k_star)):
                    out[key][c0 + good] = val
            self.evaluations += sl.stop - sl.start
        out["k_max"] = int(min(self.k_max, n - self.window))
        return out


def evaluate(cfg: Config, sc: Scenario, built=None) -> dict:
    """``sim.simulate(cfg, sc)``'s summary for a fixed-gain scenario, by the fast path. Raises ``NotLti`` when
    the scenario (or its run: saturation) is not LTI, and ValueError for gains outside the configured limits
    (as ``simulate`` does)."""
    from mrairc_rt.control.irc import Irc  # noqa: PLC0415

    ev = FixedGainEvaluator(cfg, sc, built)
    ctrl = Irc(ev.built.discrete, ev.built.limits, kd=sc.kd0, kt=sc.kt0)  # the same gain checks as simulate
    r = ev.run(sc.load_g, ctrl.kd, ctrl.kt)
    st = int(r["status"][0])
    if st == SATURATED:
        raise NotLti(f"the drive or the position saturates at sample {int(r['saturated_at'][0])}: "
                     "the clamped loop is not LTI")
    out: dict = {"stable": st == OK}
    if st == OK:
        k = int(r["k_star"][0])
        out.update({"max_um": float(r["max_um"][0]), "rms_um": float(r["rms_um"][0]), "k_star": k,
                    "k_max": r["k_max"], "k_star_at_bound": k == r["k_max"] and r["k_max"] > 0})
    else:
        out.update({"max_um": math.inf, "rms_um": math.inf, "k_star": None,
                    "diverged_at_s": float(r["diverged_at_s"][0])})
    out.update({"kd_final": ctrl.kd, "kt_final": ctrl.kt, "kd_min": ctrl.kd, "kd_max": ctrl.kd,
                "kt_min": ctrl.kt, "kt_max": ctrl.kt, "controller": sc.controller, "load_g": sc.load_g,
                "freq_hz": sc.freq_hz, "amplitude_um": sc.amplitude_um, "offset_um": sc.offset_um,
                "duration_s": len(ev.y_d) * cfg.ts_s, "fast_path": True})
    return out


def evaluate_or_simulate(cfg: Config, sc: Scenario, built=None) -> dict:
    """The fast path where the scenario is LTI, else the per-tick simulation (``fast_path`` says which)."""
    try:
        return evaluate(cfg, sc, built)
    except NotLti:
        from mrairc_rt.study.sim import simulate  # noqa: PLC0415

        s, _ = simulate(cfg, sc, built)
        s["fast_path"] = False
        return s
