"""Identification end to end, offline: sweeps through the configured HAL at one or several loads (the SIL sets
each load through its ``settable_load`` capability), or measured responses from files; the fits; the stage file
they give; the Bode figure. Offline driver code: what it runs per tick (``IdentSession.step``, the HAL's
``read``/``write``) is the RT path."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from hal.base import CAP_APPLIED_DRIVE, CAP_SETTABLE_LOAD
from mrairc_rt.config import Config
from mrairc_rt.ident.excitation import Excitation, LogSweep, Multisine
from mrairc_rt.ident.fit import ModalFit, SecondOrderFit, fit_modal, fit_second_order, mode_response
from mrairc_rt.ident.frf import Frf, estimate
from mrairc_rt.ident.session import IdentSession, Recording, run_session
from mrairc_rt.ident.settings import IdentConfig
from mrairc_rt.plant.models import SecondOrderModel, measure_peak, zoh_second_order
from mrairc_rt.plant.stagefile import FitInfo, LoadEntry, ModelSpec, ModeSpec, StageFile


@dataclass
class LoadResult:
    load_g: float
    frf: Frf
    fit: SecondOrderFit
    modal: ModalFit | None
    stage_time_s: float | None = None
    wall_s: float = 0.0
    notes: list = field(default_factory=list)
    truth: SecondOrderModel | None = None  # the emulated stage's main mode (SIL only), for the error report

    def as_dict(self) -> dict:
        m = self.fit.model
        fp, pdb = measure_peak(m)
        d = {"load_g": self.load_g, **self.fit.as_dict(), "peak_hz": fp, "peak_db": pdb,
             "source": self.frf.source, "n_avg": self.frf.n_avg, "valid_bins": self.frf.n_valid,
             "bins": int(len(self.frf.f_hz)), "stage_time_s": self.stage_time_s, "wall_s": self.wall_s,
             "notes": self.notes}
        if self.modal is not None:
            d["modal"] = self.modal.as_dict()
        if self.truth is not None:
            t = self.truth
            tf, tdb = measure_peak(t)
            d["truth"] = {"sigma2": t.sigma2, "xi": t.xi, "wn_rad_s": t.wn_rad_s, "dc_gain": t.dc_gain,
                          "peak_hz": tf, "peak_db": tdb}
            d["errors"] = {"peak_hz_pct": 100 * (fp / tf - 1), "peak_db": pdb - tdb,
                           "dc_gain_pct": 100 * (m.dc_gain / t.dc_gain - 1), "xi_pct": 100 * (m.xi / t.xi - 1),
                           "wn_pct": 100 * (m.wn_rad_s / t.wn_rad_s - 1)}
        return d


# ---- excitation planning -----------------------------------------------------------------------------------
def make_excitation(ic: IdentConfig, ts_s: float, amplitude_v: float | None = None) -> Excitation:
    e = ic.excitation
    a = e.amplitude_v if amplitude_v is None else amplitude_v
    hi = min(e.f_hi_hz, 0.5 / ts_s * 0.98)
    if e.kind == "sweep":
        return LogSweep(ts_s, e.f_lo_hz, hi, e.duration_s, a, fade_s=e.fade_s)
    periods = max(2, int(round(e.duration_s / e.period_s)))
    return Multisine(ts_s, e.f_lo_hz, hi, e.period_s, periods, a, lines=e.lines, lines_per_decade=e.lines_per_decade,
                     fade_s=e.fade_s, crest_iterations=e.crest_iterations)


def predicted_displacement_um(exc: Excitation, prior: SecondOrderModel, ts_s: float) -> float:
    """Peak |y - y0| of the prior model driven by the excitation (exact ZOH simulation), um."""
    from scipy.signal import lfilter  # noqa: PLC0415

    a11, a12, a21, a22, b1, b2 = zoh_second_order(prior.sigma2, 2 * prior.xi * prior.wn_rad_s, prior.wn_rad_s**2,
                                                  ts_s)
    # y[k] = C (zI - A)^-1 B u: numerator z b1 + (a12 b2 - a22 b1), denominator z^2 - (a11 + a22) z + det A
    num = [0.0, b1, a12 * b2 - a22 * b1]
    den = [1.0, -(a11 + a22), a11 * a22 - a12 * a21]
    return float(np.max(np.abs(lfilter(num, den, exc.signal()))))


def plan(cfg: Config, prior: SecondOrderModel, ic: IdentConfig | None = None) -> tuple[Excitation, float, dict]:
    """(excitation, u0_v, notes): the operating point and an amplitude bounded by the drive range and by the
    stroke on the prior model (with ``stroke_margin_um``)."""
    ic = ic or cfg.ident
    ch = cfg.hal.chain.spec()
    ts = cfg.ts_s
    if ic.u0_v is not None:
        u0 = ic.u0_v
    elif ic.offset_um is not None:
        u0 = ic.offset_um / prior.dc_gain
    else:
        u0 = 0.5 * (ch.u_min_v + ch.u_max_v)
    if not ch.u_min_v < u0 < ch.u_max_v:
        raise ValueError(f"operating point u0 = {u0:.3g} V outside the drive range ({ch.u_min_v:g}-{ch.u_max_v:g} V)")
    y0 = prior.dc_gain * u0
    lo, hi = ch.y_min_um + ic.stroke_margin_um, ch.y_max_um - ic.stroke_margin_um
    if not lo < y0 < hi:
        raise ValueError(f"operating point {y0:.3g} um (prior model) outside the stroke {lo:g}-{hi:g} um")
    notes = {"u0_v": u0, "y0_prior_um": y0, "amplitude_requested_v": ic.excitation.amplitude_v}
    a = min(ic.excitation.amplitude_v, 0.98 * min(u0 - ch.u_min_v, ch.u_max_v - u0))
    exc = make_excitation(ic, ts, a)
    peak = predicted_displacement_um(exc, prior, ts)
    room = min(y0 - lo, hi - y0)
    if peak > room:
        a *= room / peak
        exc = make_excitation(ic, ts, a)
        peak = predicted_displacement_um(exc, prior, ts)
    notes.update({"amplitude_v": a, "predicted_peak_um": peak, "stroke_guard_um": [lo, hi]})
    return exc, u0, notes


def low_gain_irc(cfg: Config, prior: SecondOrderModel, ic: IdentConfig | None = None):
    """The closed-loop identification's controller: IRC designed on the prior model, kd = irc_kd_fraction x Eq. 6,
    kt = irc_kt, no safe set (checked stable on the prior)."""
    from mrairc_rt.control.design import design_irc  # noqa: PLC0415
    from mrairc_rt.control.discrete import discretise, is_stable  # noqa: PLC0415
    from mrairc_rt.control.irc import Irc, Limits  # noqa: PLC0415

    ic = ic or cfg.ident
    des0 = design_irc(prior)
    kd = ic.irc_kd_fraction * des0.kd
    des = design_irc(prior, kt=ic.irc_kt, kd=kd)
    if not is_stable(prior, des.d, kd, ic.irc_kt, cfg.ts_s, cfg.loop.compute_delay_samples, 1e-4):
        raise ValueError(f"the low-gain IRC (kd {kd:.4g}, kt {ic.irc_kt:g}) is not stable on the prior model")
    dd = discretise(des, cfg.ts_s, cfg.loop.compute_delay_samples, "loop", None)
    ch = cfg.hal.chain.spec()
    lim = Limits(u_min_v=ch.u_min_v, u_max_v=ch.u_max_v, kd_min=kd * 0.5, kd_max=kd * 2, kt_min=ic.irc_kt * 0.5,
                 kt_max=ic.irc_kt * 2)
    return Irc(dd, lim)


# ---- sweeps through the HAL --------------------------------------------------------------------------------
def analyse(frf: Frf, ic: IdentConfig, load_g: float) -> tuple[SecondOrderFit, ModalFit | None]:
    f = ic.fit
    fit = fit_second_order(frf, band_hz=f.band_hz, residual=f.residual, rel_floor=f.rel_floor,
                           min_prominence_db=f.min_prominence_db, band_next_frac=f.band_next_frac,
                           band_max_ratio=f.band_max_ratio)
    modal = None
    if f.max_modes > 1:
        try:
            modal = fit_modal(frf, fit, max_modes=f.max_modes, modal_prominence_db=f.modal_prominence_db,
                              rel_floor=f.rel_floor)
        except (ValueError, np.linalg.LinAlgError):  # a modal model is optional
            modal = None
    return fit, modal


def prepare_session(cfg: Config, load_g: float, prior: SecondOrderModel | None = None
                    ) -> tuple[IdentSession, dict]:
    """The identification session for one load (configure time: builds the excitation, plans the operating point
    and the amplitude on ``prior`` (default: the configured stage at ``load_g``), the stroke guard and, in closed
    loop, the low-gain IRC). Drive it with ``session.start(y, u_now)`` then ``u = session.step(y)`` per tick until
    ``session.done``; ``finish`` turns it into a fit."""
    ic = cfg.ident
    prior = prior or cfg.stage.model_for(load_g)
    ch = cfg.hal.chain.spec()
    exc, u0, notes = plan(cfg, prior, ic)
    ctrl = low_gain_irc(cfg, prior, ic) if ic.closed_loop else None
    lo, hi = notes["stroke_guard_um"]
    s = IdentSession(exc, cfg.ts_s, u0, u_min_v=ch.u_min_v, u_max_v=ch.u_max_v, y_min_um=lo, y_max_um=hi,
                     ramp_s=ic.ramp_s, settle_s=ic.settle_s, tail_s=ic.tail_s, controller=ctrl,
                     y_set_um=prior.dc_gain * u0 if ctrl is not None else None)
    return s, notes


def session_spec(session: IdentSession, prior: SecondOrderModel, notes: dict) -> dict:
    """What rebuilds ``session`` cheaply in another process (``session_from_spec``): the excitation's spec (its
    table computed), the operating point, the guards and the phases' lengths, the prior (for the closed-loop
    IRC) and the planning notes. msgpack-able."""
    s = session
    return {"excitation": s.exc.spec(), "ts_s": s.ts_s, "u0_v": s.u0_v, "u_min_v": s.u_min_v, "u_max_v": s.u_max_v,
            "y_min_um": s.y_min_um, "y_max_um": s.y_max_um, "ramp_s": s.n_ramp * s.ts_s,
            "settle_s": s.n_settle * s.ts_s, "tail_s": s.n_tail * s.ts_s, "closed_loop": s.ctrl is not None,
            "y_set_um": s.y_set_um, "prior": {"sigma2": prior.sigma2, "xi": prior.xi, "wn_rad_s": prior.wn_rad_s},
            "notes": notes, "n_total": s.n_total}


def session_from_spec(cfg: Config, d: dict) -> IdentSession:
    """The session of ``session_spec`` (raises ValueError for a bad spec). Open loop this costs ~1 us per
    excitation sample (the multisine's table is copied); closed loop also designs the low-gain IRC."""
    from mrairc_rt.ident.excitation import excitation_from_spec  # noqa: PLC0415

    exc = excitation_from_spec(d["excitation"])
    if abs(float(d["ts_s"]) - cfg.ts_s) > 1e-15 or abs(exc.ts_s - cfg.ts_s) > 1e-15:
        raise ValueError("identification spec: its sample time is not the loop's")
    ctrl = None
    if d["closed_loop"]:
        pr = d["prior"]
        ctrl = low_gain_irc(cfg, SecondOrderModel(float(pr["sigma2"]), float(pr["xi"]), float(pr["wn_rad_s"])))
    return IdentSession(exc, cfg.ts_s, float(d["u0_v"]), u_min_v=float(d["u_min_v"]), u_max_v=float(d["u_max_v"]),
                        y_min_um=float(d["y_min_um"]), y_max_um=float(d["y_max_um"]), ramp_s=float(d["ramp_s"]),
                        settle_s=float(d["settle_s"]), tail_s=float(d["tail_s"]), controller=ctrl,
                        y_set_um=None if d["y_set_um"] is None else float(d["y_set_um"]))


def finish(cfg: Config, session: IdentSession, load_g: float, notes: dict | None = None, truth=None,
           wall_s: float = 0.0) -> LoadResult:
    """Offline: the recording of a finished session -> H1 estimate -> fits (raises if the session aborted)."""
    rec = session.recording(cfg.loop.compute_delay_samples, load_g=load_g)
    if rec.aborted:
        raise ValueError(f"identification at {load_g:g} g aborted ({rec.aborted}): the stage left the stroke guard "
                         f"{session.y_min_um:g}-{session.y_max_um:g} um; lower ident.excitation.amplitude_v")
    return finish_recording(cfg, rec, load_g, notes, truth, wall_s)


def finish_recording(cfg: Config, rec: Recording, load_g: float, notes: dict | None = None, truth=None,
                     wall_s: float = 0.0) -> LoadResult:
    """A session's recording -> H1 estimate -> fits (also the daemon's helper process, from the live command)."""
    ic = cfg.ident
    frf = estimate(rec, ic.coherence_min, ic.segment_s, ic.overlap)
    fit, modal = analyse(frf, ic, load_g)
    nl = [f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in (notes or {}).items()]
    if rec.clamped:
        nl.append(f"drive clamped {rec.clamped} times")
    return LoadResult(load_g, frf, fit, modal, rec.stage_time_s, wall_s, nl, truth=truth)


def identify_sweeps(cfg: Config, loads_g: list[float], hal=None, prior_for=None, truth_for=None,
                    progress=None) -> list[LoadResult]:
    """One identification session per load through the configured HAL (built here unless given). Loads other
    than the HAL's present one need its ``settable_load`` capability (the SIL and the emulated board have it)."""
    from mrairc_rt.wiring import build_hal  # noqa: PLC0415

    prior_for = prior_for or cfg.stage.model_for
    own = hal is None
    if own:
        hal = build_hal(cfg, load_g=loads_g[0])
        hal.configure()
        hal.activate()
    out = []
    try:
        settable = CAP_SETTABLE_LOAD in hal.capabilities
        if len(loads_g) > 1 and not settable:
            raise ValueError(f"driver {type(hal).__name__} cannot set the load: identify one load per run (the "
                             f"stage's actual load) and --append the results")
        u_now = hal.applied_drive_v() if CAP_APPLIED_DRIVE in hal.capabilities else cfg.hal.safe_u_v
        for load in loads_g:
            t0 = time.perf_counter()
            if settable:
                hal.set_load(load)
            s, notes = prepare_session(cfg, load, prior_for(load))
            run_session(hal, s, u_now)
            r = finish(cfg, s, load, notes, truth_for(load) if truth_for else None)
            r.wall_s = time.perf_counter() - t0
            out.append(r)
            if progress:
                progress(r)
    finally:
        if own:
            hal.deactivate()
            hal.close()
    return out


def identify_files(specs: list[tuple[float, str, dict]], ic: IdentConfig) -> list[LoadResult]:
    """Fits of measured responses: (load_g, path, importer options) each."""
    from mrairc_rt.ident.importers import load_frf  # noqa: PLC0415

    out = []
    for load, path, opts in specs:
        t0 = time.perf_counter()
        opts = dict(opts)
        ts = opts.pop("ts_s", None)
        delay = opts.pop("delay_samples", 0)
        frf = load_frf(path, **opts)
        if ts is not None:
            frf.ts_s, frf.delay_samples = ts, int(delay)
        fit, modal = analyse(frf, ic, load)
        out.append(LoadResult(load, frf, fit, modal, None, time.perf_counter() - t0,
                              [f"{frf.meta.get('dropped_points', 0)} non-finite points dropped"]))
    return out


# ---- the stage file --------------------------------------------------------------------------------------
def _r(x: float, n: int = 7) -> float:
    return float(f"{x:.{n}g}")


def load_entry(r: LoadResult) -> LoadEntry:
    f = r.fit
    fp, pdb = measure_peak(f.model)
    info = FitInfo(fit_percent=_r(f.fit_percent, 5), ci95={k: (_r(a), _r(b)) for k, (a, b) in f.ci95.items()},
                   band_hz=(_r(f.band_hz[0], 5), _r(f.band_hz[1], 5)), n_bins=f.n_bins,
                   residual_um_per_v=_r(f.residual, 5), peak_hz=_r(fp, 6), peak_db=_r(pdb, 5),
                   source=f"{r.frf.source}: {r.frf.meta.get('file', '')}".rstrip(": "),
                   stage_time_s=None if r.stage_time_s is None else _r(r.stage_time_s, 5))
    modes = ()
    if r.modal is not None:
        modes = tuple(ModeSpec(freq_hz=_r(a), xi=_r(b), dc_gain=_r(c)) for a, b, c in r.modal.modes if 0 < b < 1)
    m = f.model
    return LoadEntry(load_g=r.load_g, model=ModelSpec(sigma2=_r(m.sigma2, 9), xi=_r(m.xi, 9), wn_rad_s=_r(m.wn_rad_s, 9)),
                     fit=info, modes=modes)


def stage_file(results: list[LoadResult], name: str, ic: IdentConfig, description: str = "",
               nominal_load_g: float | None = None, base: StageFile | None = None, provenance: dict | None = None
               ) -> StageFile:
    """The stage file of ``results`` (merged into ``base`` when appending: a load measured again is replaced).
    The emulator's higher modes (``extra_modes``) are those fitted at the nominal load."""
    entries = {e.load_g: e for e in (base.loads if base is not None else ())}
    for r in results:
        entries[r.load_g] = load_entry(r)
    loads = sorted(entries)
    nominal = nominal_load_g if nominal_load_g is not None else (base.nominal_load_g if base is not None and
                                                                 base.nominal_load_g in entries else loads[0])
    extra = entries[nominal].modes
    prov = dict(base.provenance) if base is not None else {}
    prov.update(provenance or {})
    prov.setdefault("created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
    return StageFile(name=name, description=description or (base.description if base is not None else ""),
                     nominal_load_g=nominal, loads=tuple(entries[g] for g in loads), family=ic.family,
                     extra_modes=extra, provenance=prov)


# ---- figure --------------------------------------------------------------------------------------------------
def bode_figure(results: list[LoadResult], path: str | Path, title: str = "") -> Path:
    """Measured responses (dots; low-coherence bins grey) against the fitted second-order models (lines) and the
    modal fits (dashed), the paper's Figs. 2-3. Needs matplotlib (``pip install 'mrairc-rt[plots]'``)."""
    from mrairc_rt.study.plots import _matplotlib, _new_figure, _save  # noqa: PLC0415

    mpl = _matplotlib()
    fig, ax = _new_figure(mpl, 2, 1, sharex=True)
    am, ap = ax[0][0], ax[1][0]
    cmap = mpl[0].colormaps["viridis"]
    for i, r in enumerate(sorted(results, key=lambda r: r.load_g)):
        c = cmap(i / max(1, len(results) - 1) * 0.9)
        v, f = r.frf.valid, r.frf.f_hz
        ff = np.geomspace(max(f[v].min(), 1.0), f[v].max(), 800)
        g = r.fit.response(ff, with_residual=False)
        if r.frf.ts_s is not None:  # show the continuous model (the delay and hold removed from the measurement)
            g = mode_response(r.fit.model.sigma2, r.fit.model.xi, r.fit.model.wn_rad_s, ff)
            corr = np.exp(2j * np.pi * f * r.frf.ts_s * (0.5 + r.frf.delay_samples))
        else:
            corr = 1.0
        hm = r.frf.h * corr
        am.semilogx(f[~v], 20 * np.log10(np.abs(hm[~v])), ".", ms=1.5, color="0.8")
        am.semilogx(f[v], 20 * np.log10(np.abs(hm[v])), ".", ms=2, color=c, alpha=0.5)
        lo, hi = r.fit.band_hz
        am.semilogx(ff, 20 * np.log10(np.abs(g)), "-", color=c, lw=1.4,
                    label=f"{r.load_g:g} g: fit {r.fit.fit_percent:.1f} % over {lo:.0f}-{hi:.0f} Hz")
        ap.semilogx(f[v], np.degrees(np.unwrap(np.angle(hm[v]))), ".", ms=2, color=c, alpha=0.5)
        ap.semilogx(ff, np.degrees(np.unwrap(np.angle(g))), "-", color=c, lw=1.4)
        if r.modal is not None and r.modal.modes:
            gm = r.modal.response(ff) * (np.exp(2j * np.pi * ff * r.frf.ts_s * (0.5 + r.frf.delay_samples))
                                         if r.frf.ts_s is not None else 1.0)
            am.semilogx(ff, 20 * np.log10(np.abs(gm)), "--", color=c, lw=0.8)
    am.set_ylabel("magnitude (dB, um/V)")
    ap.set_ylabel("phase (deg)")
    ap.set_xlabel("frequency (Hz)")
    am.legend(fontsize=8, loc="lower left")
    am.set_title(title or "Measured (dots) and fitted (lines: Eq. 1; dashed: modal) frequency responses")
    for a in (am, ap):
        a.grid(True, which="both", alpha=0.3)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    return _save(fig, p)
