"""Unit tests of mrairc_rt/config.py: every shipped YAML loads and builds, the schema rejects unknown keys and
out-of-range values with messages that name the field, and the stage presets are the paper's plants."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pydantic
import pytest

from mrairc_rt.wiring import build, build_hal
from mrairc_rt.config import CONFIG_DIR, Config, ModelSpec, StageConfig, load_config

REPO = Path(__file__).resolve().parents[2]
CONFIGS = sorted((REPO / "configs").glob("*.yaml"))


def test_config_dir_is_the_repo_configs():
    assert CONFIG_DIR.resolve() == (REPO / "configs").resolve()
    assert len(CONFIGS) >= 1


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_every_config_loads_and_builds(path):
    cfg = load_config(path)
    assert isinstance(cfg, Config)
    if cfg.hal.driver == "dspace" and not (REPO / "hal" / "dspace.py").exists():
        pytest.importorskip("hal.drivers.dspace")
    b = build(cfg)
    assert b.discrete.ts_s == pytest.approx(1.0 / cfg.loop.rate_hz)
    if cfg.controller.kt_safe_fraction is None:
        assert b.design.kt == cfg.controller.kt
    else:
        assert b.design.kt == pytest.approx(cfg.controller.kt_safe_fraction * b.limits.safe.kt_limit(b.design.kd))
    assert b.limits.u_max_v == pytest.approx(cfg.hal.chain.dac_max_v * cfg.hal.chain.amp_gain)
    if cfg.hal.driver == "sil":
        hal = build_hal(cfg)
        assert hal.ts_s == pytest.approx(cfg.ts_s)


def test_default_config_is_the_paper_design():
    cfg = load_config()
    assert cfg.ts_s == pytest.approx(1e-4)
    b = build(cfg)
    # Eq. 3 / 6 / 17 by hand: d = -2 b0/a0, kt = 258
    assert b.design.d == pytest.approx(-2 * 1.198e6 / 1.673e6, rel=1e-12)
    assert b.design.kd == pytest.approx(1074.0, abs=0.1)
    assert b.design.kt == 258.0
    assert (b.params.gamma_d, b.params.gamma_t) == (-8.4e9, -1.2e9)  # Eq. 20
    assert b.discrete.method == "loop"


def _write(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_unknown_key_names_the_field(tmp_path):
    p = _write(tmp_path, "loop: {rate_hz: 10000}\n")
    with pytest.raises(pydantic.ValidationError) as ei:
        load_config(p, overrides={"controller": {"kx": 1}})
    assert "kx" in str(ei.value)
    assert ("controller", "kx") in [tuple(e["loc"]) for e in ei.value.errors()]


def test_unknown_key_in_file_names_the_field(tmp_path):
    p = _write(tmp_path, "hal:\n  sil:\n    lod_g: 3\n")
    with pytest.raises(pydantic.ValidationError, match="lod_g"):
        load_config(p)


@pytest.mark.parametrize("override,field", [
    ({"loop": {"rate_hz": -1}}, "rate_hz"),
    ({"hal": {"sil": {"load_g": 2000}}}, "load_g"),
    ({"controller": {"kt": 0}}, "kt"),
    ({"zmq": {"telemetry_block": 0}}, "telemetry_block"),
    ({"controller": {"d": 0.5}}, "d"),
    ({"controller": {"limits": {"kd_min": 5000, "kd_max": 100}}}, "limits"),
    ({"stage": {"rule": {"f1_hz": 300.0}}}, "rule"),
    ({"hal": {"watchdog_ms": 0}}, "watchdog_ms"),
    ({"hal": {"sil": {"inject": [{"kind": "nan", "at_s": 1.0, "duration_s": 0.0}]}}}, "duration_s"),
    ({"hal": {"sil": {"inject": [{"kind": "melt", "at_s": 1.0, "duration_s": 1.0}]}}}, "kind"),
    ({"hal": {"sil": {"inject": [{"kind": "nan", "at_s": 1.0, "duration_s": 1.0, "when": 2}]}}}, "when"),
    ({"hal": {"dspace": {"board": "shm", "shm_name": ""}}}, "shm_name"),
    ({"loop": {"faults": {"follow_um": 0}}}, "follow_um"),
    ({"loop": {"faults": {"noise_s": 0}}}, "noise_s"),
])
def test_out_of_range_values_name_the_field(tmp_path, override, field):
    p = _write(tmp_path, "{}\n")
    with pytest.raises(pydantic.ValidationError) as ei:
        load_config(p, overrides=override)
    locs = [e["loc"] for e in ei.value.errors()]
    assert any(loc[-1] == field for loc in locs), locs
    assert field in str(ei.value)


def test_model_spec_both_forms_rejected(tmp_path):
    p = _write(tmp_path, "{}\n")
    both = {"b0": 1.198e6, "a1": 110.0, "a0": 1.673e6, "sigma2": 1.198e6, "xi": 0.04, "wn_rad_s": 1293.0}
    with pytest.raises(pydantic.ValidationError) as ei:
        load_config(p, overrides={"controller": {"nominal": both}})
    assert "nominal" in str(ei.value)
    assert "either" in str(ei.value)
    with pytest.raises(pydantic.ValidationError, match="either"):
        ModelSpec(**both)
    with pytest.raises(pydantic.ValidationError):
        ModelSpec(b0=1.0, a1=1.0)  # incomplete
    with pytest.raises(pydantic.ValidationError):
        ModelSpec(b0=1.0, a1=1.0, a0=1.0, xi=0.1)  # mixed
    with pytest.raises(pydantic.ValidationError):
        ModelSpec()


def test_model_spec_forms_agree():
    a = ModelSpec(b0=1.198e6, a1=110.0, a0=1.673e6).model()
    wn = math.sqrt(1.673e6)
    b = ModelSpec(sigma2=1.198e6, xi=110.0 / (2 * wn), wn_rad_s=wn).model()
    np.testing.assert_allclose(a.den, b.den, rtol=1e-12)
    np.testing.assert_allclose(a.num, b.num, rtol=1e-12)


def test_non_mapping_yaml_gives_clear_error(tmp_path):
    p = _write(tmp_path, "- 1\n- 2\n")
    with pytest.raises(ValueError, match="mapping") as ei:
        load_config(p)
    assert str(p) in str(ei.value)


def test_empty_yaml_is_the_defaults(tmp_path):
    p = _write(tmp_path, "")
    assert load_config(p) == Config()


def test_missing_file_names_the_path(tmp_path):
    p = tmp_path / "nope" / "missing.yaml"
    with pytest.raises(FileNotFoundError) as ei:
        load_config(p)
    assert str(p) in str(ei.value)


def test_config_is_frozen():
    cfg = Config()
    with pytest.raises(pydantic.ValidationError):
        cfg.loop.rate_hz = 5.0


def test_overrides_merge_deeply(tmp_path):
    p = _write(tmp_path, "hal:\n  sil: {load_g: 400, quantize: true}\n")
    cfg = load_config(p, overrides={"hal": {"sil": {"load_g": 800}}})
    assert cfg.hal.sil.load_g == 800.0 and cfg.hal.sil.quantize is True


# --------------------------------------------------------------------------------------------------------
# stage presets


def _bode_peak(model, f_lo=1.0, f_hi=1000.0, n=400_001):
    """Peak of |G(j 2 pi f)| on a dense linear grid (0.0025 Hz), from the model's polynomial coefficients."""
    f = np.linspace(f_lo, f_hi, n)
    s = 2j * np.pi * f
    num, den = model.num, model.den
    mag = np.abs(np.polyval(num, s) / np.polyval(den, s))
    i = int(np.argmax(mag))
    return f[i], 20 * np.log10(mag[i])


