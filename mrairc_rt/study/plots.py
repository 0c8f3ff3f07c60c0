"""PNG figures in the spirit of the paper's Figs. 2-3, 6, 7 and 9, from a ``reproduce()`` result.

Offline code (not RT path). matplotlib is an optional dependency (``pip install 'mrairc-rt[plots]'``) and is
imported lazily inside :func:`write_plots`; figures are drawn on the Agg canvas without touching pyplot's
global backend. Time series (Figs. 6 and 7) are obtained by re-running the same simulations as
``mrairc_rt.study.reproduce``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mrairc_rt.plant.models import freq_response, measure_peak
from mrairc_rt.wiring import build
from mrairc_rt.config import Config
from mrairc_rt.study.sim import Scenario, simulate
from mrairc_rt.study.bode import write_bode_closed_loop

FIGSIZE = (9.0, 6.0)
DPI = 120
FREQS_HZ = (5.0, 10.0, 20.0)
LOADS_G = (0.0, 200.0, 400.0, 800.0, 1000.0)
# one colour per controller, the same in every figure
COLORS = {"irc": "tab:blue", "mrairc": "tab:red", "mrairc-mit": "tab:orange", "mrairc-paper": "tab:green",
          "oracle": "black", "ref": "0.35"}
LABELS = {"irc": "IRC", "mrairc": "MRAIRC (default: MMST)", "mrairc-mit": "MRAIRC (MIT, normalised)",
          "mrairc-paper": "MRAIRC (paper, literal)",
          "oracle": "oracle (best fixed-gain IRC)"}


def _matplotlib():
    try:
        import matplotlib  # noqa: PLC0415
        import matplotlib.ticker  # noqa: PLC0415, F401

        from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
        from matplotlib.figure import Figure  # noqa: PLC0415
        from matplotlib.patches import Rectangle  # noqa: PLC0415
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise RuntimeError("matplotlib is not installed: pip install 'mrairc-rt[plots]'") from e
    return matplotlib, FigureCanvasAgg, Figure, Rectangle


def _new_figure(mpl, nrows=1, ncols=1, **kw):
    _, canvas_cls, figure_cls, _ = mpl
    fig = figure_cls(figsize=FIGSIZE, dpi=DPI)
    canvas_cls(fig)  # Agg canvas, independent of pyplot's backend
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _save(fig, path: Path, rect=(0.0, 0.0, 1.0, 1.0)) -> Path:
    fig.tight_layout(rect=rect)
    fig.savefig(path, dpi=DPI)
    return path


# ---- Figs. 2-3: Bode diagrams of the load presets -----------------------------------------------------------
def _plot_bode(mpl, cfg: Config, path: Path) -> Path:
    fig, ax = _new_figure(mpl, 2, 1, sharex=True)
    ax_m, ax_p = ax[0, 0], ax[1, 0]
    f = np.geomspace(1.0, 1000.0, 2000)
    loads = cfg.stage.preset_loads()
    cmap = mpl[0].colormaps["plasma"]
    top = -np.inf
    for i, load in enumerate(loads):
        model = cfg.stage.model_for(load)
        h = freq_response(model, f)
        c = cmap(i / max(len(loads) - 1, 1) * 0.85)
        top = max(top, float(np.max(20 * np.log10(np.abs(h)))))
        ax_m.semilogx(f, 20 * np.log10(np.abs(h)), color=c, lw=1.6, label=f"{load:g} g")
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(h))), color=c, lw=1.6, label=f"{load:g} g")
        if load in (0.0, 1000.0):
            fp, mdb = measure_peak(model)
            ax_m.plot([fp], [mdb], marker="v", ms=9, color=c, mec="k", zorder=5)
            ax_m.annotate(f"{load:g} g peak\n{fp:.1f} Hz, {mdb:.1f} dB", (fp, mdb), textcoords="offset points",
                          xytext=(14, -6) if load == 0.0 else (-40, -42), fontsize=9,
                          arrowprops=dict(arrowstyle="-", color="0.4", lw=0.8))
            ax_p.axvline(fp, color=c, ls=":", lw=1.0)
    ax_m.set_ylim(top=top + 8.0)
    ax_m.set_ylabel("magnitude (dB, um/V)")
    ax_m.set_title("Stage frequency response per load preset (cf. paper Figs. 2-3)")
    ax_m.legend(title="load", loc="lower left", fontsize=9, ncol=len(loads))
    ax_m.grid(True, which="both", alpha=0.3)
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_p.set_yticks([0, -45, -90, -135, -180])
    ax_p.set_xlim(f[0], f[-1])
    ax_p.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


# ---- Fig. 6: convergence of kd and kt ------------------------------------------------------------------------
def _fig6_config(cfg: Config) -> Config:
    """Exactly reproduce.py's Fig. 6 configuration: the safe set of the nominal plant alone."""
    lc = cfg.controller.limits
    return cfg.model_copy(update={"controller": cfg.controller.model_copy(update={"limits": lc.model_copy(
        update={"safe_set": lc.safe_set.model_copy(update={"loads_g": (0.0,)})})})})


