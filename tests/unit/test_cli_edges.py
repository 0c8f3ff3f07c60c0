"""The command line's rough edges of issue 12, each as it was reported, in-process (mrairc_rt.cli.main) and
socket-free. Expected values are computed here from the inputs (sample counts = seconds / ts), never taken from
the code under test."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from mrairc_rt.cli import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[2]


def run(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    return rc, out


def usage_error(capsys, *argv) -> str:
    with pytest.raises(SystemExit) as e:
        main(list(argv))
    assert e.value.code == 2
    return capsys.readouterr().err


# ---- (1) simulate --duration-s 1e6 / 1000: refused up front, naming the flag and the limit -------------------
@pytest.mark.parametrize("argv", [["--duration-s", "1e6"], ["--duration-s", "1000"], ["--hold-s", "119", "--duration-s", "2"],
                                  ["--freq-hz", "0.001", "--duration-s", "1"]])  # 5 periods minimum: 5000 s
def test_simulate_too_long_is_refused_with_the_limit(capsys, argv):
    rc, out = run(capsys, "simulate", *argv, "--json")
    assert rc == 2 and "--duration-s" in out.err and "120 s" in out.err and out.out == ""


# ---- (2) errors that name the flag ----------------------------------------------------------------------------
def test_simulate_freq_beyond_the_daemons_limit_names_the_flag(capsys):
    rc, out = run(capsys, "simulate", "--freq-hz", "100000")
    assert rc == 2 and "--freq-hz" in out.err and "1000 Hz" in out.err and "window" not in out.err


@pytest.mark.parametrize("offset,amp,what", [("1e6", "2", "[0, 100] um"), ("0.5", "2", "[0, 100] um"),
                                            ("80", "2", "reach")])
def test_simulate_offset_out_of_range_names_flag_and_range(capsys, offset, amp, what):
    rc, out = run(capsys, "simulate", "--offset-um", offset, "--amplitude-um", amp)
    assert rc == 2 and "--offset-um" in out.err and what in out.err and "initial_u_v" not in out.err


def test_simulate_reach_is_the_drive_range_times_the_dc_gain(capsys):
    # 100 V x 1.198e6/1.673e6 um/V at 0 g (Eq. 1) = 71.6 um: a raster topping 71 um runs, one topping 72 um does not
    from mrairc_rt.config import load_config

    reach = 100.0 * load_config().stage.model_for(0.0).dc_gain
    assert reach == pytest.approx(100 * 1.198e6 / 1.673e6, rel=1e-9)
    rc, out = run(capsys, "simulate", "--load-g", "0", "--offset-um", f"{reach - 1.0 - 0.5:.3f}",
                  "--amplitude-um", "1", "--controller", "irc", "--duration-s", "0.5", "--json")
    assert rc == 0, out.err
    rc, out = run(capsys, "simulate", "--load-g", "0", "--offset-um", f"{reach + 0.5:.3f}", "--amplitude-um", "1")
    assert rc == 2 and "reach" in out.err


@pytest.mark.parametrize("flag", ["--load-g", "--gamma-d", "--freq-hz", "--seed"])
def test_non_numbers_name_the_flag(capsys, flag):
    err = usage_error(capsys, "simulate", flag, "abc")
    assert f"{flag} must be" in err and "'abc'" in err and "invalid conv value" not in err


# ---- (3) YAML syntax errors: the file, the line and column; exit 2 -----------------------------------------------
def test_yaml_syntax_error_names_file_line_and_column(capsys, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("loop:\n  rate_hz: [1, 2\n")
    rc, out = run(capsys, "design", "--config", str(bad))
    assert rc == 2
    # PyYAML finds the problem at the end of the file and the unclosed "[" at line 2, column 12: both are named
    assert str(bad) in out.err and "line 3, column 1" in out.err and "line 2, column 12" in out.err
    assert "YAML syntax error" in out.err
    assert "<unicode string>" not in out.err


def test_yaml_error_in_a_mapping(capsys, tmp_path):
    bad = tmp_path / "tab.yaml"
    bad.write_text("loop:\n  rate_hz: 1000\n cpu: 1\n")  # wrong indentation on line 3
    rc, out = run(capsys, "design", "--config", str(bad))
    assert rc == 2 and f"{bad}, line 3, column 2" in out.err


def test_config_top_level_must_be_a_mapping(capsys, tmp_path):
    bad = tmp_path / "list.yaml"
    bad.write_text("- 1\n- 2\n")
    rc, out = run(capsys, "design", "--config", str(bad))
    assert rc == 2 and str(bad) in out.err and "mapping" in out.err


# ---- (4), (15) record: endpoints, --seconds, --topics ---------------------------------------------------------
def test_record_malformed_endpoint_is_an_error_naming_the_flag(capsys, tmp_path):
    rc, out = run(capsys, "record", "--telemetry-endpoint", "localhost:5712", "--out", str(tmp_path / "x.rec"))
    assert rc == 2 and "--telemetry-endpoint" in out.err and "tcp://localhost:5712" in out.err
    assert not (tmp_path / "x.rec").exists()
    rc, out = run(capsys, "record", "--command-endpoint", "tcp://127.0.0.1:99999", "--out", str(tmp_path / "x.rec"))
    assert rc == 2 and "--command-endpoint" in out.err and "out of range" in out.err


@pytest.mark.parametrize("argv,flag", [(["--seconds", "-1"], "--seconds"), (["--seconds", "0"], "--seconds"),
                                       (["--topics", "foo"], "--topics"), (["--topics", "tel,foo"], "--topics"),
                                       (["--topics", ","], "--topics")])
def test_record_rejects_arguments_that_record_nothing(capsys, tmp_path, argv, flag):
    err = usage_error(capsys, "record", "--out", str(tmp_path / "x.rec"), *argv)
    assert flag in err
    assert not (tmp_path / "x.rec").exists()


# ---- (7) configs by name ---------------------------------------------------------------------------------------
def test_a_shipped_config_is_found_by_name_from_anywhere(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the checkout: the name resolves in the configs directory
    for name in ("dspace-emulated.yaml", "dspace-emulated"):
        rc, out = run(capsys, "design", "--config", name, "--json")
        assert rc == 0 and json.loads(out.out)["kd"] > 0
    from mrairc_rt.config import config_dir, load_config

    assert load_config("dspace-emulated.yaml").hal.driver == load_config(config_dir() / "dspace-emulated.yaml").hal.driver
    rc, out = run(capsys, "design", "--config", "nope.yaml")
    assert rc == 2 and "not found" in out.err and "dspace-emulated.yaml" in out.err  # lists what is there


def test_an_existing_path_wins_over_the_configs_directory(tmp_path, monkeypatch):
    from mrairc_rt.config import load_config

    monkeypatch.chdir(tmp_path)
    (tmp_path / "dspace-emulated.yaml").write_text("loop: {rate_hz: 5000}\n")
    assert load_config("dspace-emulated.yaml").loop.rate_hz == 5000


# ---- (13) defaults in --help ----------------------------------------------------------------------------------
def _sub_help(name: str) -> str:
    ap = build_parser()
    sub = next(a for a in ap._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices[name].format_help()


@pytest.mark.parametrize("name,expect", [("simulate", "(default: 1000.0)"), ("record", "(default: 5.0)"),
                                         ("export", "(default: 65536)"), ("presets", None)])
def test_every_subcommand_shows_its_defaults(name, expect):
    h = _sub_help(name)
    if expect:
        assert expect in h
    assert "(default: None)" not in h and "(default: False)" not in h


def test_all_subcommands_are_listed():
    h = build_parser().format_help()
    assert all(name in h for name, *_ in COMMANDS) and "export" in h


# ---- (14) simulate --json: what was run, honestly; a load step after the end ----------------------------------
def test_simulate_json_reports_requested_and_actual_durations(capsys):
    rc, out = run(capsys, "simulate", "--controller", "irc", "--duration-s", "0.5", "--json")
    d = json.loads(out.out)
    ts = 1e-4
    assert rc == 0
    assert d["duration_s"] == 0.7 and d["hold_s"] == 0.2 and d["raster_s"] == 0.5 and d["raster_s_requested"] == 0.5
    assert d["samples_hold"] == round(0.2 / ts) and d["samples_raster"] == round(0.5 / ts)
    assert d["samples"] == d["samples_hold"] + d["samples_raster"] and "note" not in d
    # 0.3 s at 10 Hz: the raster runs 5 whole periods (0.5 s) and says so
    rc, out = run(capsys, "simulate", "--controller", "irc", "--duration-s", "0.3", "--json")
    d = json.loads(out.out)
    assert d["raster_s"] == 0.5 and d["raster_s_requested"] == 0.3 and d["raster_periods"] == 5 and "5 periods" in d["note"]


@pytest.mark.parametrize("step", ["5:1000", "1.2:0"])  # the run is 1.2 s: hold 0.2 + raster 1.0
def test_a_load_step_after_the_end_is_refused(capsys, step):
    rc, out = run(capsys, "simulate", "--load-step", step)
    assert rc == 2 and "--load-step" in out.err and "1.2 s" in out.err


def test_a_load_step_out_of_the_envelope_names_the_flag(capsys):
    err = usage_error(capsys, "simulate", "--load-step", "0.5:2000")
    assert "--load-step" in err and "1500" in err


# ---- (12), (13) the client programs: --help whole, --out default shown and not in the checkout ------------------
def test_load_step_help_is_whole_and_shows_the_out_default():
    from mrairc_rt.clients import load_step

    h = load_step.build_parser().format_help()
    assert "and plot y, the tracking error, kd and kt against time." in h
    assert "(default: load_step.png)" in h and "docs/figures/load_step.png\n" not in h.split("options:")[1]
    a = load_step.parse_args(["--no-plot"])
    assert a.out == "load_step.png" and not Path(a.out).is_absolute()


def test_scan_help_and_flags(capsys):
    from mrairc_rt.clients import scan

    h = scan.build_parser().format_help()
    assert "(default: 5.0)" in h and "Exit status" in h
    for prog in (scan, __import__("mrairc_rt.clients.load_step", fromlist=["main"])):
        with pytest.raises(SystemExit) as e:
            prog.main(["--command-endpoint", "localhost:5711"])
        err = capsys.readouterr().err
        assert e.value.code == 2 and "--command-endpoint" in err and "tcp://localhost:5711" in err
        with pytest.raises(SystemExit):
            prog.main(["--timeout", "0"])
        assert "--timeout must be" in capsys.readouterr().err


# ---- (17) packaging: SPDX licence, LICENSE, py.typed, console scripts, the h5 extra -------------------------------
def test_pyproject_packaging_metadata():
    pp = tomllib.loads((ROOT / "pyproject.toml").read_text())
    proj = pp["project"]
    assert proj["license"] == "MIT" and proj["license-files"] == ["LICENSE"]  # SPDX string, not the legacy table
    assert "MIT License" in (ROOT / "LICENSE").read_text()
    assert (ROOT / "mrairc_rt" / "py.typed").is_file() and "py.typed" in pp["tool"]["setuptools"]["package-data"]["mrairc_rt"]
    assert any(r.startswith("setuptools>=77") for r in pp["build-system"]["requires"])  # SPDX needs setuptools 77
    scripts = proj["scripts"]
    assert scripts["mrairc-scan"] == "mrairc_rt.clients.scan:main"
    assert scripts["mrairc-load-step"] == "mrairc_rt.clients.load_step:main"
    import importlib

    for target in scripts.values():
        mod, fn = target.split(":")
        assert callable(getattr(importlib.import_module(mod), fn))
    extras = proj["optional-dependencies"]
    assert any(r.startswith("h5py") for r in extras["h5"]) and any(r.startswith("h5py") for r in extras["dev"])


def test_scripts_are_thin_wrappers():
    for name in ("scan", "load_step"):
        text = (ROOT / "scripts" / f"{name}.py").read_text()
        assert f"from mrairc_rt.clients.{name} import main" in text and len(text.splitlines()) < 15
