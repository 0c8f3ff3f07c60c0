"""Closed-loop frequency responses of the implemented discrete loop, IRC vs MRAIRC per load, beside the stage's
open-loop responses, with the paper's reported values overlaid (Sec. II's resonance peaks, Eq. 18's printed
reference models). Offline code (not RT path); matplotlib is optional and imported only to draw.

The closed loops are those of ``mrairc_rt.control.discrete`` (the loop the controllers compute, exactly):

* damping loop y/y_track = ``damping_loop_z(plant_z(G_load), d, kd)``,
* tracking loop y/y_d = ``tracking_loop_z(damping loop, kt)``,

evaluated at z = exp(j 2 pi f Ts). IRC runs the designed fixed gains (Eqs. 3, 6, 17). MRAIRC's closed loop at a
load is the same loop with the gains the MMST law settles to there: the gain schedule's entry for that load at
the scan frequency (``wiring.build_schedule(cfg).lookup(load, freq)``), projected as the law projects it (box,
product bound, stable set of the whole envelope). That is the loop once the load estimate has converged to the
true load and the gains have slewed to their target; transients are not a frequency response.

    from mrairc_rt.study.bode import write_bode_closed_loop
    write_bode_closed_loop(cfg, "docs/figures/bode_closed_loop.png")
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mrairc_rt.config import Config
from mrairc_rt.control.discrete import Tf, damping_loop_z, plant_z, tracking_loop_z
from mrairc_rt.plant.models import SecondOrderModel, freq_response

LOADS_G = (0.0, 200.0, 400.0, 800.0, 1000.0)
#: what the paper reports that these plots can show (Sec. II, Figs. 2-3; Eq. 18)
PAPER_PEAKS = ((0.0, 205.0, 18.5), (1000.0, 98.4, -1.73))  # (load g, resonance Hz, peak dB)
PAPER_M_DAMP = ((1.286e9,), (1.0, 1648.0, 1.842e6, 1.286e9))  # Eq. 18, num/den in powers of s
PAPER_M_TRACK = ((3.847e11,), (1.0, 1648.0, 1.842e6, 1.286e9, 3.847e11))


@dataclass(frozen=True)
class ClosedLoop:
    """The implemented loop at one load with one controller's gains."""

    controller: str  # "irc" | "mrairc"
    load_g: float
    kd: float
    kt: float
    damping: Tf  # y / y_track
    tracking: Tf  # y / y_d
    ts_s: float


def response_z(tf: Tf, f_hz, ts_s: float) -> np.ndarray:
    """Complex b(z^-1)/a(z^-1) at z = exp(j 2 pi f Ts)."""
    zi = np.exp(-2j * np.pi * np.asarray(f_hz, float) * ts_s)  # z^-1
    num = np.polyval(np.asarray(tf.b)[::-1], zi)  # lowest delay first -> highest power of z^-1 first
    den = np.polyval(np.asarray(tf.a)[::-1], zi)
    return num / den


def response_s(num, den, f_hz) -> np.ndarray:
    """Complex num(s)/den(s) at s = j 2 pi f (coefficients: highest power first)."""
    s = 2j * np.pi * np.asarray(f_hz, float)
    return np.polyval(num, s) / np.polyval(den, s)


def mrairc_gains(cfg: Config, load_g: float, freq_hz: float = 10.0, built=None) -> tuple[float, float]:
    """(kd, kt) the MMST law settles to at ``load_g`` for a ``freq_hz`` scan: the schedule's entry, projected
    as the law projects its targets."""
    from mrairc_rt.control.irc import Irc  # noqa: PLC0415
    from mrairc_rt.wiring import build, build_schedule  # noqa: PLC0415

    b = built or build(cfg)
    kd, kt = build_schedule(cfg).lookup(float(load_g), float(freq_hz))
    return Irc(b.discrete, b.limits)._project(kd, kt)