def _plot_fig6(mpl, cfg: Config, res: dict, path: Path) -> Path:
    des = res["design"]
    kd_des, kt_des = float(des["kd"]), float(des["kt"])
    cfg6 = _fig6_config(cfg)
    built6 = build(cfg6)
    laws = ("mrairc-mit", "mrairc-paper")
    fig, ax = _new_figure(mpl, 2, len(laws), sharex=True)
    start_colors = {0.5: "tab:blue", 1.5: "tab:orange"}
    settle = {(r["controller"], float(r["start"])): r for r in res.get("fig6", [])}
    for j, law in enumerate(laws):
        span = [[np.inf, -np.inf], [np.inf, -np.inf]]
        for start in (0.5, 1.5):
            sc = Scenario(controller=law, load_g=0.0, freq_hz=10.0, hold_s=0.0, scan_s=1.0,
                          kd0=kd_des * start, kt0=kt_des * start)
            s, log = simulate(cfg6, sc, built6)
            t = log.t_s
            r = settle.get((law, start), {})
            for i, (series, key) in enumerate(((log.kd, "kd_settle_s"), (log.kt, "kt_settle_s"))):
                lab = f"start x{start:g}"
                if not s["stable"]:
                    lab += f" (diverged at {t[-1]:.3f} s)"
                elif r.get(key) is not None:
                    lab += f" (within 2 % after {r[key]:.2f} s)"
                ax[i, j].plot(t, series, color=start_colors[start], lw=1.6, label=lab)
                if not s["stable"] and len(t):
                    ax[i, j].plot([t[-1]], [series[-1]], "x", color="k", ms=10, mew=2)
                fin = series[np.isfinite(series)]
                if len(fin):
                    span[i] = [min(span[i][0], float(fin.min())), max(span[i][1], float(fin.max()))]
        for i, (name, target, unit) in enumerate((("k_d", kd_des, "V/(um s)"), ("k_t", kt_des, "1/s"))):
            a = ax[i, j]
            a.axhspan(target * 0.98, target * 1.02, color="0.6", alpha=0.3, lw=0, label="design ±2 %")
            a.axhline(target, color="k", ls="--", lw=1.0, label=f"design {target:.4g}")
            lo = max(min(0.3 * target, 0.95 * span[i][0]), 0.0)
            hi = min(max(1.7 * target, 1.05 * span[i][1]), 5.0 * target)  # a diverging run is cut at 5x
            a.set_ylim(lo, hi)
            a.set_ylabel(f"${name}$ ({unit})")
            a.grid(True, alpha=0.3)
            a.legend(fontsize=8, loc="upper right")
        ax[0, j].set_title(f"{LABELS[law]}: $k_d$(t)", fontsize=10)
        ax[1, j].set_title(f"{LABELS[law]}: $k_t$(t)", fontsize=10)
        ax[1, j].set_xlabel("time (s)")
        ax[1, j].set_xlim(0.0, 1.0)
    fig.suptitle("Gain convergence on the nominal (0 g) plant, 10 Hz raster (cf. paper Fig. 6)")
    return _save(fig, path)