def test_default_stage_presets():
    st = StageConfig()
    assert st.preset_loads() == [0.0, 200.0, 400.0, 800.0, 1000.0]
    m0 = st.model_for(0)
    np.testing.assert_allclose(m0.num, [1.198e6], rtol=1e-15)
    np.testing.assert_allclose(m0.den, [1.0, 110.0, 1.673e6], rtol=1e-14)
    assert list(st.explicit_models()) == [0.0]


def test_presets_yaml_matches_defaults():
    cfg = load_config(REPO / "configs" / "presets.yaml")
    assert cfg.stage.preset_loads() == StageConfig().preset_loads()
    for load in (0.0, 200.0, 400.0, 800.0, 1000.0):
        a, b = cfg.stage.model_for(load), StageConfig().model_for(load)
        np.testing.assert_allclose(a.den, b.den, rtol=1e-7)
        np.testing.assert_allclose(a.num, b.num, rtol=1e-7)


@pytest.mark.parametrize("load,f_peak,db_peak", [(0, 205.0, 18.5), (1000, 98.4, -1.73)])
def test_preset_bode_peaks_are_the_papers(load, f_peak, db_peak):
    f, db = _bode_peak(StageConfig().model_for(load))
    assert f == pytest.approx(f_peak, rel=0.01)
    assert db == pytest.approx(db_peak, abs=0.2)