def closed_loop(cfg: Config, controller: str, load_g: float, freq_hz: float = 10.0, built=None) -> ClosedLoop:
    """The implemented discrete loop on the stage at ``load_g`` with ``controller``'s (settled) gains."""
    from mrairc_rt.wiring import build  # noqa: PLC0415

    b = built or build(cfg)
    dd = b.discrete
    if controller == "irc":
        kd, kt = dd.kd0, dd.kt0
    elif controller == "mrairc":
        kd, kt = mrairc_gains(cfg, load_g, freq_hz, b)
    else:
        raise ValueError(f"controller must be irc or mrairc, got {controller!r}")
    p = plant_z(cfg.stage.model_for(load_g), dd.ts_s, dd.delay_samples)
    damp = damping_loop_z(p, dd.d, kd, dd.ts_s)
    return ClosedLoop(controller, float(load_g), float(kd), float(kt), damp, tracking_loop_z(damp, kt, dd.ts_s),
                      dd.ts_s)


def bandwidth_hz(f_hz: np.ndarray, h: np.ndarray, db: float = -3.0) -> float | None:
    """First frequency where |h| falls below ``db`` relative to its value at f_hz[0] (linear interpolation in
    log f); None if it never does on the grid."""
    mag = 20 * np.log10(np.abs(h))
    below = np.nonzero(mag - mag[0] < db)[0]
    if not len(below):
        return None
    i = int(below[0])
    if i == 0:
        return float(f_hz[0])
    x0, x1 = np.log(f_hz[i - 1]), np.log(f_hz[i])
    y0, y1 = mag[i - 1] - mag[0] - db, mag[i] - mag[0] - db
    return float(np.exp(x0 + (x1 - x0) * y0 / (y0 - y1)))


def summary(cfg: Config, loads_g=LOADS_G, freq_hz: float = 10.0, f_hz: np.ndarray | None = None) -> list[dict]:
    """Per load and controller: gains, the tracking loop's peak (dB, Hz) and -3 dB bandwidth, the damping loop's
    peak — the numbers the figure shows."""
    from mrairc_rt.wiring import build  # noqa: PLC0415

    f = np.geomspace(1.0, 2000.0, 4000) if f_hz is None else np.asarray(f_hz, float)
    b = build(cfg)
    rows = []
    for g in loads_g:
        for c in ("irc", "mrairc"):
            cl = closed_loop(cfg, c, g, freq_hz, b)
            ht, hd = response_z(cl.tracking, f, cl.ts_s), response_z(cl.damping, f, cl.ts_s)
            it, idd = int(np.argmax(np.abs(ht))), int(np.argmax(np.abs(hd)))
            rows.append({"load_g": g, "controller": c, "kd": cl.kd, "kt": cl.kt,
                         "tracking_peak_db": float(20 * np.log10(np.abs(ht[it]))), "tracking_peak_hz": float(f[it]),
                         "tracking_bw_hz": bandwidth_hz(f, ht),
                         "damping_peak_db": float(20 * np.log10(np.abs(hd[idd]))), "damping_peak_hz": float(f[idd])})
    return rows


def _matplotlib():
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
        from matplotlib.figure import Figure  # noqa: PLC0415
        import matplotlib  # noqa: PLC0415
    except ImportError as e:
        raise RuntimeError("matplotlib is not installed: pip install 'mrairc-rt[plots]'") from e
    return matplotlib, FigureCanvasAgg, Figure


