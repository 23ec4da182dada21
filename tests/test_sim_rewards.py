"""The paper's reward table term by term, on constructed states and inside the env."""

import math

import numpy as np
import pytest
from sim_fixtures import ARENA

from sim.env import FarmNavEnv
from sim.lidar import LidarConfig
from sim.people import predicted_clearance
from sim.rewards import (
    ANTICIPATE_M,
    CAUTIOUS_PERSON_PENALTY,
    REWARDS,
    StepState,
    anticipate,
    cautious,
    get_reward,
    paper,
    progress,
)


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


def test_predicted_clearance_follows_the_arc_and_straight_walkers():
    radii = np.array([0.2])
    # A person 2 m ahead walking at the robot at 0.5 m/s; the robot drives at 0.2 m/s:
    # they meet after 2 / 0.7 s, beyond a 2 s horizon: 2 - 0.7 * 2 - 0.2 = 0.4 m left.
    d = predicted_clearance((0.0, 0.0, 0.0), (0.2, 0.0), [[2.0, 0.0]], [[-0.5, 0.0]], radii)
    assert math.isclose(d, 0.4, abs_tol=1e-9)
    # Turning away on a quarter circle of radius 0.1 m keeps the robot near the start.
    d_turn = predicted_clearance(
        (0.0, 0.0, 0.0), (0.1, 1.0), [[2.0, 0.0]], [[-0.5, 0.0]], radii, horizon_s=1.0
    )
    x, y = 0.1 * math.sin(1.0), 0.1 * (1 - math.cos(1.0))
    assert math.isclose(d_turn, math.hypot(1.5 - x, y) - 0.2, abs_tol=1e-9)
    # A person crossing the robot's way from the side meets it; one walking away does not.
    cross = predicted_clearance((0.0, 0.0, 0.0), (0.2, 0.0), [[0.3, -1.0]], [[0.0, 1.0]], radii)
    away = predicted_clearance((0.0, 0.0, 0.0), (0.2, 0.0), [[0.3, -1.0]], [[0.0, -1.0]], radii)
    assert cross < 0.0 < 0.8 < away
    assert predicted_clearance((0, 0, 0), (0.2, 0.0), np.zeros((0, 2)), np.zeros((0, 2)), []) == (
        math.inf
    )


def test_anticipate_is_progress_plus_the_look_ahead_price():
    far = _state(person_clearance=2.0, predicted_person_clearance=2.0)
    assert anticipate(far) == {**progress(far), "anticipate": 0.0}
    half = anticipate(_state(predicted_person_clearance=ANTICIPATE_M / 2))["anticipate"]
    assert math.isclose(half, -0.25)
    assert anticipate(_state(predicted_person_clearance=-0.1))["anticipate"] < -0.5
    assert get_reward("anticipate") is anticipate


def test_cautious_prices_only_a_person_contact_higher():
    for outcome in (None, "success", "collision", "crop_contact", "timeout"):
        assert cautious(_state(outcome=outcome)) == progress(_state(outcome=outcome))
    hit = cautious(_state(outcome="person_contact"))
    base = progress(_state(outcome="person_contact"))
    assert hit["failure"] == -CAUTIOUS_PERSON_PENALTY < base["failure"]
    assert {k: v for k, v in hit.items() if k != "failure"} == {
        k: v for k, v in base.items() if k != "failure"
    }
    assert get_reward("cautious") is cautious


def test_env_prices_driving_into_a_walker():
    """The env's look-ahead term is the predicted clearance of the true walkers after the step;
    driving east across the arena's walker (x = 1 m, 1 m/s north-south) gets priced."""
    env = FarmNavEnv(mode="dynamic", reward="anticipate", field=ARENA, randomize=None)
    env.reset(seed=0, options={"start": (0.4, 2.0, 0.0), "goal": (3.3, 2.0)})
    seen = []
    for _ in range(30):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0]))
        w, pose = env.world, env.world.true_pose()
        expect = predicted_clearance(
            (pose.x, pose.y, pose.yaw),
            (0.22, 0.0),
            w.people_positions(),
            w.people_velocities(),
            w.walkers.radii,
        )
        t = info["reward_terms"]
        assert math.isclose(t["anticipate"], -0.5 * max(0.0, ANTICIPATE_M - expect) / ANTICIPATE_M)
        assert math.isclose(r, sum(t.values()))
        seen.append(t["anticipate"])
        if term or trunc:
            break
    env.close()
    assert min(seen) < -0.1
