"""The oracle's objectives and the Pareto front (mrairc_rt/study/oracle.py), checked against plain per-tick
simulation of IRC at the gains they return and against a brute-force dominance check."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mrairc_rt.cli import main
from mrairc_rt.config import load_config
from mrairc_rt.study.oracle import BALANCED_MARGIN, Refs, _unconstrained, front, oracle, pareto, score
from mrairc_rt.study.sim import Scenario, simulate
from mrairc_rt.wiring import build

CFG = load_config()
FREE = _unconstrained(CFG)  # the oracle's own search space: any gains the loop is stable with
SAFE = build(CFG).limits.safe
SC = Scenario(controller="irc", load_g=800.0, freq_hz=10.0)


def _sim(kd, kt, sc=SC):
    s, _ = simulate(FREE, Scenario(controller="irc", load_g=sc.load_g, freq_hz=sc.freq_hz, kd0=kd, kt0=kt))
    return s


def test_pareto_is_the_non_dominated_set():
    r = np.random.default_rng(0)
    pts = [{"max_um": float(a), "rms_um": float(b)} for a, b in r.uniform(0, 1, (200, 2))]
    pts.append({"max_um": math.inf, "rms_um": 0.0})
    got = pareto(pts)
    finite = [p for p in pts if math.isfinite(p["max_um"])]
    brute = [p for p in finite if not any(q["max_um"] <= p["max_um"] and q["rms_um"] <= p["rms_um"] and q is not p
                                          and (q["max_um"], q["rms_um"]) != (p["max_um"], p["rms_um"]) for q in finite)]
    assert sorted((p["max_um"], p["rms_um"]) for p in got) == sorted((p["max_um"], p["rms_um"]) for p in brute)
    assert [p["max_um"] for p in got] == sorted(p["max_um"] for p in got)


def test_score_definitions():
    rms, mx = np.array([[0.02, 0.03]]), np.array([[0.06, 0.05]])
    refs = Refs((0.01, 0.02), (0.03, 0.05), (0.05, 0.05), (0.08, 0.0455))
    assert refs.cap == pytest.approx((0.88 * 0.08, 0.88 * 0.0455))
    assert score("rms", rms, mx, refs)[0] == pytest.approx(2.0)
    assert score("max", rms, mx, refs)[0] == pytest.approx(2.0)
    # RMS ratio 2, MAX over the 12 % target by 0.05 / 0.04004 - 1, over IRC's own MAX by 0.05 / 0.0455 - 1
    want = 2.0 + 100.0 * (0.05 / (0.88 * 0.0455) - 1.0) + 1000.0 * (0.05 / 0.0455 - 1.0)
    assert score("balanced", rms, mx, refs)[0] == pytest.approx(want)
    assert score("balanced", rms, np.array([[0.06, 0.03]]), refs)[0] == pytest.approx(2.0)  # under both targets
    assert score("balanced", np.array([[0.02, 0.06]]), np.array([[0.06, 0.03]]), refs)[0] == pytest.approx(
        3.0 + 1000.0 * (0.06 / 0.05 - 1.0))  # RMS worse than IRC's
    assert score("rms", np.array([[math.inf, 0.01]]), mx, refs)[0] == math.inf
    with pytest.raises(ValueError, match="objective"):
        score("mean", rms, mx, refs)


@pytest.fixture(scope="module")
def optima():
    return {obj: oracle(CFG, SC, objective=obj, n_grid=6, max_evals=20) for obj in ("rms", "max", "balanced")}


def test_each_objective_reports_what_simulation_measures_at_its_gains(optima):
    for obj, o in optima.items():
        s = _sim(o["kd"], o["kt"])
        assert o["fast_path"] and o["tick_evaluations"] == 0
        assert o["rms_um"] == pytest.approx(s["rms_um"], rel=1e-9) and o["max_um"] == pytest.approx(s["max_um"], rel=1e-9)
        assert o["k_star"] == s["k_star"]
    assert optima["max"]["max_um"] <= optima["rms"]["max_um"]
    assert optima["rms"]["rms_um"] <= optima["max"]["rms_um"]


def test_balanced_is_no_worse_than_irc_and_holds_the_peak_below_it(optima):
    b = optima["balanced"]
    d = build(CFG).design
    irc = _sim(d.kd, d.kt)
    assert (b["irc_rms_um"], b["irc_max_um"]) == (pytest.approx(irc["rms_um"], rel=1e-9),
                                                  pytest.approx(irc["max_um"], rel=1e-9))
    assert b["max_target_um"] == pytest.approx((1 - BALANCED_MARGIN) * irc["max_um"])
    # at 10 Hz / 800 g the fixed gains can beat IRC in both indexes by far (docs/results.md): they do
    assert b["max_um"] <= b["max_target_um"] * (1 + 1e-9) and b["rms_um"] <= irc["rms_um"]
    assert b["rms_um"] >= optima["rms"]["rms_um"] - 1e-15
    if optima["rms"]["max_um"] <= b["max_target_um"]:  # the rms optimum already meets the target: the same RMS
        assert b["rms_um"] == pytest.approx(optima["rms"]["rms_um"], rel=1e-6)


def test_front_is_inside_the_all_load_stable_set_and_non_dominated():
    sc = Scenario(controller="irc", load_g=1000.0, freq_hz=10.0)  # a long front (docs/method.md)
    fr = front(CFG, sc, n_kd=10, n_kt=8, optima=False)
    pts = fr["front"]
    assert len(pts) >= 2 and fr["evaluated"] >= len(pts)
    for p in pts:
        assert SAFE.contains(p["kd"], p["kt"])
    for p, q in zip(pts, pts[1:]):
        assert q["max_um"] >= p["max_um"] and q["rms_um"] < p["rms_um"]
    for p in (pts[0], pts[-1]):  # spot checks by plain simulation
        s = _sim(p["kd"], p["kt"], sc)
        assert (p["max_um"], p["rms_um"]) == (pytest.approx(s["max_um"], rel=1e-9), pytest.approx(s["rms_um"], rel=1e-9))
    d = build(CFG).design
    assert fr["irc"]["rms_um"] == pytest.approx(_sim(d.kd, d.kt, sc)["rms_um"], rel=1e-9)


def test_oracle_cli_objective_and_front_json(capsys):
    assert main(["oracle", "--load-g", "400", "--freq-hz", "20", "--objective", "max", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["objective"] == "max" and d["fast_path"] is True and d["max_um"] <= d["rms_um"] * 10
    assert main(["oracle", "--load-g", "400", "--freq-hz", "20", "--front", "--json"]) == 0
    f = json.loads(capsys.readouterr().out)
    assert f["grid"] == [45, 40] and set(f["optima"]) == {"rms", "max", "balanced"}
    assert all(SAFE.contains(p["kd"], p["kt"]) for p in f["front"])


def test_a_noisy_scenario_is_searched_on_its_lti_part_and_measured_per_tick():
    sc = Scenario(controller="irc", load_g=400.0, freq_hz=20.0, noise_nm=2.0, seed=4)
    o = oracle(CFG, sc, n_grid=5, max_evals=10, tick_candidates=2, tick_evals=3)
    assert o["fast_path"] is False and o["tick_evaluations"] >= 2
    s, _ = simulate(FREE, Scenario(controller="irc", load_g=400.0, freq_hz=20.0, noise_nm=2.0, seed=4, kd0=o["kd"],
                                   kt0=o["kt"]))
    assert o["rms_um"] == s["rms_um"]  # the reported value is the real (noisy) scenario's, per tick