def write_bode_closed_loop(cfg: Config, path, loads_g=LOADS_G, freq_hz: float = 10.0, dpi: int = 120) -> Path:
    """A 2 x 3 figure (magnitude over phase): the stage's open loop per load with the paper's reported peaks;
    the closed tracking loop y/y_d and the closed damping loop y/y_track, IRC (dashed) vs MRAIRC (solid) per load,
    with the paper's printed Eq. 18 reference models (its 0 g closed loops) overlaid. Returns ``path``."""
    from mrairc_rt.wiring import build  # noqa: PLC0415

    mpl, canvas_cls, figure_cls = _matplotlib()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    b = build(cfg)
    f = np.geomspace(1.0, 2000.0, 3000)
    fig = figure_cls(figsize=(15.0, 7.5), dpi=dpi)
    canvas_cls(fig)
    ax = fig.subplots(2, 3, sharex=True)
    cmap = mpl.colormaps["plasma"]
    colour = {g: cmap(i / max(len(loads_g) - 1, 1) * 0.85) for i, g in enumerate(loads_g)}

    def draw(col: int, h, c, ls, lw, label=None, zorder=2):
        ax[0, col].semilogx(f, 20 * np.log10(np.abs(h)), color=c, ls=ls, lw=lw, label=label, zorder=zorder)
        ax[1, col].semilogx(f, np.degrees(np.unwrap(np.angle(h))), color=c, ls=ls, lw=lw, zorder=zorder)

    for g in loads_g:
        model: SecondOrderModel = cfg.stage.model_for(g)
        draw(0, freq_response(model, f), colour[g], "-", 1.5, f"{g:g} g")
        for c, ls, lw in (("irc", "--", 1.2), ("mrairc", "-", 1.6)):
            cl = closed_loop(cfg, c, g, freq_hz, b)
            lab = f"{g:g} g {'IRC' if c == 'irc' else 'MRAIRC'}"
            draw(1, response_z(cl.tracking, f, cl.ts_s), colour[g], ls, lw, lab)
            draw(2, response_z(cl.damping, f, cl.ts_s), colour[g], ls, lw, lab)
    # the paper's reported values
    for g, fp, db in PAPER_PEAKS:
        ax[0, 0].plot([fp], [db], marker="*", ms=13, color=colour.get(g, "k"), mec="k", zorder=6,
                      label=f"paper: {g:g} g peak {fp:g} Hz, {db:g} dB")
    draw(1, response_s(*PAPER_M_TRACK, f), "k", ":", 2.0, "paper Eq. 18 $M_{track}$ (0 g, printed)", zorder=5)
    draw(2, response_s(*PAPER_M_DAMP, f), "k", ":", 2.0, "paper Eq. 18 $M_{damp}$ (0 g, printed)", zorder=5)
    kd0, kt0 = b.discrete.kd0, b.discrete.kt0
    titles = ("Open loop: stage G(s) per load\n(cf. paper Figs. 2-3; stars: its reported peaks)",
              f"Closed tracking loop $y/y_d$ (cf. paper Eq. 18)\nIRC dashed (kd {kd0:.0f}, kt {kt0:.0f}); "
              f"MRAIRC solid (MMST settled gains, {freq_hz:g} Hz scan)",
              "Closed damping loop $y/y_{track}$ (cf. paper Eq. 18)\nIRC dashed, MRAIRC solid; dotted: the paper's")
    for col, t in enumerate(titles):
        a = ax[0, col]
        a.set_title(t, fontsize=9.5)
        a.grid(True, which="both", alpha=0.3)
        a.set_ylabel("magnitude (dB, um/V)" if col == 0 else "magnitude (dB)")
        ax[1, col].grid(True, which="both", alpha=0.3)
        ax[1, col].set_xlabel("frequency (Hz)")
        ax[1, col].set_ylabel("phase (deg)")
        ax[1, col].set_xlim(f[0], f[-1])
    ax[0, 0].legend(fontsize=7.5, loc="lower left", ncol=2)
    for col in (1, 2):
        ax[0, col].set_ylim(-40, 10)
        ax[0, col].legend(fontsize=6.5, loc="lower left", ncol=2)
        ax[1, col].set_ylim(-400, 20)
    fig.suptitle("Closed-loop frequency responses of the implemented discrete loop (10 kHz, 1-sample compute delay): "
                 "IRC vs MRAIRC per load, beside the open loop", fontsize=11)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.95))
    fig.savefig(path, dpi=dpi)
    return path


__all__ = ["ClosedLoop", "closed_loop", "mrairc_gains", "response_z", "response_s", "summary", "write_bode_closed_loop"]
