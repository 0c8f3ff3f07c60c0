"""The mismatch study (mrairc_rt/study/robustness.py): each row is the simulation of its case, built here
independently (a config with the SIL's perturbation), and the summary is computed from the rows."""

from __future__ import annotations

import pytest

from mrairc_rt.config import load_config
from mrairc_rt.study.robustness import markdown, robustness
from mrairc_rt.study.sim import Scenario, simulate


def test_rows_are_the_simulations_of_their_cases():
    cfg = load_config()
    cases = (("identified", {}), ("resonance +5 %", {"resonance_pct": 5.0}))
    res = robustness(cfg, [400.0], [10.0], cases=cases, workers=1)
    assert res["cases"] == 2 and [r["case"] for r in res["rows"]] == ["identified", "resonance +5 %"]
    row = res["rows"][1]
    pert = load_config(overrides={"hal": {"sil": {"resonance_pct": 5.0}}})
    irc, _ = simulate(pert, Scenario(controller="irc", load_g=400.0, freq_hz=10.0))
    mm, _ = simulate(pert, Scenario(controller="mrairc", load_g=400.0, freq_hz=10.0))
    assert row["irc_rms_um"] == pytest.approx(irc["rms_um"], rel=1e-12)
    assert row["mmst_rms_um"] == pytest.approx(mm["rms_um"], rel=1e-12)
    assert row["rms_ratio"] == pytest.approx(mm["rms_um"] / irc["rms_um"], rel=1e-12)
    assert res["all_stable"] and res["worst_rms_ratio"] == max(r["rms_ratio"] for r in res["rows"])
    assert markdown(res).count("\n") == 3
