"""Stage files (mrairc_rt/plant/stagefile.py): schema, round trip, and the family they define."""

from __future__ import annotations

import math

import pydantic
import pytest

from mrairc_rt.plant.family import LoadFamily
from mrairc_rt.plant.models import SecondOrderModel
from mrairc_rt.plant.stagefile import ModelSpec, StageFile, dump_stage_file, load_stage_file, write_stage_file


def _entry(load, sigma2, xi, wn, **kw):
    return {"load_g": load, "model": {"sigma2": sigma2, "xi": xi, "wn_rad_s": wn}, **kw}


DOC = {"name": "t", "loads": [_entry(0, 2.5e6, 0.0125, 3141.6), _entry(500, 8.0e5, 0.04, 1800.0),
                              _entry(1000, 4.5e5, 0.1, 1350.0)],
       "extra_modes": [{"freq_hz": 1400.0, "xi": 0.01, "dc_gain": 0.03}]}


def test_round_trip_and_family(tmp_path):
    sf = StageFile.model_validate(DOC)
    p = write_stage_file(tmp_path / "s.yaml", sf, header="made by a test\n\nsecond line")
    text = p.read_text()
    assert text.startswith("# made by a test\n#\n# second line\n")
    back = load_stage_file(p)
    assert back == sf
    fam = back.load_family()
    assert isinstance(fam, LoadFamily)
    assert fam(500.0) == SecondOrderModel(8.0e5, 0.04, 1800.0)
    assert back.nominal() == SecondOrderModel(2.5e6, 0.0125, 3141.6)
    assert back.loads_g() == [0.0, 500.0, 1000.0]
    # between anchors: 1/wn^2 linear (effective mass), ln xi linear
    m = fam(250.0)
    assert m.wn_rad_s == pytest.approx((0.5 / 3141.6**2 + 0.5 / 1800.0**2) ** -0.5, rel=1e-12)
    assert m.xi == pytest.approx(math.sqrt(0.0125 * 0.04), rel=1e-12)


def test_model_spec_of_round_trips():
    m = SecondOrderModel(1.2e6, 0.03, 1234.5)
    assert ModelSpec.of(m).model() == m


@pytest.mark.parametrize("change,match", [
    ({"nominal_load_g": 200}, "nominal_load_g"),
    ({"loads": [_entry(0, 1e6, 0.1, 1e3), _entry(0, 1e6, 0.1, 1e3)]}, "at most once"),
    ({"loads": []}, "loads"),
    ({"colour": "red"}, "colour"),
    ({"extra_modes": [{"freq_hz": 1e3, "xi": 0.01, "dc_gain": 0.0}]}, "dc_gain"),
    ({"family": {"frequency": "linear"}, "loads": [_entry(0, 1e6, 0.05, 1e3), _entry(100, 9e4, 0.05, 300.0)]},
     "<= 0"),
])
def test_bad_stage_files_are_refused_naming_the_field(change, match):
    with pytest.raises(pydantic.ValidationError, match=match):
        StageFile.model_validate({**DOC, **change})


def test_dump_is_valid_yaml_of_the_schema():
    import yaml

    sf = StageFile.model_validate(DOC)
    assert StageFile.model_validate(yaml.safe_load(dump_stage_file(sf))) == sf


def test_missing_file_names_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        load_stage_file(tmp_path / "nope.yaml")
