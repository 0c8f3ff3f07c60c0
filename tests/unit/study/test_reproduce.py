"""End-to-end: the paper's qualitative result holds in the project's own simulation (runs the real
reproduction, ~3 s). Expected values are the paper's published figures and the issue's targets, never numbers
this code produced."""

import math

import pytest

from mrairc_rt.config import load_config
from mrairc_rt.study.reproduce import PAPER_SIM_10HZ_1000G, reproduce


@pytest.fixture(scope="module")
def res():
    return reproduce(load_config(), quiet=True)


def _cell(res, f, g, c):
    return next(r for r in res["grid"] if r["freq_hz"] == f and r["load_g"] == g and r["controller"] == c)


def test_irc_10hz_1000g_matches_paper_simulation_within_20pct(res):
    irc = _cell(res, 10.0, 1000.0, "irc")
    for k in ("max_um", "rms_um"):
        assert irc[k] == pytest.approx(PAPER_SIM_10HZ_1000G["irc"][k], rel=0.2)


def test_mrairc_10hz_1000g_rms_at_least_as_good_as_paper(res):
    assert _cell(res, 10.0, 1000.0, "mrairc")["rms_um"] <= 0.015


def test_default_mrairc_never_diverges_and_gains_stay_bounded(res):
    for r in res["grid"]:
        if r["controller"] in ("mrairc", "mrairc-mit"):
            assert r["stable"], r
            assert all(math.isfinite(r[k]) for k in ("kd_min", "kd_max", "kt_min", "kt_max"))
            assert 100 <= r["kd_min"] and r["kd_max"] <= 20000 and 10 <= r["kt_min"] and r["kt_max"] <= 2000


def test_mrairc_beats_irc_in_every_loaded_cell(res):
    # the paper's claim (Fig. 9), for the default law
    for f in (5.0, 10.0, 20.0):
        for g in (200.0, 400.0, 800.0, 1000.0):
            assert _cell(res, f, g, "mrairc")["rms_um"] < _cell(res, f, g, "irc")["rms_um"], (f, g)


def test_mit_law_beats_irc_on_the_heavy_loads(res):
    # the MIT-rule law with the paper's reference model: better at 800-1000 g; at 400 g the reference model
    # itself asks for worse gains (docs/method.md)
    for f in (5.0, 10.0, 20.0):
        for g in (800.0, 1000.0):
            assert _cell(res, f, g, "mrairc-mit")["rms_um"] < _cell(res, f, g, "irc")["rms_um"]


def test_literal_law_diverges_under_1000g(res):
    # the finding the issue reports: Eqs. 15-16 with Eq. 20's gains taken literally diverge at 1000 g
    assert not _cell(res, 10.0, 1000.0, "mrairc-paper")["stable"]


def test_no_load_mit_law_equals_irc(res):
    # on the nominal plant with the design gains the exact reference model gives eps = 0: no adaptation
    for f in (5.0, 10.0):
        m, i = _cell(res, f, 0.0, "mrairc-mit"), _cell(res, f, 0.0, "irc")
        assert m["rms_um"] == pytest.approx(i["rms_um"], rel=1e-3)


def test_fig6_gains_settle_within_2pct_in_half_a_second(res):
    for r in res["fig6"]:
        if r["controller"] == "mrairc-mit":
            assert r["kd_settle_s"] is not None and r["kd_settle_s"] <= 0.5, r
            assert r["kt_settle_s"] is not None and r["kt_settle_s"] <= 0.5, r
            assert r["kd_final"] == pytest.approx(res["design"]["kd"], rel=0.02)
            assert r["kt_final"] == pytest.approx(258.0, rel=0.02)
