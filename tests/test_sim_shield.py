"""Training behind the shield: the onboard supervisor filters the environment's actions."""

import math

import numpy as np
from sim_fixtures import ARENA

from sim.env import FarmNavEnv

FORWARD = np.array([1.0, 0.0])


def _drive(shield: bool, start, goal, steps=200):
    env = FarmNavEnv(mode="static", field=ARENA, shield=shield, reward="progress")
    env.reset(seed=0, options={"start": start, "goal": goal})
    info = {}
    for _ in range(steps):
        _, _, term, trunc, info = env.step(FORWARD)
        if term or trunc:
            break
    pose = env.world.true_pose()
    env.close()
    return info, pose


def test_shield_stops_short_of_the_stone_the_raw_policy_hits():
    start, goal = (2.0, 2.6, math.pi / 2), (3.0, 1.0)  # facing the stone at (2, 3.2), r 0.15
    raw, _ = _drive(False, start, goal)
    assert raw["outcome"] == "collision"
    shielded, pose = _drive(True, start, goal)
    assert shielded["outcome"] in (None, "timeout")  # never touched it
    gap = math.hypot(pose.x - 2.0, pose.y - 3.2) - 0.15 - 0.105
    assert 0.0 < gap < 0.4
    terms = shielded["reward_terms"]
    assert terms["shield"] < 0.0 and 0.0 <= shielded["shield_scale"] < 1.0


def test_shield_lets_a_free_command_through_unchanged():
    info, pose = _drive(True, (2.5, 2.0, 0.0), (3.2, 2.0))
    assert info["outcome"] == "success"
    assert info["reward_terms"]["shield"] == 0.0