# ---- Fig. 7: 10 Hz raster at 1000 g --------------------------------------------------------------------------
def _plot_fig7(mpl, cfg: Config, path: Path, load_g: float = 1000.0, freq_hz: float = 10.0) -> Path:
    rect_cls = mpl[3]
    built = build(cfg)
    runs = {}
    for c in ("irc", "mrairc"):
        s, log = simulate(cfg, Scenario(controller=c, load_g=load_g, freq_hz=freq_hz), built)
        runs[c] = (s, log)
    _, canvas_cls, figure_cls, _ = mpl
    fig = figure_cls(figsize=FIGSIZE, dpi=DPI)
    canvas_cls(fig)
    gs = fig.add_gridspec(2, 3)
    ax_all = fig.add_subplot(gs[0, :2])
    ax_zoom = fig.add_subplot(gs[0, 2])
    ax_err = fig.add_subplot(gs[1, :], sharex=ax_all)
    t = runs["irc"][1].t_s
    y_d = runs["irc"][1].y_d
    ax_all.plot(t, y_d, color=COLORS["ref"], lw=1.4, ls="--", label="$y_d$ (reference)")
    ax_zoom.plot(t, y_d, color=COLORS["ref"], lw=1.6, ls="--", label="$y_d$")
    ts = runs["irc"][1].ts_s
    e_abs = 0.0
    for c, (s, log) in runs.items():
        lab = f"{LABELS[c].split(' (')[0]}"
        ax_all.plot(log.t_s, log.y, color=COLORS[c], lw=1.0, label=f"$y$ {lab}")
        ax_zoom.plot(log.t_s, log.y, color=COLORS[c], lw=1.4, label=f"$y$ {lab}")
        # as the paper's Fig. 7(c) and Eq. 21: the pure delay k* (per controller) is removed from the error
        k = int(s.get("k_star") or 0)
        yd_shift = np.concatenate([np.full(k, log.y_d[0]), log.y_d[:len(log.y_d) - k]])
        e = yd_shift - log.y
        e_abs = max(e_abs, float(np.max(np.abs(e))))
        ax_err.plot(log.t_s, e, color=COLORS[c], lw=1.0,
                    label=f"{lab}: k* {k * ts * 1e3:.1f} ms, MAX {s['max_um']:.3f} / RMS {s['rms_um']:.3f} um")
    # zoom on the top corner of the last period (the paper's red box)
    sc = Scenario(freq_hz=freq_hz)
    t_corner = sc.hold_s + (sc.periods - 1 + 0.25) / freq_hz
    z0, z1 = t_corner - 0.1 / freq_hz, t_corner + 0.15 / freq_hz
    sel = (t >= z0) & (t <= z1)
    ys = np.concatenate([y_d[sel]] + [log.y[sel[:len(log.y)]] for _, log in runs.values()])
    y_lo, y_hi = float(ys.min()), float(ys.max())
    pad = 0.1 * (y_hi - y_lo)
    ax_zoom.set_xlim(z0, z1)
    ax_zoom.set_ylim(y_lo - pad, y_hi + pad)
    ax_all.add_patch(rect_cls((z0, y_lo - pad), z1 - z0, y_hi - y_lo + 2 * pad, fill=False,
                              ec="red", lw=1.5, zorder=5))
    # Eq. 22's window: the last two periods
    ax_err.axvspan(t[-1] - 2.0 / freq_hz, t[-1], color="0.85", lw=0, zorder=0, label="Eq. 22 window")
    for sp in ax_zoom.spines.values():
        sp.set_edgecolor("red")
    ax_all.set_title(f"(a) {freq_hz:g} Hz raster, {load_g:g} g load", fontsize=10)
    ax_all.set_ylabel("position (um)")
    ax_all.set_ylim(top=float(np.max(y_d)) + 0.35)
    ax_all.legend(fontsize=8, loc="upper left")
    ax_all.grid(True, alpha=0.3)
    ax_zoom.set_title("(b) zoom on the red box", fontsize=10)
    ax_zoom.set_xlabel("time (s)")
    ax_zoom.grid(True, alpha=0.3)
    ax_zoom.legend(fontsize=8, loc="lower center")
    ax_err.axhline(0.0, color="k", lw=0.6)
    ax_err.set_title("(c) tracking error $y_d(t - k^* T_s) - y(t)$ (pure delay $k^*$ removed, Eq. 21)",
                     fontsize=10)
    ax_err.set_ylabel("error (um)")
    ax_err.set_xlabel("time (s)")
    ax_err.set_xlim(t[0], t[-1])
    ax_err.grid(True, alpha=0.3)
    ax_err.set_ylim(-1.1 * e_abs, 1.5 * e_abs)
    ax_err.legend(fontsize=8, loc="upper center", ncol=3, framealpha=0.95)
    fig.suptitle(f"IRC vs MRAIRC, {freq_hz:g} Hz raster under {load_g:g} g (cf. paper Fig. 7)")
    return _save(fig, path)


