"""The tuner on a tiny scenario set with local processes: output loads as a config, an interrupted/finished run
resumes without recomputing, the scenario draw is deterministic for a seed, and the gain schedule's rows
minimise their objective (rms, max, balanced) over their cells, re-measured by plain simulation. (The same code path on a Dask
cluster: tests/integration/test_tune_dask.py.)"""

import json
from pathlib import Path

import pytest

from mrairc_rt.wiring import build
from mrairc_rt.config import load_config
from mrairc_rt.study.sim import Scenario, simulate
from mrairc_rt.study.oracle import OBJECTIVES
from mrairc_rt.study.tune import (State, compute_points, compute_rows, job_point_oracle, make_executor, scenario_set,
                                  schedule_cells, tune, write_schedule)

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


@pytest.fixture(scope="module")
def small_schedule(tmp_path_factory):
    cfg = load_config()
    base = cfg.model_dump(mode="json")
    ex, close = make_executor(None, 2)
    state = State(tmp_path_factory.mktemp("sched") / "s.jsonl")
    try:
        pts = compute_points(ex, state, base, (0.0, 200.0), (20.0,), True, point_search=(3, 5), polish_evals=5)
        rows = {obj: compute_rows(ex, state, base, (0.0, 200.0), (20.0,), pts, obj, True, row_search=(2, 5),
                                  smooth_passes=0) for obj in OBJECTIVES}
        rows["smoothed"] = compute_rows(ex, state, base, (0.0, 200.0), (20.0,), pts, "balanced", True,
                                        row_search=(2, 5), smooth_passes=2, smooth_evals=5)
    finally:
        close()
        state.close()
    return cfg, base, pts, rows


def _irc_sim(cfg, g, kd, kt):
    s = simulate(cfg, Scenario(controller="irc", load_g=g, freq_hz=20.0, kd0=kd, kt0=kt))[0]
    return s["rms_um"], s["max_um"]


def _score(obj, cfg, cell, kd, kt, pts, extra=()):
    """The row objective re-measured by plain (per-tick) simulation of IRC at these gains over the cell's loads,
    plus ``extra`` columns (load, kd, kt) run at their own gains (the interpolated gains half-way to a
    neighbour): the worst RMS ratio, the worst MAX ratio, or for balanced the worst RMS ratio + 100 x the worst
    relative excess of MAX over 0.88 x IRC's MAX + 1000 x the worst relative excesses over IRC's MAX and RMS."""
    cols = [(g, kd, kt) for g in cell] + list(extra)
    m = [_irc_sim(cfg, *c) for c in cols]
    r = max(a / pts[(20.0, g)]["rms_um"] for (g, _, _), (a, _) in zip(cols, m))
    if obj == "rms":
        return r
    if obj == "max":
        return max(b / pts[(20.0, g)]["max_um"] for (g, _, _), (_, b) in zip(cols, m))
    def over(i, key, scale=1.0):  # the worst relative excess of metric i over scale x IRC's
        return max(0.0, max(x[i] / (scale * pts[(20.0, g)][key]) for (g, _, _), x in zip(cols, m)) - 1.0)

    return r + 100.0 * over(1, "irc_max_um", 0.88) + 1000.0 * (over(1, "irc_max_um") + over(0, "irc_rms_um"))


def test_point_oracles_are_the_polished_optima_and_irc_is_measured(small_schedule):
    cfg, base, pts, _ = small_schedule
    for g in (0.0, 200.0):
        first = job_point_oracle(base, 20.0, g, 3, 5)
        p = pts[(20.0, g)]
        # the polish passes only ever improve on the first search
        assert p["rms_um"] <= first["rms_um"] + 1e-12 and p["max_um"] <= first["max_um"] + 1e-12
        # each oracle's value is what plain simulation measures at its gains
        assert _irc_sim(cfg, g, p["kd"], p["kt"])[0] == pytest.approx(p["rms_um"], rel=1e-9)
        assert _irc_sim(cfg, g, p["max_kd"], p["max_kt"])[1] == pytest.approx(p["max_um"], rel=1e-9)
        b = build(cfg).design
        assert (p["irc_rms_um"], p["irc_max_um"]) == pytest.approx(_irc_sim(cfg, g, b.kd, b.kt), rel=1e-9)


