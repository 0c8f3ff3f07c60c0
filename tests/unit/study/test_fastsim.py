"""The fast path (mrairc_rt/study/fastsim.py) against the per-tick simulation (study/sim.py): the same MAX, RMS
and k* in random fixed-gain scenarios over the envelope, and a clear refusal of everything that is not LTI,
where the callers' fallback gives exactly the per-tick answer."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mrairc_rt.config import load_config
from mrairc_rt.control.discrete import is_stable
from mrairc_rt.study import fastsim
from mrairc_rt.study.oracle import _unconstrained
from mrairc_rt.study.sim import Scenario, simulate
from mrairc_rt.wiring import build

CFG = _unconstrained(load_config())  # any gains the loop is stable with, as the oracle searches
BUILT = build(CFG)
CFG0 = _unconstrained(load_config(overrides={"loop": {"compute_delay_samples": 0}}))
BUILT0 = build(CFG0)


def _draw(rng, cfg, built):
    """A fixed-gain scenario from the envelope, gains log-uniform over the oracle's box, kept if the discrete
    loop (discrete.is_stable, the transfer function) is stable on the scenario's plant."""
    while True:
        g = round(float(rng.uniform(0, 1500)), 1)
        f = float(np.exp(rng.uniform(0.0, np.log(50.0))))
        amp = float(np.exp(rng.uniform(np.log(0.2), np.log(10.0))))
        kd = float(np.exp(rng.uniform(np.log(300.0), np.log(15000.0))))
        kt = float(np.exp(rng.uniform(np.log(50.0), np.log(800.0))))
        if is_stable(cfg.stage.model_for(g), built.design.d, kd, kt, cfg.ts_s, cfg.loop.compute_delay_samples):
            break
    return Scenario(controller="irc", load_g=g, freq_hz=f, amplitude_um=amp,
                    offset_um=float(rng.uniform(amp / 2 + 1.0, 65.0 - amp / 2)), kd0=kd, kt0=kt,
                    second_mode_hz=float(rng.uniform(900, 1500)) if rng.random() < 0.2 else None)


def _saturates(cfg, log) -> bool:
    spec = cfg.hal.chain.spec()
    return bool(np.any(log.u <= spec.u_min_v) or np.any(log.u >= spec.u_max_v)
                or np.any(log.y <= spec.y_min_um) or np.any(log.y >= spec.y_max_um))


def test_fast_path_equals_the_per_tick_simulation_in_random_scenarios():
    rng = np.random.default_rng(20260)
    agreed, refused = 0, 0
    while agreed < 110:
        cfg, built = (CFG0, BUILT0) if agreed % 10 == 9 else (CFG, BUILT)  # one in ten without compute delay
        sc = _draw(rng, cfg, built)
        s, log = simulate(cfg, sc, built)
        try:
            e = fastsim.evaluate(cfg, sc, built)
        except fastsim.NotLti as err:
            assert "saturates" in str(err)
            assert _saturates(cfg, log), (sc, err)  # refused only where the per-tick run really clamps
            refused += 1
            continue
        assert e["stable"] == s["stable"], sc
        if s["stable"]:
            assert e["k_star"] == s["k_star"], sc
            assert abs(e["max_um"] - s["max_um"]) <= 1e-9, sc
            assert abs(e["rms_um"] - s["rms_um"]) <= 1e-9, sc
            assert e["k_max"] == s["k_max"] and e["k_star_at_bound"] == s["k_star_at_bound"]
        else:
            assert e["diverged_at_s"] == pytest.approx(s["diverged_at_s"])
        agreed += 1
    assert refused <= 10  # the draw is mostly LTI: the test exercises the fast path, not the refusal


def test_a_run_that_diverges_is_reported_as_the_simulation_reports_it():
    # kt far above the stable set at 0 g: the loop oscillates out of the +-10 um band before the drive clamps
    for kt in (1500.0, 3000.0, 6000.0):
        sc = Scenario(controller="irc", load_g=0.0, freq_hz=10.0, kd0=1074.0, kt0=kt)
        s, log = simulate(CFG, sc, BUILT)
        assert not s["stable"]
        try:
            e = fastsim.evaluate(CFG, sc, BUILT)
        except fastsim.NotLti:
            assert _saturates(CFG, log)
            continue
        assert not e["stable"] and e["diverged_at_s"] == pytest.approx(s["diverged_at_s"])
        assert e["max_um"] == math.inf and e["k_star"] is None
        return
    pytest.fail("no diverging case without saturation found")


@pytest.mark.parametrize("change,reason", [
    (dict(controller="mrairc"), "adapts its gains"),
    (dict(controller="mrairc-mit"), "adapts its gains"),
    (dict(noise_nm=1.0, seed=3), "noise"),
    (dict(quantize=True), "quantisation"),
    (dict(load_steps=((0.5, 800.0),)), "load step"),
])
def test_non_lti_scenarios_are_refused_and_fall_back_to_the_simulation(change, reason):
    sc = dataclasses.replace(Scenario(controller="irc", load_g=400.0, freq_hz=20.0, kd0=900.0, kt0=200.0), **change)
    with pytest.raises(fastsim.NotLti, match=reason):
        fastsim.evaluate(CFG, sc, BUILT)
    with pytest.raises(fastsim.NotLti, match=reason):
        fastsim.FixedGainEvaluator(CFG, sc, BUILT)
    got = fastsim.evaluate_or_simulate(CFG, sc, BUILT)
    want, _ = simulate(CFG, sc, BUILT)
    assert got["fast_path"] is False
    assert (got["rms_um"], got["max_um"]) == (want["rms_um"], want["max_um"])


def test_hysteresis_in_the_config_is_refused():
    cfg = _unconstrained(load_config(overrides={"hal": {"sil": {"hysteresis": {"alpha": 0.2}}}}))
    with pytest.raises(fastsim.NotLti, match="hysteresis"):
        fastsim.evaluate(cfg, Scenario(controller="irc", load_g=0.0), BUILT)


def test_saturation_is_found_on_the_response_and_refused():
    # a 10 um raster around 67 um needs more than the 100 V the drive has at this DC gain (0.716 um/V)
    sc = Scenario(controller="irc", load_g=200.0, freq_hz=5.0, amplitude_um=10.0, offset_um=67.0)
    s, log = simulate(CFG, sc, BUILT)
    assert _saturates(CFG, log)
    with pytest.raises(fastsim.NotLti, match="saturates"):
        fastsim.evaluate(CFG, sc, BUILT)
    got = fastsim.evaluate_or_simulate(CFG, sc, BUILT)
    assert got["fast_path"] is False and got["rms_um"] == s["rms_um"]


def test_batch_run_equals_one_by_one_and_marks_rejected_poles():
    ev = fastsim.FixedGainEvaluator(CFG, Scenario(controller="irc", freq_hz=10.0), BUILT)
    loads = np.array([0.0, 400.0, 1000.0, 1000.0])
    kd = np.array([1074.0, 900.0, 4500.0, 1074.0])
    kt = np.array([258.0, 190.0, 180.0, 5000.0])
    r = ev.run(loads, kd, kt, pole_margin=1e-4)
    assert list(r["status"]) == [fastsim.OK] * 3 + [fastsim.REJECTED]
    for i in range(3):
        s, _ = simulate(CFG, Scenario(controller="irc", load_g=loads[i], freq_hz=10.0, kd0=kd[i], kt0=kt[i]), BUILT)
        assert abs(r["rms_um"][i] - s["rms_um"]) <= 1e-9 and r["k_star"][i] == s["k_star"]