# ---- Fig. 9: MAX / RMS over the grid -------------------------------------------------------------------------
def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def _plot_fig9(mpl, res: dict, path: Path) -> Path:
    cell = {(float(r["freq_hz"]), float(r["load_g"]), r["controller"]): r for r in res["grid"]}
    freqs = sorted({k[0] for k in cell}) or list(FREQS_HZ)
    loads = sorted({k[1] for k in cell}) or list(LOADS_G)
    oracle = {(float(o["freq_hz"]), float(o["load_g"])): o for o in (res.get("oracle") or [])}
    ctrls = [c for c in ("irc", "mrairc", "mrairc-mit", "mrairc-paper") if any(k[2] == c for k in cell)]
    series = ctrls + (["oracle"] if oracle else [])
    n = len(series)
    width = 0.8 / n
    gap = 1.0  # extra space between frequency groups
    xs, xt, groups = [], [], []
    x = 0.0
    for f in freqs:
        g0 = x
        for g in loads:
            xs.append((f, g, x))
            xt.append(f"{g:g}")
            x += 1.0
        groups.append((f, g0, x - 1.0))
        x += gap
    fig, ax = _new_figure(mpl, 2, 1, sharex=True)
    for row, (key, name) in enumerate((("max_um", "MAX"), ("rms_um", "RMS"))):
        a = ax[row, 0]
        finite_vals, diverged = [], []
        for si, c in enumerate(series):
            off = (si - (n - 1) / 2) * width
            px, py, dx = [], [], []
            for f, g, x0 in xs:
                r = oracle.get((f, g)) if c == "oracle" else cell.get((f, g, c))
                if r is None:
                    continue
                v = r.get(key)
                stable = r.get("stable", True)
                if _finite(v) and v > 0 and stable:
                    px.append(x0 + off)
                    py.append(float(v))
                    finite_vals.append(float(v))
                else:
                    dx.append(x0 + off)
            if c == "oracle":
                a.plot(px, py, "D", color=COLORS[c], ms=5, label=LABELS[c], zorder=4)
            else:
                a.bar(px, py, width=width, color=COLORS[c], label=LABELS[c], alpha=0.9 if c != "mrairc-paper"
                      else 0.55, edgecolor="k", lw=0.4)
            if dx:
                diverged.append((c, dx))
        a.set_yscale("log")
        lo = min(finite_vals) if finite_vals else 1e-3
        hi = max(finite_vals) if finite_vals else 1.0
        a.set_ylim(lo / 2.5, hi * 2.5)
        y_mark = lo / 1.6
        for c, dx in diverged:
            a.plot(dx, [y_mark] * len(dx), "x", color=COLORS[c], ms=7, mew=2,
                   label="literal law diverged" if c == "mrairc-paper" else f"{LABELS[c]} diverged")
        for f, g0, g1 in groups:
            a.text((g0 + g1) / 2, hi * 1.9, f"{f:g} Hz", ha="center", va="top", fontsize=10, fontweight="bold")
        for (_, g0, g1), (_, h0, _) in zip(groups[:-1], groups[1:]):
            a.axvline((g1 + h0) / 2, color="0.5", lw=0.8)
        a.set_ylabel(f"{name} error (um, log)")
        a.grid(True, axis="y", which="both", alpha=0.3)
        a.set_title(f"({'ab'[row]}) {name} tracking error, Eqs. 21-22", fontsize=10)
    entries: dict = {}
    for a in (ax[0, 0], ax[1, 0]):
        for h, lab in zip(*a.get_legend_handles_labels()):
            entries.setdefault(lab, h)
    order = [LABELS[c] for c in series]
    labels = [lab for lab in order if lab in entries] + [lab for lab in entries if lab not in order]
    fig.legend([entries[lab] for lab in labels], labels, loc="upper center", ncol=min(len(labels), 5),
               fontsize=8, bbox_to_anchor=(0.5, 0.95), frameon=False)
    ax[1, 0].set_xticks([x0 for _, _, x0 in xs])
    ax[1, 0].set_xticklabels(xt)
    ax[1, 0].set_xlabel("load (g), grouped by raster frequency")
    fig.suptitle("Raster tracking errors over frequency and load, simulation (cf. paper Fig. 9)")
    return _save(fig, path, rect=(0.0, 0.0, 1.0, 0.945))