@pytest.mark.parametrize("obj", OBJECTIVES)
def test_schedule_rows_minimise_their_objective_over_their_cell(small_schedule, obj):
    cfg, _, pts, rows_by = small_schedule
    rows, sch = rows_by[obj]
    safe = build(cfg).limits.safe
    for i, cell in enumerate(schedule_cells((0.0, 200.0))):
        row = rows[i]
        assert row["loads_g"] == list(cell) and row["objective"] == obj
        kd, kt = sch["kd"][i][0], sch["kt"][i][0]
        assert safe.contains(kd, kt)
        # the reported worst RMS ratio and the objective, re-measured by plain simulation at the row's gains
        worst = max(_irc_sim(cfg, g, kd, kt)[0] / o for g, o in zip(cell, row["oracle_rms_um"]))
        assert sch["worst_ratio"][i][0] == pytest.approx(worst, rel=1e-9)
        got = _score(obj, cfg, cell, kd, kt, pts)
        assert row["cell_score"] == pytest.approx(got, rel=1e-9)
        # started from the best of its seeds (the polished optima of the cell's and the neighbouring loads), the
        # row search ends no worse than any of them
        assert len(row["seeds"]) == (3 if obj == "rms" else 6)
        for kd_s, kt_s in row["seeds"]:
            if safe.contains(kd_s, kt_s):
                assert got <= _score(obj, cfg, cell, kd_s, kt_s, pts) + 1e-12


def test_smoothing_passes_count_the_interpolated_gains_half_way_to_each_neighbour(small_schedule):
    cfg, _, pts, rows_by = small_schedule
    first, _ = rows_by["balanced"]
    rows, sch = rows_by["smoothed"]
    h = 100.0  # half-way between the rows 0 g and 200 g: the edge of both cells
    # red-black, odd rows first: row 1 against row 0's first-pass gains, then row 0 against row 1's final gains
    for i, nb_gains in ((1, (first[0]["kd"], first[0]["kt"])), (0, (rows[1]["kd"], rows[1]["kt"]))):
        row = rows[i]
        (link,) = row["links"]
        assert link["load_g"] == h and (link["kd_nb"], link["kt_nb"]) == nb_gains
        mid = (0.5 * (row["kd"] + link["kd_nb"]), 0.5 * (row["kt"] + link["kt_nb"]))
        assert (link["rms_um"], link["max_um"]) == pytest.approx(_irc_sim(cfg, h, *mid), rel=1e-9)

        def linked(kd, kt):
            m = (h, 0.5 * (kd + link["kd_nb"]), 0.5 * (kt + link["kt_nb"]))
            return _score("balanced", cfg, row["loads_g"], kd, kt, pts, extra=[m])

        # the row's score is the worst of its cell and the link, re-measured by plain simulation, and no worse
        # than the gains it started from (its previous gains among them)
        got = linked(row["kd"], row["kt"])
        assert row["score"] == pytest.approx(got, rel=1e-9)
        assert [first[i]["kd"], first[i]["kt"]] in row["seeds"]
        assert got <= linked(first[i]["kd"], first[i]["kt"]) + 1e-12
    # after the odd pass the schedule's own half-way gains are those the last pass optimised
    assert (sch["kd"][0][0], sch["kt"][0][0]) == (rows[0]["kd"], rows[0]["kt"])
    assert (sch["kd"][1][0], sch["kt"][1][0]) == (rows[1]["kd"], rows[1]["kt"])


def test_written_schedule_loads_as_a_config(small_schedule, tmp_path):
    _, _, _, rows_by = small_schedule
    _, sch = rows_by["balanced"]
    out = tmp_path / "schedule.yaml"
    write_schedule(out, sch, "balanced")
    m = load_config(out).controller.mmst.load_schedule()
    assert m.loads_g == (0.0, 200.0) and m.kd[1][0] == pytest.approx(sch["kd"][1][0], rel=1e-5)
    assert "balanced" in m.note


def test_cli_defaults_are_not_tracked_files_and_help_shows_them(capsys):
    import subprocess

    from mrairc_rt.cli import build_parser, main

    args = build_parser().parse_args(["tune"])
    repo = Path(__file__).resolve().parents[3]
    tracked = subprocess.run(["git", "-C", str(repo), "ls-files"], capture_output=True, text=True).stdout.split()
    assert args.out not in tracked and not args.out.startswith("configs")
    assert args.state is None  # default: beside --out
    assert args.objective == "balanced"
    with pytest.raises(SystemExit):
        main(["tune", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "default out/tuned.yaml" in text and "default OUT.state.jsonl" in text
    assert "default balanced" in text and "default reuse" in text and "(default 40)" in text


@pytest.mark.parametrize("good", ["tcp://127.0.0.1:8786", "127.0.0.1:8786", "tls://sched.lab:8786", "tcp://[::1]:8786"])
def test_scheduler_addresses_of_the_dask_form_pass(good):
    from mrairc_rt.study.tune import check_scheduler

    assert check_scheduler(good) == good


@pytest.mark.parametrize("bad", ["localhost-8786", "tcp://127.0.0.1", "tcp://127.0.0.1:0", "tcp://h:99999", "",
                                 "http://h:8786"])
def test_malformed_scheduler_addresses_are_usage_errors(bad):
    from mrairc_rt.study.tune import check_scheduler

    with pytest.raises(ValueError, match="--scheduler must be a Dask scheduler address"):
        check_scheduler(bad)
