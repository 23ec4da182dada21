"""The demo's goal list: the shipped GeoJSON loads as 6 goals by priority; bad files say why."""

from __future__ import annotations

import copy
import json

import pytest

from ugv_stack.commands.demo import DEMO_GOALS, load_goals_file
from ugv_stack.errors import UserError
from ugv_stack.field import DEMO_FIELD, load_field
from ugv_stack.goals.schema import DEFAULT_CLEARANCE_M

NOW = 1797235300.0  # just after the demo goals were created


@pytest.fixture(scope="module")
def fm():
    return load_field(DEMO_FIELD)


def test_demo_goals_load_by_priority(fm):
    goals = load_goals_file(DEMO_GOALS, fm, now=NOW)
    assert len(goals) == 6
    prios = [g.priority for g in goals]
    assert prios == sorted(prios, reverse=True) and prios[0] > prios[-1]
    assert len({g.goal_id for g in goals}) == 6
    raw = json.loads(DEMO_GOALS.read_text())["features"]
    assert {g.crop_id for g in goals} == {f["properties"]["crop_id"] for f in raw}
    for g in goals:
        assert fm.inside(g.x, g.y) and fm.clearance(g.x, g.y) >= DEFAULT_CLEARANCE_M
        # lat/lon converted to the field frame and back.
        lat, lon = fm.xy_to_latlon(g.x, g.y)
        assert (lat, lon) == pytest.approx((g.extra["lat"], g.extra["lon"]), abs=1e-9)
    # Equal priorities keep the file's order (oldest first, then as listed).
    ids = [f["properties"]["goal_id"] for f in raw]
    same = [g.goal_id for g in goals if g.priority == 1]
    assert same == [i for i in ids if i in same]


def _write(tmp_path, body, name="goals.geojson"):
    p = tmp_path / name
    p.write_text(body if isinstance(body, str) else json.dumps(body))
    return p


def _demo():
    return json.loads(DEMO_GOALS.read_text())


def _edit(fn):
    d = _demo()
    fn(d)
    return d


BAD = [
    ("missing", None, "goal file not found"),
    ("notjson", "{features: [", "not valid JSON"),
    ("list", [1, 2], "expected a goal object, a list of them"),
    ("empty", {"type": "FeatureCollection", "features": []}, "FeatureCollection without features"),
    (
        "far",
        _edit(lambda d: d["features"][2]["geometry"].update(coordinates=[72.9, 19.2])),
        "goal 2: ",
    ),
    (
        "line",
        _edit(lambda d: d["features"][1].update(geometry={"type": "LineString"})),
        "goal 1: ",
    ),
    ("uuid", _edit(lambda d: d["features"][0]["properties"].update(goal_id="x")), "goal 0: "),
    ("prio", _edit(lambda d: d["features"][3]["properties"].update(priority="high")), "priority"),
    (
        "expired",
        _edit(lambda d: d["features"][4]["properties"].update(expires_at=NOW - 10.0)),
        "expired",
    ),
    (
        "dup",
        _edit(lambda d: d["features"].append(copy.deepcopy(d["features"][0]))),
        "repeats goal 0",
    ),
]


@pytest.mark.parametrize("name, body, needle", BAD, ids=[b[0] for b in BAD])
def test_bad_goal_files_name_the_problem(fm, tmp_path, name, body, needle):
    p = tmp_path / "absent.geojson" if body is None else _write(tmp_path, body)
    with pytest.raises(UserError) as e:
        load_goals_file(p, fm, now=NOW)
    msg = str(e.value)
    assert needle in msg and str(p) in msg and "\n" not in msg


def test_a_goal_in_a_plant_is_refused_with_the_plant_named(fm, tmp_path):
    x, y = fm.plants[5]
    body = {
        "schema": "ugv.goal/1",
        "goals": [
            {
                "goal_id": "7a1f6f1e-3a1b-4c1d-9e2f-0123456789ab",
                "crop_id": "X",
                "x": float(x),
                "y": float(y),
                "created_at": NOW - 5.0,
            }
        ],
    }
    with pytest.raises(UserError, match=f"goal 0: .*plant {fm.plant_ids[5]}"):
        load_goals_file(_write(tmp_path, body, "g.json"), fm, now=NOW)