# ---- per-cell MAX/RMS fronts of fixed gains ------------------------------------------------------------------
def _plot_fronts(mpl, res: dict, path: Path) -> Path:
    """Per grid cell, the Pareto front (MAX vs RMS) of fixed gains inside the all-load stable set, with the
    points of IRC, the default MRAIRC (balanced schedule), the rms and max schedules, the oracles, and at
    10 Hz / 1000 g the paper's reported MRAIRC point."""
    from mrairc_rt.study.reproduce import PAPER_POINT  # noqa: PLC0415

    _, canvas_cls, figure_cls, _ = mpl
    cell = {(float(r["freq_hz"]), float(r["load_g"]), r["controller"]): r for r in res["grid"]}
    ora = {(float(o["freq_hz"]), float(o["load_g"])): o for o in res["oracle"]}
    freqs = sorted({k[0] for k in ora})
    loads = sorted({k[1] for k in ora})
    fig = figure_cls(figsize=(15.0, 8.5), dpi=DPI)
    canvas_cls(fig)
    axes = fig.subplots(len(freqs), len(loads), squeeze=False)
    marks = [("irc", "IRC", "o", COLORS["irc"]), ("mrairc", "MRAIRC (balanced schedule, default)", "*", COLORS["mrairc"]),
             ("rms", "MRAIRC, rms schedule", "^", "tab:orange"), ("max", "MRAIRC, max schedule", "v", "tab:green"),
             ("rms-oracle", "rms-oracle (any stable gains)", "D", "black"),
             ("max-oracle", "max-oracle (any stable gains)", "s", "0.45")]
    for i, f in enumerate(freqs):
        for j, g in enumerate(loads):
            a = axes[i, j]
            o = ora[(f, g)]
            fr = sorted(o.get("front", []), key=lambda p: p["max_um"])
            if fr:
                a.step([p["max_um"] for p in fr], [p["rms_um"] for p in fr], where="post", color="0.3", lw=1.2,
                       label="fixed-gain front (all-load stable set)")
                a.plot([p["max_um"] for p in fr], [p["rms_um"] for p in fr], ".", color="0.3", ms=3)
            pts = {"irc": cell.get((f, g, "irc")), "mrairc": cell.get((f, g, "mrairc")),
                   "rms": o.get("schedules", {}).get("rms"), "max": o.get("schedules", {}).get("max"),
                   "rms-oracle": o, "max-oracle": o.get("max_oracle")}
            for key, lab, mk, col in marks:
                v = pts.get(key)
                if v and _finite(v.get("max_um")) and _finite(v.get("rms_um")) and v.get("stable", True):
                    a.plot([v["max_um"]], [v["rms_um"]], mk, color=col, ms=9 if mk == "*" else 6, mec="k", mew=0.5,
                           label=lab, zorder=5)
            if (f, g) == PAPER_POINT[:2]:
                a.plot([PAPER_POINT[2]], [PAPER_POINT[3]], "X", color="tab:purple", ms=9, mec="k", mew=0.5,
                       label="paper's MRAIRC (simulation, Fig. 7)", zorder=6)
            locator = mpl[0].ticker.MaxNLocator
            a.xaxis.set_major_locator(locator(4))
            a.yaxis.set_major_locator(locator(4))
            a.grid(True, alpha=0.25)
            a.tick_params(labelsize=7)
            a.set_title(f"{f:g} Hz / {g:g} g", fontsize=9)
            if i == len(freqs) - 1:
                a.set_xlabel("MAX (um)", fontsize=8)
            if j == 0:
                a.set_ylabel("RMS (um)", fontsize=8)
    entries: dict = {}
    for a in axes.ravel():
        for h, lab in zip(*a.get_legend_handles_labels()):
            entries.setdefault(lab, h)
    fig.suptitle("Peak (MAX) vs RMS error: the front of fixed gains inside the all-load stable set, per cell",
                 y=0.995, fontsize=11)
    fig.legend(list(entries.values()), list(entries), loc="upper center", ncol=4, fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, 0.965))
    return _save(fig, path, rect=(0.0, 0.0, 1.0, 0.9))


def write_plots(cfg: Config, res: dict, out_dir) -> list[Path]:
    """Write bode_presets.png, bode_closed_loop.png (IRC vs MRAIRC closed loops per load, ``study.bode``),
    fig6_convergence.png, fig7_raster_1000g.png and fig9_grid.png into
    ``out_dir`` (created if needed), and with the oracles of ``reproduce --oracle`` (their fronts)
    fig9_fronts.png; returns their paths. ``res`` is a ``reproduce()`` result."""
    mpl = _matplotlib()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        _plot_bode(mpl, cfg, out / "bode_presets.png"),
        write_bode_closed_loop(cfg, out / "bode_closed_loop.png"),
        _plot_fig6(mpl, cfg, res, out / "fig6_convergence.png"),
        _plot_fig7(mpl, cfg, out / "fig7_raster_1000g.png"),
        _plot_fig9(mpl, res, out / "fig9_grid.png"),
    ]
    if any(o.get("front") for o in res.get("oracle") or []):
        paths.append(_plot_fronts(mpl, res, out / "fig9_fronts.png"))
    return paths


__all__ = ["write_plots"]
