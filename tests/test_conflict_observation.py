"""Conflict entries in the observation (layout v4): the function, the card, the env, the runtime."""

from __future__ import annotations

import numpy as np
import pytest
from sim_fixtures import drive_across_the_walker, runtime_view

from ugv_stack.errors import ModelError
from ugv_stack.field import DEMO_FIELD, field_from_dict, load_field
from ugv_stack.policy.card import check_layout, runtime_layout
from ugv_stack.policy.heuristic import HeadingPolicy
from ugv_stack.policy.observation import (
    CONFLICT_ENTRIES,
    CONFLICT_RADIUS_M,
    DEFAULT_LAYOUT,
    ObservationLayout,
    build_observation,
    conflict_entries,
)
from ugv_stack.safety.walkways import Walkways

LAY4 = DEFAULT_LAYOUT.with_conflict()
PATH = np.column_stack([np.arange(0.1, 5.01, 0.1), np.zeros(50)])  # east along y = 0
NONE = np.zeros((0, 2))


def test_layout_v4_appends_two_entries_at_the_end():
    assert LAY4.version == 4 and LAY4.conflict
    assert LAY4.conflict_offset == DEFAULT_LAYOUT.size and LAY4.size == DEFAULT_LAYOUT.size + 2
    both = DEFAULT_LAYOUT.with_people(2).with_walkway().with_conflict()
    assert both.version == 4 and both.conflict_offset == both.walkway_offset + 2
    assert both == DEFAULT_LAYOUT.with_conflict().with_people(2).with_walkway()
    assert both.with_conflict(False).version == 3
    assert ObservationLayout.from_dict(LAY4.to_dict()) == LAY4
    with pytest.raises(ModelError, match="version is 1 in the card, the runtime produces 4"):
        check_layout({"observation": DEFAULT_LAYOUT.to_dict()}, LAY4)


def test_layout_v5_predicts_along_walkways_in_the_same_two_entries():
    lay5 = LAY4.with_conflict(True, walkways=True)
    assert lay5.version == 5 and lay5.conflict_walkways and lay5.size == LAY4.size
    assert lay5.with_people(2).version == 5 and lay5.with_walkway().version == 5
    assert LAY4.with_conflict(False, walkways=True).conflict_walkways is False
    assert runtime_layout(lay5) == lay5 and runtime_layout(LAY4) == LAY4
    with pytest.raises(ModelError, match="conflict_walkways must be true or false"):
        runtime_layout(ObservationLayout(**{**lay5.to_dict(), "conflict_walkways": "yes"}))
    with pytest.raises(ModelError, match="version is 4 in the card, the runtime produces 5"):
        check_layout({"observation": LAY4.to_dict()}, lay5)


def test_runtime_layout_takes_the_cards_conflict_settings_and_checks_them():
    custom = ObservationLayout(**{**LAY4.to_dict(), "conflict_horizon_s": 3.0})
    assert runtime_layout(LAY4) == LAY4
    assert runtime_layout(custom).conflict_horizon_s == 3.0
    # A card from before version 4 has no conflict keys: the runtime produces what it did.
    old = {k: v for k, v in DEFAULT_LAYOUT.to_dict().items() if not k.startswith("conflict")}
    assert runtime_layout(ObservationLayout.from_dict(old)) == DEFAULT_LAYOUT
    with pytest.raises(ModelError, match="conflict must be true or false"):
        runtime_layout(ObservationLayout(**{**LAY4.to_dict(), "conflict": 1}))
    with pytest.raises(ModelError, match=r"conflict_norm_m must be in \(0, 30\]"):
        runtime_layout(ObservationLayout(**{**LAY4.to_dict(), "conflict_norm_m": 0.0}))
    # People seen farther (an LDS-02 reaches 8 m): up to the tracker's range, not beyond.
    far = ObservationLayout(**{**LAY4.to_dict(), "people_range_m": 8.0})
    assert runtime_layout(far).people_range_m == 8.0
    with pytest.raises(ModelError, match=r"people_range_m must be in \(0, 8\]"):
        runtime_layout(ObservationLayout(**{**LAY4.to_dict(), "people_range_m": 9.0}))


def test_people_range_and_horizon_set_what_the_conflict_entries_see():
    far = ObservationLayout(**{**LAY4.to_dict(), "people_range_m": 8.0, "conflict_horizon_s": 8.0})
    # Walking north at 1 m/s towards the path at x = 1.5: it crosses at t = 5 s, when the robot
    # driving at 0.22 m/s is at 1.1 m; beyond a 4 s horizon and a 3.5 m range it is not seen.
    person = ([[1.5, -5.0]], [[0.0, 1.0]])
    np.testing.assert_array_equal(conflict_entries(LAY4, PATH, 0, (0.0, 0.0), *person), 1.0)
    go, stand = conflict_entries(far, PATH, 0, (0.0, 0.0), *person)
    assert go == pytest.approx(0.4 - CONFLICT_RADIUS_M, abs=0.05) and stand == 1.0


def test_a_person_crossing_ahead_conflicts_with_driving_not_with_standing():
    # Walking north across the path at x = 0.6 m, 1 m/s: at the crossing at t = 2 s, while the
    # robot driving at 0.22 m/s is at x = 0.44 m; standing at the origin leaves 0.6 m.
    go, stand = conflict_entries(LAY4, PATH, 0, (0.0, 0.0), [[0.6, -2.0]], [[0.0, 1.0]])
    assert go == 0.0
    assert stand == pytest.approx(0.6 - CONFLICT_RADIUS_M, abs=1e-9)
    # The same person walking away, someone out of range, or no one: no conflict.
    for pos, vel in (([[0.6, -2.0]], [[0.0, -1.0]]), ([[0.6, -3.6]], [[0.0, 1.0]]), (NONE, NONE)):
        np.testing.assert_array_equal(conflict_entries(LAY4, PATH, 0, (0.0, 0.0), pos, vel), 1.0)


