"""Stability over the operating envelope (issue 4), on short scenarios: the default adaptive controller stays
stable, keeps kd, kt inside the gain set that is stable for every load 0-1500 g at every sample, and tracks no
worse than the fixed-gain IRC with a load, within a 10 % tie band (noise-level results at 20 Hz / 3 nm land
within a few % either way; the strict comparison over 40 random envelope scenarios is measured and reported in
docs/method.md, not asserted). Each scenario is 1-2 s of simulated time."""

import math

import numpy as np
import pytest

from mrairc_rt.wiring import build, build_hal
from mrairc_rt.config import load_config
from mrairc_rt.control.references import raster
from mrairc_rt.study.sim import Scenario, make_controller, run, simulate

CFG = load_config()
BUILT = build(CFG)
SAFE = BUILT.limits.safe

ENVELOPE = [
    dict(load_g=350.0), dict(load_g=750.0), dict(load_g=1250.0), dict(load_g=1500.0),
    dict(load_g=500.0, freq_hz=1.0, scan_s=5.0), dict(load_g=500.0, freq_hz=50.0),
    dict(load_g=1000.0, amplitude_um=0.2), dict(load_g=1000.0, amplitude_um=10.0, offset_um=30.0),
    dict(load_g=200.0, offset_um=6.0), dict(load_g=200.0, offset_um=60.0),
    dict(load_g=1000.0, noise_nm=3.0, quantize=True, seed=1),
    dict(load_g=300.0, noise_nm=3.0, quantize=True, seed=2, freq_hz=20.0),
    dict(load_g=1000.0, second_mode_hz=1200.0), dict(load_g=0.0, second_mode_hz=1200.0, noise_nm=3.0),
    dict(load_g=0.0, load_steps=((0.6, 1000.0), (1.1, 0.0)), scan_s=1.5),
]


def _inside_safe_set(kd: np.ndarray, kt: np.ndarray) -> bool:
    return all(SAFE.kd_min <= a <= SAFE.kd_max and b <= SAFE.kt_limit(a) * (1 + 1e-9) for a, b in zip(kd, kt))


def _id(kw: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in kw.items())


@pytest.mark.parametrize("kw", ENVELOPE, ids=_id)
def test_default_law_is_stable_bounded_and_no_worse_than_irc(kw):
    s, log = simulate(CFG, Scenario(controller="mrairc", **kw), BUILT)
    assert s["stable"], s
    assert np.all(np.isfinite(log.kd)) and np.all(np.isfinite(log.kt))
    assert _inside_safe_set(log.kd[::10], log.kt[::10])
    i, _ = simulate(CFG, Scenario(controller="irc", **kw), BUILT)
    assert i["stable"]
    if kw.get("load_g", 0) > 0 and "second_mode_hz" not in kw:
        # "no worse than the fixed-gain IRC with a load", within the 10 % tie band of the module docstring
        assert s["rms_um"] <= 1.10 * i["rms_um"], (s["rms_um"], i["rms_um"])


@pytest.mark.parametrize("controller", ["mrairc-mit"])
@pytest.mark.parametrize("kw", [dict(load_g=1000.0, second_mode_hz=1200.0), dict(load_g=1500.0, freq_hz=50.0),
                                dict(load_g=0.0, load_steps=((0.6, 1000.0), (1.1, 0.0)), scan_s=1.5)])
def test_mit_law_stays_stable_and_projected(controller, kw):
    s, log = simulate(CFG, Scenario(controller=controller, **kw), BUILT)
    assert s["stable"], s
    assert _inside_safe_set(log.kd[::10], log.kt[::10])


def test_load_estimate_follows_a_live_load_step():
    ts = CFG.ts_s
    sc = Scenario(controller="mrairc", load_g=0.0, scan_s=1.8)
    hal = build_hal(CFG, load_g=0.0)
    hal.configure()
    hal.activate()
    u0 = sc.offset_um / CFG.stage.model_for(0.0).dc_gain
    hal.plant.settle_at(u0)
    ctrl = make_controller(CFG, BUILT, sc)
    yd = raster(ts, 10.0, 2.0, sc.offset_um, 18, 0.2)
    ctrl.reset(hal.read(), u0, float(yd[0]))
    est = {}
    steps = {int(0.7 / ts): 1000.0, int(1.4 / ts): 0.0}
    probes = {int(0.65 / ts): "before", int(1.35 / ts): "at_1000", int(len(yd) - 1): "back"}
    for k, r in enumerate(yd.tolist()):
        if k in steps:
            hal.set_load(steps[k])
        u = ctrl.update(hal.read(), r)
        hal.write(u)
        if k in probes:
            est[probes[k]] = ctrl.load_est_g
    assert abs(est["before"] - 0.0) <= 100, est
    assert abs(est["at_1000"] - 1000.0) <= 150, est
    assert abs(est["back"] - 0.0) <= 100, est


def test_no_parameter_drift_on_a_long_scan():
    # 20 s here (a unit test); `mrairc-rt simulate --duration-s 60` runs the 60 s version (docs/method.md)
    s, log = simulate(CFG, Scenario(controller="mrairc", load_g=1000.0, noise_nm=3.0, seed=5, quantize=True,
                                    scan_s=20.0), BUILT)
    assert s["stable"]
    k0 = int(2.0 / CFG.ts_s)
    for g in (log.kd, log.kt):
        settled = g[k0]
        assert np.max(np.abs(g[k0:] / settled - 1.0)) <= 0.05
