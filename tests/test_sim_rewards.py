"""The paper's reward table term by term, on constructed states and inside the env."""

import math

import numpy as np
import pytest
from sim_fixtures import ARENA

from sim.env import FarmNavEnv
from sim.lidar import LidarConfig
from sim.rewards import REWARDS, StepState, get_reward, paper


def _state(**kw):
    base = dict(
        goal_angle=0.0,
        action=(1.0, 0.0),
        v=0.22,
        d=1.0,
        d_prev=1.0,
        d0=1.0,
        min_range=3.5,
        outcome=None,
    )
    base.update(kw)
    return StepState(**base)


def test_each_paper_term_matches_the_table():
    t = paper(_state(goal_angle=-0.5, action=(0.0, 0.5), v=0.11, d=2.0, d0=4.0, min_range=0.2))
    assert t["yaw"] == -0.5
    assert t["angular"] == -0.25
    assert math.isclose(t["distance"], 2 * 4.0 / (4.0 + 2.0) - 1)
    assert t["obstacle"] == -20.0
    assert math.isclose(t["linear"], -(((0.22 - 0.11) * 10) ** 2))
    assert t["step"] == -1.0
    assert t["success"] == 0.0 and t["failure"] == 0.0
    assert paper(_state(min_range=0.22))["obstacle"] == 0.0
    assert paper(_state(d=0.0, d0=3.0))["distance"] == 1.0
    assert paper(_state(d=3.0, d0=3.0))["distance"] == 0.0
    assert paper(_state(v=0.22))["linear"] == 0.0
    assert paper(_state(outcome="success"))["success"] == 2500.0
    for failure in ("collision", "crop_contact", "person_contact"):
        assert paper(_state(outcome=failure))["failure"] == -2000.0
    assert paper(_state(outcome="timeout"))["failure"] == 0.0  # no terminal penalty


def test_registry_by_name():
    assert set(REWARDS) >= {"paper", "progress"}
    prog = get_reward("progress")(_state(d_prev=1.0, d=0.9))
    assert math.isclose(prog["progress"], 1.0)
    with pytest.raises(ValueError, match="unknown reward 'nope'.*paper"):
        get_reward("nope")
    with pytest.raises(ValueError, match="unknown reward"):
        FarmNavEnv(reward="nope")


def test_env_reports_the_terms_of_the_state_it_was_in():
    env = FarmNavEnv(mode="static", field=ARENA, lidar=LidarConfig(noise_std=0.0))
    obs, info = env.reset(seed=0, options={"start": (1.5, 2.0, 0.3), "goal": (3.3, 2.0)})
    d0 = info["remaining_path_m"]
    action = np.array([0.0, -0.4])
    obs, r, term, trunc, info = env.step(action)
    t = info["reward_terms"]
    x, y, yaw = info["pose"]
    sx, sy = info["subgoal"]
    ang = math.atan2(
        math.sin(math.atan2(sy - y, sx - x) - yaw), math.cos(math.atan2(sy - y, sx - x) - yaw)
    )
    assert math.isclose(t["yaw"], -abs(ang), abs_tol=1e-9)
    assert math.isclose(t["angular"], -0.16)
    assert math.isclose(t["linear"], -(((0.22 - 0.11) * 10) ** 2))
    d = info["remaining_path_m"]
    assert d < d0 and math.isclose(t["distance"], 2 * d0 / (d0 + d) - 1)
    assert t["obstacle"] == 0.0 and t["step"] == -1.0
    assert math.isclose(r, sum(t.values()))
    env.close()


def test_obstacle_term_below_0_22_m():
    env = FarmNavEnv(mode="static", field=ARENA, lidar=LidarConfig(noise_std=0.0))
    # LiDAR 0.032 m behind the centre: a plant surface 0.15 m ahead of the scan is < 0.22 m.
    env.reset(seed=0, options={"start": (4.0 - 0.08 - 0.15 + 0.032, 2.0, 0.0), "goal": (3.3, 1.0)})
    obs, r, term, trunc, info = env.step(np.array([-1.0, 0.0]))
    assert info["reward_terms"]["obstacle"] == -20.0
    assert obs[:40].min() < 0.22 / 3.5
    env.close()