def test_conflict_entries_follow_the_path_and_its_end():
    # A person standing on the path 1.5 m ahead: the robot covers 0.88 m in 4 s.
    go, stand = conflict_entries(LAY4, PATH, 0, (0.0, 0.0), [[1.5, 0.0]], [[0.0, 0.0]])
    assert go == pytest.approx(1.5 - 0.88 - CONFLICT_RADIUS_M, abs=1e-6)
    assert stand == 1.0
    # Progress index: from vertex 10 (x = 1.1) the path ahead starts there.
    go, _ = conflict_entries(LAY4, PATH, 10, (1.0, 0.0), [[2.3, 0.0]], [[0.0, 0.0]])
    assert go == pytest.approx(2.3 - 1.88 - CONFLICT_RADIUS_M, abs=1e-6)
    # The path ends 0.2 m ahead: the robot stops there, it does not drive on.
    short = PATH[:2]
    go, _ = conflict_entries(LAY4, short, 0, (0.0, 0.0), [[1.0, 0.0]], [[0.0, 0.0]])
    assert go == pytest.approx(min(1.0 - 0.2 - CONFLICT_RADIUS_M, 1.0), abs=1e-6)
    # Non-finite estimates are ignored, not propagated.
    e = conflict_entries(
        LAY4, PATH, 0, (0.0, 0.0), [[np.nan, 0.0], [0.5, 0.0]], [[0, 0], [0, np.inf]]
    )
    np.testing.assert_array_equal(e, 1.0)


def test_build_observation_appends_conflict_entries():
    sectors = np.full(40, 3.5)
    obs = build_observation(LAY4, sectors, 1.0, 0.0, (0.0, 0.0), None, None, (0.25, 2.0))
    assert obs.shape == (LAY4.size,) and obs[-2:].tolist() == [0.25, 1.0]
    assert build_observation(LAY4, sectors, 1.0, 0.0)[-2:].tolist() == [1.0, 1.0]
    with pytest.raises(ValueError, match="conflict entries"):
        build_observation(LAY4, sectors, 1.0, 0.0, conflict=(1.0,))
    assert CONFLICT_ENTRIES == 2


def test_env_conflict_entries_keep_the_people_slots_draws():
    """With people slots and conflict entries the slots are what they are without the
    conflict entries (one noisy draw of the people feeds both), and the conflict entries see
    people: some steps of a dynamic episode have them below 1."""
    import sim  # noqa: F401
    from sim.env import FarmNavEnv

    lay2 = DEFAULT_LAYOUT.with_people(2)
    demo = load_field(DEMO_FIELD)  # its two walkers cross where the robot drives
    a = FarmNavEnv(mode="dynamic", field=demo, layout=lay2)
    b = FarmNavEnv(mode="dynamic", field=demo, layout=lay2.with_conflict())
    low = []
    for seed in (1, 2, 3):
        oa, _ = a.reset(seed=seed)
        ob, _ = b.reset(seed=seed)
        for _ in range(150):
            np.testing.assert_array_equal(ob[:-2], oa)
            assert b.observation_space.contains(ob)
            low.append(float(ob[-2:].min()))
            act = np.array([0.4, 0.1], np.float32)
            oa, _, ta, ra, _ = a.step(act)
            ob, _, tb, rb, _ = b.step(act)
            assert (ta, ra) == (tb, rb)
            if ta or ra:
                break
    a.close()
    b.close()
    assert min(low) < 1.0


class _Recorder:
    """The heading heuristic on a v4 (or v5) observation; records the conflict entries and what
    :func:`conflict_entries` gives on the runtime's own tracks, plan and pose at that moment
    (v5: with the runtime's field's walkways as the second prediction)."""

    def __init__(self, layout=LAY4) -> None:
        self.layout = layout
        self.rt = None
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []
        self._drive = HeadingPolicy(layout)

    def __call__(self, obs):
        rt = self.rt
        pose, pos, vel = runtime_view(rt)
        g = rt.goal
        along = Walkways(rt.field.people).follow if self.layout.conflict_walkways else None
        want = conflict_entries(self.layout, g.path, g.progress, (pose.x, pose.y), pos, vel, along)
        self.pairs.append((np.array(obs[-2:]), want.astype(np.float32)))
        return self._drive(obs)


@pytest.mark.parametrize(
    "layout", [LAY4, LAY4.with_conflict(True, walkways=True)], ids=["v4", "v5"]
)
def test_runtime_fills_the_conflict_entries_from_its_tracks_and_plan(layout):
    """The SIL robot drives east across a person's route (x = 4 m, 0.6 m/s north-south)."""
    pol = _Recorder(layout)
    drive_across_the_walker(pol)
    got = np.array([p[0] for p in pol.pairs])
    want = np.array([p[1] for p in pol.pairs])
    assert len(got) > 50
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert got.min() < 1.0  # the person was tracked and came near the path


def test_runtime_refuses_a_model_that_sees_people_farther_than_its_scan():
    from dataclasses import replace

    from ugv_stack.runtime import Runtime, RuntimeConfig

    class Far(HeadingPolicy):
        layout = ObservationLayout(**{**LAY4.to_dict(), "people_range_m": 8.0})

    fm = field_from_dict({"name": "open", "size": [6.0, 4.0]})
    with pytest.raises(ModelError, match="sees people to 8 m; this runtime's scan reaches 3.5 m"):
        Runtime(Far(Far.layout), fm, RuntimeConfig())
    rt = Runtime(Far(Far.layout), fm, replace(RuntimeConfig(), scan_max_range_m=8.0))
    assert rt.layout.people_range_m == 8.0
