"""The tuner on a tiny scenario set with local processes: output loads as a config, an interrupted/finished run
resumes without recomputing, and the scenario draw is deterministic for a seed. (The same code path on a Dask
cluster: tests/integration/test_tune_dask.py.)"""

import json
from pathlib import Path

import pytest

from mrairc_rt.build import build
from mrairc_rt.config import load_config
from mrairc_rt.tune import scenario_set, tune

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
