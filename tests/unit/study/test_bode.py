"""Closed-loop Bode data (mrairc_rt.study.bode) checked against independent computations: the real controller and
SIL emulator driven by a sine (amplitude ratio and phase fitted from the time series), the continuous-time loop
of the paper's Eqs. 8-9 at low frequency, the schedule's table, and the integrator's unit DC gain."""

from __future__ import annotations

import numpy as np
import pytest

from mrairc_rt.config import load_config
from mrairc_rt.study import bode
from mrairc_rt.study.sim import Scenario, simulate
from mrairc_rt.wiring import build, build_schedule


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def built(cfg):
    return build(cfg)


def _measured_response(cfg, built, load_g, kd, kt, f_hz, amp_um=0.5, offset_um=10.0, seconds=0.5):
    """y/y_d at f_hz from the time domain: the same controller class and SIL stage the daemon runs, fixed gains,
    a sine reference; a least-squares fit of the last half of the run."""
    ts = cfg.ts_s
    k = np.arange(int(round(seconds / ts)))
    r = offset_um + amp_um * np.sin(2 * np.pi * f_hz * k * ts)
    sc = Scenario(controller="irc", load_g=load_g, freq_hz=f_hz, amplitude_um=2 * amp_um, offset_um=offset_um,
                  kd0=kd, kt0=kt, noise_nm=0.0, quantize=False)
    _, log = simulate(cfg, sc, built, y_d=r)
    assert log.stable
    tail = slice(len(k) // 2, None)
    t = k[tail] * ts
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(basis, log.y[tail], rcond=None)
    return (a + 1j * b) / amp_um  # y = Im{H e^{jwt}} * amp -> H = a + j b


@pytest.mark.parametrize("load_g", [0.0, 1000.0])
@pytest.mark.parametrize("controller", ["irc", "mrairc"])
@pytest.mark.parametrize("f_hz", [20.0, 80.0])
def test_tracking_loop_matches_the_time_domain_loop(cfg, built, load_g, controller, f_hz):
    cl = bode.closed_loop(cfg, controller, load_g, 10.0, built)
    h = bode.response_z(cl.tracking, [f_hz], cl.ts_s)[0]
    m = _measured_response(cfg, built, load_g, cl.kd, cl.kt, f_hz)
    assert abs(m) == pytest.approx(abs(h), rel=0.01)
    assert np.degrees(np.angle(m / h)) == pytest.approx(0.0, abs=1.0)


def test_mrairc_gains_are_the_schedule_entry_where_it_is_inside_the_limits(cfg, built):
    sched = build_schedule(cfg)
    inside = 0
    for g in bode.LOADS_G:
        kd_s, kt_s = sched.lookup(g, 10.0)
        kd, kt = bode.mrairc_gains(cfg, g, 10.0, built)
        lim = built.limits
        if lim.kd_min <= kd_s <= lim.kd_max and lim.kt_min <= kt_s <= lim.kt_max and kd_s * kt_s <= lim.kt_kd_max \
                and (lim.safe is None or lim.safe.contains(kd_s, kt_s)):
            assert (kd, kt) == pytest.approx((kd_s, kt_s), rel=1e-12)
            inside += 1
        cl = bode.closed_loop(cfg, "mrairc", g, 10.0, built)
        assert (cl.kd, cl.kt) == (kd, kt)
    assert inside >= 3  # the check above is not vacuous
    irc = bode.closed_loop(cfg, "irc", 1000.0, 10.0, built)
    assert (irc.kd, irc.kt) == (built.discrete.kd0, built.discrete.kt0)


def test_unit_dc_gain_and_stable_poles(cfg, built):
    for g in bode.LOADS_G:
        for c in ("irc", "mrairc"):
            cl = bode.closed_loop(cfg, c, g, 10.0, built)
            assert abs(bode.response_z(cl.tracking, [1e-6], cl.ts_s)[0]) == pytest.approx(1.0, abs=1e-9)
            assert np.all(np.abs(np.roots(cl.tracking.a)) < 1.0)


def test_discrete_loop_is_close_to_the_continuous_eqs_8_9_at_low_frequency(cfg, built):
    # the paper's closed loops (Eq. 13 / Eq. 9) built here from G(s), d, kd, kt, with numpy polynomials
    g0 = cfg.stage.model_for(0.0)
    d, kd, kt = built.discrete.d, built.discrete.kd0, built.discrete.kt0
    num_g, den_g = np.array(g0.num, float), np.array(g0.den, float)
    # T_damp = kd G / (s - kd (G + d)) = kd num / (s den - kd (num + d den))
    dd = np.polysub(np.polymul([1.0, 0.0], den_g), kd * np.polyadd(num_g, d * den_g))
    nd = kd * num_g
    # T_track = kt T_damp / (s + kt T_damp)
    nt, dt = kt * nd, np.polyadd(np.polymul([1.0, 0.0], dd), kt * nd)
    f = np.geomspace(1.0, 30.0, 50)
    cl = bode.closed_loop(cfg, "irc", 0.0, 10.0, built)
    hz, hs = bode.response_z(cl.tracking, f, cl.ts_s), bode.response_s(nt, dt, f)
    np.testing.assert_allclose(np.abs(hz), np.abs(hs), rtol=0.01)
    # and Eq. 18 as printed (kd = 1098 instead of Eq. 6's 1074) is within a few per cent there too
    np.testing.assert_allclose(np.abs(bode.response_s(*bode.PAPER_M_TRACK, f)), np.abs(hs), rtol=0.05)


def test_summary_and_bandwidth(cfg):
    f = np.geomspace(1, 1000, 2000)
    rows = bode.summary(cfg, loads_g=(0.0, 1000.0), f_hz=f)
    assert [(r["load_g"], r["controller"]) for r in rows] == [(0.0, "irc"), (0.0, "mrairc"), (1000.0, "irc"),
                                                              (1000.0, "mrairc")]
    # bandwidth of a first-order low-pass 1/(1 + s/wc) is wc
    h = 1.0 / (1.0 + 1j * f / 50.0)
    assert bode.bandwidth_hz(f, h) == pytest.approx(50.0, rel=0.01)


def test_figure_is_written(cfg, tmp_path):
    pytest.importorskip("matplotlib")
    from matplotlib.image import imread

    p = bode.write_bode_closed_loop(cfg, tmp_path / "sub" / "bode_closed_loop.png", loads_g=(0.0, 1000.0))
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = imread(p)
    assert img.shape[0] > 600 and img.shape[1] > 1200 and float(np.std(img[..., :3])) > 0.05
