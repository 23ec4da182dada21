"""Each episode outcome from a constructed situation; contacts are physical contacts."""

import math

import numpy as np
import pytest
from sim_fixtures import ARENA

from sim.env import FarmNavEnv

FORWARD = np.array([1.0, 0.0])  # v = 0.22 m/s, w = 0
STOP = np.array([-1.0, 0.0])  # v = 0
SPIN = np.array([-1.0, 1.0])  # turn in place at 2 rad/s


def _run(mode, start, goal, action, max_steps=2000):
    env = FarmNavEnv(mode=mode, field=ARENA)
    obs, info = env.reset(seed=0, options={"start": start, "goal": goal})
    for _ in range(max_steps):
        obs, r, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    env.close()
    return terminated, truncated, r, info


@pytest.mark.parametrize(
    "name,mode,start,goal,action,outcome,kind",
    [
        ("success", "static", (2.5, 2.0, 0.0), (3.2, 2.0), FORWARD, "success", None),
        ("plant", "static", (3.6, 2.05, 0.0), (2.0, 1.0), FORWARD, "crop_contact", "plant"),
        ("stone", "static", (2.0, 2.6, math.pi / 2), (3.0, 1.0), FORWARD, "collision", "stone"),
        ("fence", "static", (5.0, 0.5, -math.pi / 2), (5.0, 2.0), FORWARD, "collision", "fence"),
        ("person", "dynamic", (1.0, 2.0, 0.0), (2.5, 2.0), STOP, "person_contact", "person"),
    ],
)
def test_outcome_from_constructed_situation(name, mode, start, goal, action, outcome, kind):
    terminated, truncated, r, info = _run(mode, start, goal, action)
    assert terminated and not truncated
    assert info["outcome"] == outcome
    assert info["is_success"] == (outcome == "success")
    terms = info["reward_terms"]
    if outcome == "success":
        assert terms["success"] == 2500.0 and terms["failure"] == 0.0
        x, y, _ = info["pose"]
        assert math.hypot(x - goal[0], y - goal[1]) <= 0.20
    else:
        assert terms["failure"] == -2000.0 and terms["success"] == 0.0
        assert info["contacts"][0] == kind


def test_timeout_truncates():
    terminated, truncated, r, info = _run("static", (2.5, 1.0, 0.0), (2.5, 2.0), SPIN)
    assert truncated and not terminated
    assert info["outcome"] == "timeout"
    limit_s = 2.5 * info["path_length_m"] / 0.22 + 20.0
    assert abs(info["time_s"] - limit_s) <= 0.1 + 1e-9
    assert info["reward_terms"]["failure"] == 0.0 and info["reward_terms"]["success"] == 0.0


def test_robot_is_driven_not_teleported():
    # Full speed from rest: the wheels are slewed and torque-limited, so the first step is slow.
    env = FarmNavEnv(mode="static", field=ARENA)
    env.reset(seed=0, options={"start": (1.0, 1.0, 0.0), "goal": (3.0, 1.0)})
    x0 = env.world.true_pose().x
    env.step(FORWARD)
    first = env.world.true_pose().x - x0
    for _ in range(9):
        env.step(FORWARD)
    v, w = env.world.true_twist()
    assert first < 0.5 * 0.022  # accelerating at about 1 m/s^2, not 0.22 m/s at once
    assert abs(v - 0.22) < 0.005 and abs(w) < 0.01
    env.close()


def test_contact_is_physical_not_a_distance_guess():
    # Driving along the row with the wheel 3 cm from the plants is not a contact, although the
    # robot's centre is closer to them (0.12 m) than its bounding circle (0.125 m).
    terminated, truncated, r, info = _run(
        "static", (4.0 - 0.08 - 0.03 - 0.089, 0.4, math.pi / 2), (3.6, 3.6), FORWARD, 60
    )
    assert info["outcome"] is None or info["outcome"] == "timeout"
    assert info["contacts"] == []
