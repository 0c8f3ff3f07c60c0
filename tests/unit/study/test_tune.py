"""The tuner on a tiny scenario set with local processes: output loads as a config, an interrupted/finished run
resumes without recomputing, the scenario draw is deterministic for a seed, and the gain schedule's rows
minimise the worst ratio to the oracle over their cells. (The same code path on a Dask
cluster: tests/integration/test_tune_dask.py.)"""

import json
from pathlib import Path

import pytest

from mrairc_rt.wiring import build
from mrairc_rt.config import load_config
from mrairc_rt.study.sim import Scenario, simulate
from mrairc_rt.study.tune import (State, compute_schedule, job_point_oracle, make_executor, scenario_set, schedule_cells,
                            tune, write_schedule)

TINY = dict(n_random=1, seed=3, workers=2, quiet=True, oracle_grid=3, oracle_evals=3,
            candidates={"tau_s": (0.1, 0.4), "gain_slew_s": (0.02,), "hysteresis": (0.1,)},
            grid=((10.0, 1000.0),))


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    out = d / "tuned.yaml"
    res = tune(load_config(), out, **TINY)
    return out, res


def test_tuned_config_loads_and_builds(tuned):
    out, res = tuned
    cfg = load_config(out)
    assert cfg.controller.adaptation.law == "mmst"
    assert cfg.controller.mmst.tau_s == res["best"]["params"]["tau_s"]
    build(cfg)  # the daemon can load what the tuner wrote


def test_choice_is_the_minimum_worst_ratio(tuned):
    _, res = tuned
    stable = [t for t in res["table"] if t["stable_all"]]
    assert stable, "no candidate stable in every scenario"
    assert res["best"]["worst_ratio"] == min(t["worst_ratio"] for t in stable)
    assert res["scenarios"] == 2 and res["candidates"] == 2


def test_resume_recomputes_nothing_and_gives_the_same_result(tuned, tmp_path):
    out, res = tuned
    state = out.with_suffix(out.suffix + ".state.jsonl")
    lines = state.read_text().splitlines()
    assert lines, "no state recorded"
    # a torn last line (as an interrupt leaves it) is ignored on resume
    state.write_text("\n".join(lines) + '\n{"key": "torn", "resu')
    res2 = tune(load_config(), out, state_path=state, **TINY)
    new_lines = state.read_text().splitlines()
    assert len(new_lines) == len(lines) + 1  # only the torn line was added; no job ran again
    assert res2["best"] == res["best"]


def test_scenario_draw_is_deterministic_and_inside_the_envelope():
    a, b, c = scenario_set(20, 7), scenario_set(20, 7), scenario_set(20, 8)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert json.dumps(a, sort_keys=True) != json.dumps(c, sort_keys=True)
    for s in a[15:]:
        assert 0 <= s["load_g"] <= 1500 and 1 <= s["freq_hz"] <= 50 and 0.2 <= s["amplitude_um"] <= 10
        assert s["amplitude_um"] / 2 < s["offset_um"] < 72 - s["amplitude_um"] / 2  # inside the reachable stroke
        assert 0 <= s["noise_nm"] <= 3
    assert any("second_mode_hz" in s for s in a) and any("load_steps" in s for s in a)


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(ValueError, match="schedule_mode"):
        tune(load_config(), Path(tmp_path / "x.yaml"), schedule_mode="guess", **TINY)


def test_schedule_cells_reach_half_way_to_the_neighbouring_rows():
    assert schedule_cells((0.0, 25.0, 100.0)) == [(0.0, 12.5), (12.5, 25.0, 62.5), (62.5, 100.0)]
    assert schedule_cells((300.0,)) == [(300.0,)]


def test_schedule_rows_minimise_the_worst_ratio_over_their_cell(tmp_path):
    cfg = load_config()
    base = cfg.model_dump(mode="json")
    ex, close = make_executor(None, 2)
    state = State(tmp_path / "s.jsonl")
    try:
        rows, sch = compute_schedule(ex, state, base, (0.0, 200.0), (20.0,), True, point_search=(3, 5),
                                     row_search=(2, 5), polish_evals=5)
    finally:
        close()
        state.close()
    safe = build(cfg).limits.safe
    pts = {0.0: job_point_oracle(base, 20.0, 0.0, 3, 5), 200.0: job_point_oracle(base, 20.0, 200.0, 3, 5)}

    def rms(g, kd, kt):
        return simulate(cfg, Scenario(controller="irc", load_g=g, freq_hz=20.0, kd0=kd, kt0=kt))[0]["rms_um"]

    for i, cell in enumerate(schedule_cells((0.0, 200.0))):
        row = rows[i]
        assert row["loads_g"] == list(cell)
        kd, kt = sch["kd"][i][0], sch["kt"][i][0]
        assert safe.contains(kd, kt)
        # each load's oracle: the polish passes only ever improve on the first search
        for g, o in zip(cell, row["oracle_rms_um"]):
            if g in pts:
                assert o <= pts[g]["rms_um"] + 1e-12
        # the reported worst ratio, re-measured by plain simulation of IRC at the row's gains
        worst = max(rms(g, kd, kt) / o for g, o in zip(cell, row["oracle_rms_um"]))
        assert sch["worst_ratio"][i][0] == pytest.approx(worst, rel=1e-9)
        # started from the best of its seeds (the polished optima of the cell's and the neighbouring loads), the
        # row search ends no worse than any of them
        assert len(row["seeds"]) == 3
        for kd_s, kt_s in row["seeds"]:
            if safe.contains(kd_s, kt_s):
                assert worst <= max(rms(g, kd_s, kt_s) / o for g, o in zip(cell, row["oracle_rms_um"])) + 1e-12
    out = tmp_path / "schedule.yaml"
    write_schedule(out, sch)
    m = load_config(out).controller.mmst.load_schedule()
    assert m.loads_g == (0.0, 200.0) and m.kd[1][0] == pytest.approx(sch["kd"][1][0], rel=1e-5)
