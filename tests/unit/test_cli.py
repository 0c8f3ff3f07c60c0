"""The CLI's JSON contracts (in-process, socket-free)."""

import json

import pytest

from mrairc_rt.cli import main


def run(capsys, *argv):
    rc = main(list(argv))
    return rc, capsys.readouterr()


def test_design_json_keys_and_values(capsys):
    rc, out = run(capsys, "design", "--json")
    d = json.loads(out.out)
    assert rc == 0
    assert set(d) == {"d", "kd", "kt", "kt_max", "xi_max", "m_damp", "m_track"}
    assert d["d"] == pytest.approx(-1.4322, abs=1e-4)
    assert d["kd"] == pytest.approx(1074.0, abs=0.1)
    assert d["xi_max"] == pytest.approx(0.2071, abs=1e-4)
    assert d["m_damp"]["den"] == pytest.approx([1, 1648.2, 1.8422e6, 1.2867e9], rel=1e-4)


def test_design_report_names_the_paper_discrepancies(capsys):
    rc, out = run(capsys, "design")
    assert rc == 0 and "1098" in out.out and "3.847e+11" in out.out and "299" in out.out


def test_presets_hit_the_paper_end_points(capsys):
    rc, out = run(capsys, "presets", "--json")
    rows = {r["load_g"]: r for r in json.loads(out.out)}
    assert sorted(rows) == [0, 200, 400, 800, 1000]
    assert rows[0]["peak_hz"] == pytest.approx(205, rel=0.01) and abs(rows[0]["peak_db"] - 18.5) <= 0.2
    assert rows[1000]["peak_hz"] == pytest.approx(98.4, rel=0.01) and abs(rows[1000]["peak_db"] + 1.73) <= 0.2
    for r in rows.values():
        assert r["dc_gain"] == pytest.approx(1.198e6 / 1.673e6, rel=1e-3)


def test_simulate_json_contract(capsys):
    rc, out = run(capsys, "simulate", "--controller", "irc", "--load-g", "1000", "--freq-hz", "10",
                  "--amplitude-um", "2", "--duration-s", "0.5", "--json")
    d = json.loads(out.out)
    assert rc == 0
    for k in ("max_um", "rms_um", "k_star", "kd_final", "kt_final", "stable", "kd_min", "kd_max"):
        assert k in d
    assert d["stable"] is True and d["kd_final"] == pytest.approx(1074.0, abs=0.1)


def test_out_of_range_load_is_a_clear_error(capsys):
    rc, out = run(capsys, "simulate", "--load-g", "2000", "--json")
    assert rc == 2 and "load_g" in out.err and "1500" in out.err


@pytest.mark.parametrize("argv,flag", [(["simulate", "--freq-hz", "-1"], "--freq-hz"),
                                       (["simulate", "--load-step", "oops"], "--load-step")])
def test_bad_flags_are_rejected_by_name(capsys, argv, flag):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2 and flag in capsys.readouterr().err


def test_design_and_presets_with_a_stage_file(capsys, tmp_path):
    import math

    import yaml

    wn, xi, dc = 2 * math.pi * 500.0, 0.0125, 0.5
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump({"name": "s", "loads": [
        {"load_g": 0, "model": {"sigma2": dc * wn**2, "xi": xi, "wn_rad_s": wn}},
        {"load_g": 1000, "model": {"sigma2": dc * (wn / 2) ** 2, "xi": 0.1, "wn_rad_s": wn / 2}}]}))
    rc, out = run(capsys, "design", "--stage", str(p), "--json")
    d = json.loads(out.out)
    # Eqs. 3 and 6 by hand for the file's nominal model
    dd = -2 * dc
    inner = wn**2 + dc * wn**2 / dd
    assert rc == 0 and d["d"] == pytest.approx(dd) and d["kd"] == pytest.approx(wn * math.sqrt(wn / math.sqrt(inner)) / abs(dd))
    rc, out = run(capsys, "design", "--stage", str(p))
    assert rc == 0 and "Stage file" in out.out and "1098" not in out.out  # the paper's findings: Eq. 1 only
    rc, out = run(capsys, "presets", "--stage", str(p), "--json")
    rows = json.loads(out.out)
    assert [r["load_g"] for r in rows] == [0.0, 1000.0] and rows[0]["peak_hz"] == pytest.approx(
        500.0 * math.sqrt(1 - 2 * xi**2), rel=1e-3)