def test_intermediate_presets_between_end_points():
    st = StageConfig()
    peaks = [_bode_peak(st.model_for(m)) for m in (0, 200, 400, 800, 1000)]
    fs = [p[0] for p in peaks]
    dbs = [p[1] for p in peaks]
    assert all(a > b for a, b in zip(fs, fs[1:]))  # resonance moves down with load
    assert all(a > b for a, b in zip(dbs, dbs[1:]))  # and its peak gets lower
    # low-frequency gain unchanged ("minor changes"): DC gain of every preset = Eq. 1's b0/a0
    for m in (200, 400, 800, 1000):
        mod = st.model_for(m)
        assert mod.num[0] / mod.den[-1] == pytest.approx(1.198e6 / 1.673e6, rel=1e-6)


def test_load_rule_peak_below_dc_gain_is_rejected_at_load_time(tmp_path):
    import yaml as _yaml
    from pydantic import ValidationError

    from mrairc_rt.config import load_config as _load

    p = tmp_path / "c.yaml"
    p.write_text(_yaml.safe_dump({"stage": {"rule": {"peak1_db": -5.0}}}))
    with pytest.raises(ValidationError, match="peak1_db"):
        _load(p)


def test_a_boolean_is_not_a_load():
    from mrairc_rt.plant.family import check_load_g

    with pytest.raises(ValueError, match="load_g"):
        check_load_g(True)


# --------------------------------------------------------------------------------------------------------
# stage files (configs/stages/*.yaml) and the stage.file key

STAGE_FILES = sorted((REPO / "configs" / "stages").glob("*.yaml"))
_STAGE = {"name": "t", "nominal_load_g": 0,
          "loads": [{"load_g": 0, "model": {"sigma2": 2.5e6, "xi": 0.0125, "wn_rad_s": 3141.6}},
                    {"load_g": 1000, "model": {"sigma2": 4.5e5, "xi": 0.1, "wn_rad_s": 1350.0}}]}


@pytest.mark.parametrize("path", STAGE_FILES, ids=[p.name for p in STAGE_FILES])
def test_every_stage_file_validates_and_builds(path):
    from mrairc_rt.plant.stagefile import load_stage_file

    sf = load_stage_file(path)
    cfg = load_config(REPO / "configs" / "default.yaml", stage_file=path)
    assert cfg.stage.identified == sf
    b = build(cfg)  # design, discretisation and the all-load safe set of that stage
    g = sf.nominal()
    assert b.design.d == pytest.approx(-2 * g.sigma2 / g.wn_rad_s**2, rel=1e-12)  # Eq. 3 of ITS nominal model
    for load in sf.loads_g():
        assert cfg.stage.model_for(load) == sf.models()[load]


def _stage_yaml(tmp_path, name="s.yaml", doc=_STAGE):
    import yaml as _yaml

    p = tmp_path / name
    p.write_text(_yaml.safe_dump(doc))
    return p


def test_stage_file_key_replaces_the_paper_family(tmp_path):
    (tmp_path / "stages").mkdir()
    _stage_yaml(tmp_path / "stages")
    cfg_path = _write(tmp_path, "stage: {file: stages/s.yaml}\n")  # relative to the config file
    cfg = load_config(cfg_path)
    assert cfg.stage.file == str((tmp_path / "stages" / "s.yaml").resolve())
    assert cfg.stage.nominal_model().wn_rad_s == 3141.6
    assert cfg.stage.preset_loads() == [0.0, 1000.0]
    b = build(cfg)
    assert b.design.d == pytest.approx(-2 * 2.5e6 / 3141.6**2, rel=1e-12)
    # the dump carries the models: it validates without the file
    (tmp_path / "stages" / "s.yaml").unlink()
    again = Config.model_validate(cfg.model_dump(mode="json"))
    assert again.stage.model_for(500.0) == cfg.stage.model_for(500.0)


