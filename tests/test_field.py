"""Field map loading, validation messages, WGS84 conversion, generator validity."""

import math

import numpy as np
import pytest
import yaml

from ugv_stack.errors import FieldMapError
from ugv_stack.field import DEMO_FIELD, field_from_dict, load_field
from ugv_stack.fieldgen import generate_field

GOOD = {
    "name": "t",
    "size": [10.0, 8.0],
    "crop_rows": [{"start": [1.0, 1.5], "end": [9.0, 1.5], "plant_spacing": 0.3}],
    "stones": [{"center": [4.2, 3.1], "radius": 0.15}],
    "people": [{"waypoints": [[0.6, 0.6], [9.4, 0.6]], "speed": 0.8, "loop": True}],
}


def test_demo_field_loads():
    fm = load_field(DEMO_FIELD)
    assert fm.size == (10.0, 8.0)
    assert len(fm.plants) > 100
    assert fm.plant_ids[0] == "R1-P1"
    assert len(fm.people) == 2


def test_plants_expand_along_row():
    fm = field_from_dict(GOOD)
    assert len(fm.plants) == 27  # 8 m / 0.3 m + 1
    assert np.allclose(fm.plants[0], [1.0, 1.5])
    assert np.allclose(np.diff(fm.plants[:, 0]), 0.3)


@pytest.mark.parametrize(
    "patch, needle",
    [
        ({"size": [10.0]}, "size"),
        ({"size": "big"}, "size"),
        ({"crop_rows": [{"start": [1, 1]}]}, "crop_rows[0].end: missing"),
        ({"crop_rows": [{"start": [1, 1], "end": [20, 1]}]}, "crop_rows[0].end"),
        ({"crop_rows": [{"start": [1, 1], "end": [2, 1], "plant_spacing": -1}]}, "plant_spacing"),
        ({"stones": [{"center": [1, "x"]}]}, "stones[0].center[1]"),
        ({"people": [{"waypoints": [[1, 1]]}]}, "people[0].waypoints"),
        ({"people": [{"waypoints": [[0.6, 0.6], [9, 0.6]], "speed": 9}]}, "people[0].speed"),
        ({"people": [{"waypoints": [[0.6, 1.5], [9, 1.5]]}]}, "lanes"),
        ({"datum": {"lat": 95, "lon": 0}}, "datum"),
        ({"stones": "none"}, "stones: expected a list"),
    ],
)
def test_validator_names_key(patch, needle):
    d = dict(GOOD, **patch)
    with pytest.raises(FieldMapError) as e:
        field_from_dict(d)
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


def test_load_field_bad_yaml(tmp_path):
    p = tmp_path / "f.yaml"
    p.write_text("size: [1, 2\n")
    with pytest.raises(FieldMapError, match="not valid YAML"):
        load_field(p)
    with pytest.raises(FieldMapError, match="not found"):
        load_field(tmp_path / "missing.yaml")


def test_latlon_roundtrip():
    fm = field_from_dict(dict(GOOD, datum={"lat": 19.1234, "lon": 72.8361}))
    lat, lon = fm.xy_to_latlon(3.2, 4.1)
    x, y = fm.latlon_to_xy(lat, lon)
    assert math.isclose(x, 3.2, abs_tol=1e-6) and math.isclose(y, 4.1, abs_tol=1e-6)
    # 1e-5 deg of latitude is about 1.11 m
    assert math.isclose(fm.latlon_to_xy(19.1234 + 1e-5, 72.8361)[1], 1.113, abs_tol=0.01)
    with pytest.raises(FieldMapError, match="no datum"):
        field_from_dict(GOOD).latlon_to_xy(0, 0)


def test_generator_is_seeded_and_valid(tmp_path):
    a, b = generate_field(7), generate_field(7)
    assert a.to_dict() == b.to_dict()
    assert generate_field(8).to_dict() != a.to_dict()
    for seed in range(30):
        fm = generate_field(seed)
        assert len(fm.plants) > 20 and len(fm.people) >= 1
        p = tmp_path / f"{seed}.yaml"
        fm.save(p)
        assert load_field(p).to_dict() == yaml.safe_load(p.read_text()) | {"name": fm.name}


def test_person_path_position_loops():
    fm = field_from_dict(GOOD)
    p = fm.people[0]
    assert np.allclose(p.position(0.0), [0.6, 0.6])
    half = (9.4 - 0.6) / 0.8
    assert np.allclose(p.position(half), [9.4, 0.6])
    assert np.allclose(p.velocity(1.0), [0.8, 0.0], atol=1e-6)


def test_field_generate_json_summary(tmp_path, capsys):
    import json

    from ugv_stack.cli import main

    out = tmp_path / "g.yaml"
    assert main(["field", "generate", "--seed", "3", "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    fm = load_field(out)
    assert s["wrote"] == str(out) and s["plants"] == len(fm.plants) > 0
    assert s["crop_rows"] == len(fm.crop_rows) and s["people"] == len(fm.people)
