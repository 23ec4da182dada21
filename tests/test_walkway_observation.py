"""Walkway entries in the observation (layout v3): the function, the env and the runtime."""

from __future__ import annotations

import math

import numpy as np
import pytest
from runtime_support import START, FakeClock, Feeder

from ugv_stack.errors import ModelError
from ugv_stack.field import DEMO_FIELD, field_from_dict, load_field
from ugv_stack.global_planner import GlobalPlanner
from ugv_stack.messages import Goal
from ugv_stack.policy.card import check_layout, runtime_layout
from ugv_stack.policy.heuristic import HeadingPolicy
from ugv_stack.policy.observation import (
    DEFAULT_LAYOUT,
    PERSON_SLOT,
    WALKWAY_ENTRIES,
    build_observation,
    walkway_entries,
)
from ugv_stack.runtime import Runtime, RuntimeConfig

LAY3 = DEFAULT_LAYOUT.with_people(2).with_walkway()


def test_layout_v3_appends_two_entries_after_the_people_slots():
    assert LAY3.version == 3 and LAY3.walkway and LAY3.people_k == 2
    assert LAY3.walkway_offset == DEFAULT_LAYOUT.size + 2 * PERSON_SLOT
    assert LAY3.size == LAY3.walkway_offset + WALKWAY_ENTRIES
    # The two builders commute; without people slots it is version 3 too.
    assert DEFAULT_LAYOUT.with_walkway().with_people(2) == LAY3
    assert DEFAULT_LAYOUT.with_walkway().version == 3
    assert LAY3.with_walkway(False).version == 2
    with pytest.raises(Exception, match="version is 2 in the card, the runtime produces 3"):
        check_layout({"observation": DEFAULT_LAYOUT.with_people(2).to_dict()}, LAY3)


def test_runtime_layout_follows_the_card_and_checks_the_flag():
    assert runtime_layout(LAY3) == LAY3
    bad = DEFAULT_LAYOUT.__class__(**{**LAY3.to_dict(), "walkway": "yes"})
    with pytest.raises(ModelError, match="walkway must be true or false"):
        runtime_layout(bad)


def test_walkway_entries_measure_along_the_path():
    """A straight path east along y = 0 in 0.1 m steps; the walkway is the band 2 <= x <= 3."""
    path = np.column_stack([np.arange(0.0, 6.01, 0.1), np.zeros(61)])

    def band(x, y):
        return 2.0 - 1e-9 <= x <= 3.0 + 1e-9

    r = LAY3.walkway_range_m
    # Outside, 0.05 m off the path's vertex 5 (x = 0.5): 1.5 m along the path to the band.
    e = walkway_entries(LAY3, path, 5, (0.5, 0.05), band)
    np.testing.assert_allclose(e, [0.0, (0.05 + 1.5) / r], atol=1e-9)
    # Inside at x = 2.2: 0.9 m to the first vertex past the band (x = 3.1).
    np.testing.assert_allclose(walkway_entries(LAY3, path, 22, (2.2, 0.0), band), [1, 0.9 / r])
    # Beyond the range, or past the band, there is nothing ahead: 1.0.
    assert walkway_entries(LAY3, path, 40, (4.0, 0.0), band)[1] == 1.0
    far = np.column_stack([np.arange(0.0, 10.01, 0.1) - 5.0, np.zeros(101)])
    assert walkway_entries(LAY3, far, 0, (-5.0, 0.0), band)[1] == 1.0  # 7 m > 3.5 m away
    assert walkway_entries(LAY3, np.zeros((0, 2)), 0, (0.0, 0.0), band).tolist() == [0.0, 1.0]


def test_build_observation_appends_walkway_entries():
    sectors = np.full(40, 3.5)
    obs = build_observation(LAY3, sectors, 1.0, 0.0, (0.0, 0.0), None, (1.0, 0.25))
    assert obs.shape == (LAY3.size,) and obs[-2:].tolist() == [1.0, 0.25]
    assert build_observation(LAY3, sectors, 1.0, 0.0)[-2:].tolist() == [0.0, 1.0]
    with pytest.raises(ValueError, match="walkway entries"):
        build_observation(LAY3, sectors, 1.0, 0.0, (0.0, 0.0), None, (1.0,))


def test_env_walkway_entries_are_the_runtime_function_on_its_plan():
    import sim  # noqa: F401
    from sim.env import FarmNavEnv

    demo = load_field(DEMO_FIELD)
    env = FarmNavEnv(mode="dynamic", field=demo, layout=LAY3)
    planner = GlobalPlanner(demo)
    flags = set()
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        for _ in range(120):
            obs, _, term, trunc, info = env.step(np.array([0.6, 0.0]))
            x, y, _ = info["pose"]
            tr = env._tracker
            want = walkway_entries(
                LAY3, env.global_path, tr.carrot_index, (x, y), planner.in_walkway
            )
            np.testing.assert_allclose(obs[-2:], want, atol=1e-6)
            assert env.observation_space.contains(obs)
            flags.add(float(obs[-2]))
            if term or trunc:
                break
    env.close()
    assert flags == {0.0, 1.0}


class _Recorder:
    """The heading heuristic on a v3 observation, recording what the runtime hands it."""

    layout = LAY3

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []
        self._drive = HeadingPolicy(LAY3)

    def __call__(self, obs):
        self.seen.append(np.array(obs))
        return self._drive(obs)


def test_runtime_fills_the_walkway_entries_from_its_map_and_plan():
    """A person's route runs north-south at x = 2.5 m (walkway band about 1.95-3.05 m); the
    robot starts at x = 1 m and drives a goal east across it."""
    fm = field_from_dict(
        {
            "name": "crossing",
            "size": [6.0, 3.0],
            "people": [{"waypoints": [[2.5, 0.3], [2.5, 2.7]], "speed": 0.8, "loop": False}],
        }
    )
    pol = _Recorder()
    rt = Runtime(pol, fm, RuntimeConfig(), clock=FakeClock())
    f = Feeder(rt)
    f.warmup()
    rt.set_goal(Goal("across", 4.5, START.y, "P1"), f.t)
    f.run(25.0, until=lambda o: any(s.state == "reached" for s in o.statuses))
    ww = np.array([o[-2:] for o in pol.seen])
    assert len(ww) > 50
    half = rt.planner.config.walkway_half_width_m
    first = (2.5 - half - START.x) / LAY3.walkway_range_m
    assert ww[0, 0] == 0.0 and math.isclose(ww[0, 1], first, abs_tol=0.1 / 3.5 + 1e-6)
    inside = ww[:, 0]
    # Outside, then inside the band, then out again: one crossing.
    changes = np.flatnonzero(np.diff(inside))
    assert len(changes) == 2 and inside[changes[0] + 1] == 1.0
    # Approaching the band, the distance to it shrinks.
    before = ww[: changes[0] + 1, 1]
    assert before[-1] < before[0]