def test_stage_flag_replaces_the_stage_and_the_nominal(tmp_path):
    p = _stage_yaml(tmp_path)
    cfg_path = _write(tmp_path, "controller: {nominal: {b0: 1.198e6, a1: 110.0, a0: 1.673e6}}\n"
                                "stage: {presets: [{load_g: 0}]}\n")
    cfg = load_config(cfg_path, stage_file=p)
    assert cfg.controller.nominal is None and cfg.stage.nominal_model().sigma2 == 2.5e6
    # without the flag the config's explicit nominal model is used
    assert build(load_config(cfg_path)).design.model.sigma2 == 1.198e6


def test_stage_file_with_rule_or_presets_is_refused(tmp_path):
    p = _stage_yaml(tmp_path)
    with pytest.raises(pydantic.ValidationError, match="presets"):
        load_config(_write(tmp_path, f"stage: {{file: {p}, presets: [{{load_g: 0}}]}}\n"))


def test_missing_stage_file_names_it(tmp_path):
    with pytest.raises((FileNotFoundError, pydantic.ValidationError), match="nope.yaml"):
        load_config(_write(tmp_path, "stage: {file: nope.yaml}\n"))


def test_kt_safe_fraction_sets_kt_from_the_stable_set():
    from mrairc_rt.control.discrete import is_stable

    cfg = load_config(overrides={"controller": {"kt_safe_fraction": 0.5}})
    b = build(cfg)
    safe = b.limits.safe
    assert b.design.kt == pytest.approx(0.5 * safe.kt_limit(b.design.kd), rel=1e-12)
    # the bound is the discrete loop's: 10 % beyond it (the margin removed) some load of the envelope is unstable
    kt_edge = safe.kt_limit(b.design.kd) / 0.8
    plants = [cfg.stage.model_for(g) for g in range(0, 1501, 100)]
    assert all(is_stable(p, b.design.d, b.design.kd, b.design.kt, cfg.ts_s, 1) for p in plants)
    assert not all(is_stable(p, b.design.d, b.design.kd, 1.1 * kt_edge, cfg.ts_s, 1) for p in plants)


# ---- zmq.auth ------------------------------------------------------------------------------------------------
def _auth_error(tmp_path, auth: dict) -> pydantic.ValidationError:
    with pytest.raises(pydantic.ValidationError) as ei:
        load_config(_write(tmp_path, "{}\n"), overrides={"zmq": {"auth": auth}})
    return ei.value


def test_auth_is_off_by_default_and_the_lab_config_turns_it_on():
    a = load_config().zmq.auth
    assert not a.enabled and not a.allow_insecure_non_loopback and a.lease_s == 30.0
    lab = load_config("lab-network.yaml").zmq
    assert lab.auth.enabled and lab.command_endpoint == "tcp://0.0.0.0:5555"
    assert lab.auth.server_secret_file == "/etc/mrairc/keys/server.key_secret"


def test_auth_section_is_validated_and_names_the_field(tmp_path):
    import zmq  # noqa: PLC0415

    e = _auth_error(tmp_path, {"enabld": True})
    assert [x["loc"] for x in e.errors()] == [("zmq", "auth", "enabld")]
    assert "server_secret_file" in str(_auth_error(tmp_path, {"enabled": True, "operators_dir": "k/ops"}))
    assert "at least one client key" in str(_auth_error(tmp_path, {"enabled": True, "server_secret_file": "s"}))
    e = _auth_error(tmp_path, {"operators": ["tooshort"]})
    assert ("zmq", "auth", "operators") in [x["loc"] for x in e.errors()] and "40-character" in str(e)
    k = zmq.curve_keypair()[0].decode()
    assert "observer and operator" in str(_auth_error(tmp_path, {"operators": [k], "observers": [k]}))
    assert "lease_s" in str(_auth_error(tmp_path, {"lease_s": 0}))
    ok = load_config(_write(tmp_path, "{}\n"), overrides={"zmq": {"auth": {
        "enabled": True, "server_secret_file": "s.key_secret", "operators": [k]}}}).zmq.auth
    assert ok.operators == (k,) and ok.enabled
