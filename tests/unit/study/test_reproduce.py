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


# ---- the command's outputs: written only when asked, checked before the reproduction runs ---------------------
import sys  # noqa: E402

from mrairc_rt.cli import main as cli_main  # noqa: E402
from mrairc_rt.study import reproduce as rep  # noqa: E402


@pytest.fixture
def no_rerun(monkeypatch, res):
    """reproduce() replaced by the module's result; ``calls`` counts how often the command ran it."""
    calls = []

    def fake(*a, **k):
        calls.append(1)
        return res

    monkeypatch.setattr(rep, "reproduce", fake)
    return calls


def test_nothing_is_written_unless_asked(no_rerun, capsys, tmp_path, monkeypatch):
    docs = rep.checkout_results()
    before = docs.stat().st_mtime_ns if docs.exists() else None
    monkeypatch.chdir(tmp_path)
    assert cli_main(["reproduce", "--quiet"]) == 0
    assert "# Reproduction of the paper's simulations" in capsys.readouterr().out
    assert (docs.stat().st_mtime_ns if docs.exists() else None) == before
    assert list(tmp_path.iterdir()) == []
    out = tmp_path / "sub" / "results.md"
    assert cli_main(["reproduce", "--quiet", "--out", str(out)]) == 0
    assert out.read_text().startswith("# Reproduction of the paper's simulations")


def test_write_docs_is_refused_outside_a_source_checkout(monkeypatch, tmp_path):
    fake = tmp_path / "site-packages" / "mrairc_rt" / "study" / "reproduce.py"
    monkeypatch.setattr(rep, "__file__", str(fake))
    with pytest.raises(ValueError, match="--write-docs needs a source checkout"):
        rep.checkout_results()


def test_plots_without_matplotlib_fail_before_the_reproduction(no_rerun, capsys, tmp_path, monkeypatch):
    for m in ("matplotlib", "matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.patches"):
        monkeypatch.setitem(sys.modules, m, None)
    assert cli_main(["reproduce", "--quiet", "--plots", str(tmp_path / "figs")]) == 2
    err = capsys.readouterr().err
    assert "matplotlib is not installed" in err and "pip install 'mrairc-rt[plots]'" in err
    assert no_rerun == []  # failed at once, nothing ran


def test_plots_into_an_unwritable_folder_fail_before_the_reproduction(no_rerun, capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    assert cli_main(["reproduce", "--quiet", "--plots", str(blocker / "figs")]) == 2
    assert "not a writable directory" in capsys.readouterr().err
    assert cli_main(["reproduce", "--quiet", "--out", str(blocker / "results.md")]) == 2
    assert no_rerun == []
