"""The emulated stage apart from the controller's belief (mrairc_rt/wiring.py: make_plant, true_stage): the SIL
runs hal.sil.stage_file and/or perturbations while design, safe set and bank keep the configured stage."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from mrairc_rt.config import load_config
from mrairc_rt.wiring import build, build_hal, make_plant

TRUE = {"name": "true", "loads": [
    {"load_g": 0, "model": {"sigma2": 0.5 * 3141.6**2, "xi": 0.0125, "wn_rad_s": 3141.6}},
    {"load_g": 1000, "model": {"sigma2": 0.48 * 1570.8**2, "xi": 0.1, "wn_rad_s": 1570.8}}],
    "extra_modes": [{"freq_hz": 1400.0, "xi": 0.01, "dc_gain": 0.03}, {"freq_hz": 3100.0, "xi": 0.02,
                                                                      "dc_gain": -0.01}]}


def _cfg(tmp_path, **sil):
    p = tmp_path / "true.yaml"
    p.write_text(yaml.safe_dump(TRUE))
    return load_config(overrides={"hal": {"sil": {"stage_file": str(p), **sil}}})


def test_the_sil_runs_its_own_stage_file_and_the_controller_keeps_its_belief(tmp_path):
    cfg = _cfg(tmp_path)
    plant = make_plant(cfg, load_g=500.0)
    # the true family: 1/wn^2 linear between its anchors (mass law), ln xi linear
    wn = (0.5 / 3141.6**2 + 0.5 / 1570.8**2) ** -0.5
    assert plant.model.wn_rad_s == pytest.approx(wn, rel=1e-12)
    assert plant.model.xi == pytest.approx(math.sqrt(0.0125 * 0.1), rel=1e-12)
    # its higher modes are emulated: the static gain is the sum of every mode's
    plant.settle_at(10.0)
    assert plant.y_true_um == pytest.approx(10.0 * (0.49 + 0.03 - 0.01), rel=1e-9)
    # the controller still designs from the paper's stage
    assert build(cfg).design.kd == pytest.approx(1074.0, abs=0.1)
    assert cfg.stage.model_for(500.0) != plant.model


@pytest.mark.parametrize("res,damp,gain", [(5.0, 0.0, 0.0), (0.0, -30.0, 0.0), (0.0, 0.0, 10.0), (-5.0, 30.0, -10.0)])
def test_perturbations_of_the_configured_stage(res, damp, gain):
    cfg = load_config(overrides={"hal": {"sil": {"resonance_pct": res, "damping_pct": damp, "gain_pct": gain}}})
    for load in (0.0, 400.0, 1000.0):
        belief = cfg.stage.model_for(load)
        true = make_plant(cfg, load_g=load).model
        assert true.wn_rad_s == pytest.approx(belief.wn_rad_s * (1 + res / 100), rel=1e-12)
        assert true.xi == pytest.approx(belief.xi * (1 + damp / 100), rel=1e-12)
        assert true.dc_gain == pytest.approx(belief.dc_gain * (1 + gain / 100), rel=1e-12)


def test_the_perturbed_sil_resonates_at_the_perturbed_frequency():
    """Free oscillation of the emulated stage through the HAL: zero crossings of the ring-down after a drive
    step give the damped natural frequency wn sqrt(1 - xi^2) of the TRUE (perturbed) model."""
    cfg = load_config(overrides={"hal": {"sil": {"resonance_pct": 5.0, "initial_u_v": 10.0}}})
    hal = build_hal(cfg, load_g=0.0)
    hal.configure()
    hal.activate()
    ys = []
    for _ in range(4000):
        ys.append(hal.read())
        hal.write(20.0)
    hal.deactivate()
    hal.close()
    y = np.array(ys[10:]) - 20.0 * cfg.stage.model_for(0.0).dc_gain * 1.0
    s = np.signbit(y - y[-200:].mean())
    crossings = np.flatnonzero(s[1:] != s[:-1])
    period_s = 2 * np.mean(np.diff(crossings)) * cfg.ts_s
    m = cfg.stage.model_for(0.0)
    wd = 1.05 * m.wn_rad_s * math.sqrt(1 - m.xi**2)
    assert 1 / period_s == pytest.approx(wd / (2 * math.pi), rel=0.01)


def test_missing_true_stage_file_is_an_error_naming_it():
    cfg = load_config(overrides={"hal": {"sil": {"stage_file": "/nonexistent/true.yaml"}}})
    with pytest.raises(FileNotFoundError, match="true.yaml"):
        make_plant(cfg)
