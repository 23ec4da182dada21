"""People in the observation (layout v2), the supervisor's evade rule and safe episode starts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers_safety import inputs

from ugv_stack.messages import Pose2D, Twist
from ugv_stack.perception.tracker import Track
from ugv_stack.policy.card import check_layout
from ugv_stack.policy.nets import Actor, Critic, widen_observation
from ugv_stack.policy.observation import (
    DEFAULT_LAYOUT,
    PERSON_SLOT,
    build_observation,
    people_slots,
)
from ugv_stack.safety.supervisor import SafetyConfig, SafetySupervisor
from ugv_stack.safety.types import Rule

LAY2 = DEFAULT_LAYOUT.with_people(2)


def test_layout_with_people_is_version_2_and_longer():
    assert LAY2.version == 2 and LAY2.people_k == 2
    assert LAY2.size == DEFAULT_LAYOUT.size + 2 * PERSON_SLOT
    assert LAY2.people_offset == DEFAULT_LAYOUT.size
    with pytest.raises(Exception, match="version is 1 in the card"):
        check_layout({"observation": DEFAULT_LAYOUT.to_dict()}, LAY2)


def test_people_slots_nearest_first_in_the_robot_frame():
    pose = Pose2D(1.0, 1.0, math.pi / 2)  # facing +y
    pos = np.array([[1.0, 3.0], [2.0, 1.0], [9.0, 9.0]])  # 2 m ahead, 1 m right, far away
    vel = np.array([[0.0, -1.0], [0.0, 0.0], [1.0, 0.0]])
    s = people_slots(LAY2, pose, pos, vel).reshape(2, PERSON_SLOT)
    r, vn = LAY2.people_range_m, LAY2.people_v_norm
    # nearest: 1 m to the right (robot frame y = -1), standing
    np.testing.assert_allclose(s[0], [1.0, 0.0, -1.0 / r, 0.0, 0.0], atol=1e-12)
    # then 2 m straight ahead, walking at the robot (robot frame vx = -1 m/s)
    np.testing.assert_allclose(s[1], [1.0, 2.0 / r, 0.0, -1.0 / vn, 0.0], atol=1e-12)


def test_people_slots_empty_far_and_non_finite():
    pose = Pose2D(0.0, 0.0, 0.0)
    assert not people_slots(LAY2, pose, np.zeros((0, 2)), np.zeros((0, 2))).any()
    far = people_slots(LAY2, pose, np.array([[4.0, 0.0]]), np.zeros((1, 2)))
    assert not far.any()  # beyond people_range_m: the slot stays empty
    bad = people_slots(LAY2, pose, np.array([[np.nan, 0.0], [1.0, 0.0]]), np.zeros((2, 2)))
    assert bad[0] == 1.0 and bad[PERSON_SLOT] == 0.0  # the NaN track is skipped


def test_build_observation_appends_people_slots():
    sectors = np.full(40, 3.5)
    slots = people_slots(LAY2, Pose2D(0, 0, 0), np.array([[1.0, 0.0]]), np.zeros((1, 2)))
    obs = build_observation(LAY2, sectors, 1.0, 0.0, (0.0, 0.0), slots)
    assert obs.shape == (LAY2.size,) and obs.dtype == np.float32
    assert obs[LAY2.people_offset] == 1.0
    assert not build_observation(LAY2, sectors, 1.0, 0.0)[LAY2.people_offset :].any()
    with pytest.raises(ValueError, match="people-slot"):
        build_observation(LAY2, sectors, 1.0, 0.0, (0.0, 0.0), np.zeros(3))


def test_widened_networks_compute_what_the_old_ones_did():
    torch.manual_seed(0)
    n_old, n_new = DEFAULT_LAYOUT.size, LAY2.size
    actor, critic = Actor(n_old, 2, (16, 16)), Critic(n_old, 2, (16, 16))
    state = {"actor": actor.state_dict(), "critic1": critic.state_dict(), "n_updates": 3}
    wide = widen_observation(state, n_old, n_new)
    assert wide["n_updates"] == 3
    a2, c2 = Actor(n_new, 2, (16, 16)), Critic(n_new, 2, (16, 16))
    a2.load_state_dict(wide["actor"])
    c2.load_state_dict(wide["critic1"])
    obs, act = torch.rand(8, n_old), torch.rand(8, 2) * 2 - 1
    obs2 = torch.cat([obs, torch.zeros(8, n_new - n_old)], dim=1)
    assert torch.equal(actor(obs), a2(obs2))
    assert torch.allclose(critic(obs, act), c2(obs2, act), atol=1e-6)
    # The new inputs start at zero weight but do get gradients (they can learn).
    obs2[:, n_old:] = 1.0
    a2(obs2).sum().backward()
    assert a2.net[0].weight.grad[:, n_old:].abs().sum() > 0


def _walker(pos, vel, now, std=0.05):
    cov = np.diag([std**2, std**2, 0.01, 0.01])
    return Track(1, np.array(pos, float), np.array(vel, float), cov, True, 2.0, now, 10, now)


NOW = 10.0


def test_evade_lets_the_robot_leave_the_path_of_a_person_walking_at_it():
    """The robot faces +y; a person 2.5 m away on its x axis walks straight at it at 1 m/s."""
    sup = SafetySupervisor()
    pose = Pose2D(0.0, 0.0, math.pi / 2)
    person = _walker((2.5, 0.0), (-1.0, 0.0), NOW)
    inp = inputs(now=NOW, pose=pose, people=[person])
    stand, _ = sup.person_gap(0.0, 0.0, pose, [person], NOW, horizon=3.0)
    assert stand < 0.0  # standing still, it would be walked into
    # Turning on the spot does not help: refused, a protective stop ...
    d = sup.decide(Twist(0.0, 2.0, NOW), inp, NOW)
    assert d.scale == 0.0 and d.rule == Rule.PERSON
    # ... driving straight out of the person's way is an evasion, let through and reported.
    d = sup.decide(Twist(0.22, 0.0, NOW), inp, NOW)
    assert d.scale == 1.0 and any(e.rule == Rule.EVADE for e in d.events)
    # Switched off, the same command is a protective stop (the letter: stop).
    off = SafetySupervisor(SafetyConfig(evade=False))
    assert off.decide(Twist(0.22, 0.0, NOW), inp, NOW).scale == 0.0


def test_no_evasion_when_standing_still_is_safe():
    """A person walking past 1.2 m to the side: moving closer is refused, not an evasion."""
    sup = SafetySupervisor()
    person = _walker((0.5, 1.0), (0.0, 0.0), NOW)
    inp = inputs(now=NOW, people=[person])
    pred = sup.predict_people([person], NOW, 3.0)
    assert not sup.evades(0.22, 2.0, Pose2D(0, 0, 0), pred)
    assert sup.decide(Twist(0.22, 2.0, NOW), inp, NOW).scale == 0.0


def test_no_evasion_for_a_person_predicted_to_pass_clear_of_the_standing_robot():
    """A person walks past on a line whose mean prediction leaves 0.2 m between body and
    footprint: inside the 0.3 m uncertainty margin, but clear of the standing robot by more
    than ``evade_below`` (-0.15 m), so the robot stands. With the margin's edge as the trigger
    (``evade_below`` 0) it would drive off, closer to someone who was going to miss it."""
    pose = Pose2D(0.0, 0.0, math.pi / 2)  # facing +y, away from the person's line
    cfg = SafetyConfig()
    lateral = cfg.footprint_radius + cfg.person_radius + 0.2
    person = _walker((2.5, -lateral), (-1.0, 0.0), NOW)
    sup = SafetySupervisor()
    pred = sup.predict_people([person], NOW, cfg.evade_horizon)
    stand, _ = sup.gap_from(pred, 0.0, 0.0, pose, cfg.evade_horizon)
    assert cfg.evade_below < stand < 0.0  # inside the margin, but not predicted to hit
    assert not sup.evades(0.22, 0.0, pose, pred)
    eager = SafetySupervisor(SafetyConfig(evade_below=0.0))
    assert eager.evades(0.22, 0.0, pose, eager.predict_people([person], NOW, cfg.evade_horizon))
    # Walking straight at the robot's side instead, the same drive is an evasion.
    hit = _walker((2.5, 0.0), (-1.0, 0.0), NOW)
    assert sup.evades(0.22, 0.0, pose, sup.predict_people([hit], NOW, cfg.evade_horizon))


def test_evade_config_is_checked():
    with pytest.raises(ValueError, match="evade_horizon"):
        SafetyConfig(evade_horizon=-1.0)
    with pytest.raises(ValueError, match="evade"):
        SafetyConfig(evade="yes")


def test_episodes_do_not_start_with_a_person_about_to_walk_into_the_robot():
    from sim.world import START_CLEAR_M, START_CLEAR_S, FarmWorld
    from ugv_stack.field import field_from_dict

    fm = field_from_dict(
        {
            "name": "lane",
            "size": [10.0, 3.0],
            "people": [{"waypoints": [[0.5, 1.5], [9.5, 1.5]], "speed": 1.2, "loop": False}],
        }
    )
    start = Pose2D(2.0, 1.5, 0.0)  # on the person's line
    w = FarmWorld(fm, seed=0, mode="dynamic")
    try:
        for seed in range(15):
            w.reset(start, seed=seed)
            clear = w.walkers.min_clearance((start.x, start.y), START_CLEAR_S)
            assert clear >= START_CLEAR_M
    finally:
        w.close()


def _lane_world():
    from sim.world import FarmWorld
    from ugv_stack.field import field_from_dict

    fm = field_from_dict(
        {
            "name": "lane",
            "size": [10.0, 3.0],
            "people": [{"waypoints": [[0.5, 1.5], [9.5, 1.5]], "speed": 1.2, "loop": False}],
        }
    )
    return FarmWorld(fm, seed=0, mode="dynamic")


def test_encounter_episodes_send_a_person_into_the_parked_robot_after_a_clear_start():
    from sim.world import ENCOUNTER_M, ENCOUNTER_S, START_CLEAR_M, START_CLEAR_S

    start = Pose2D(2.0, 1.5, 0.0)  # on the person's line: an encounter is always possible
    w = _lane_world()
    try:
        for seed in range(10):
            w.reset(start, seed=seed, encounter=True)
            assert w.encounter
            xy = (start.x, start.y)
            assert w.walkers.min_clearance(xy, START_CLEAR_S) >= START_CLEAR_M
            assert w.walkers.min_clearance(xy, ENCOUNTER_S) < ENCOUNTER_M
        w.reset(Pose2D(2.0, 0.3, 0.0), seed=0, encounter=True)  # 0.95 m beside the line
        assert not w.encounter  # no placement can make one: drawn as usual
    finally:
        w.close()


def test_route_encounters_send_a_person_into_the_robot_driving_its_route():
    from sim.world import ENCOUNTER_DT, ROUTE_ENCOUNTER_M, START_CLEAR_M, START_CLEAR_S

    start = Pose2D(2.0, 0.4, 0.0)  # 0.85 m beside the person's line, crossing it at 0.2 m/s
    t = np.arange(0.0, 15.0, ENCOUNTER_DT)
    route = np.column_stack([np.full_like(t, 2.0), np.minimum(0.4 + 0.2 * t, 2.8)])
    w = _lane_world()
    try:
        for seed in range(6):
            w.reset(start, seed=seed, encounter=True, route=route)
            assert w.encounter
            assert w.walkers.min_clearance((start.x, start.y), START_CLEAR_S) >= START_CLEAR_M
            q = np.array([w.walkers.positions(float(x)) for x in t])  # (T, k, 2), one by one
            d = np.hypot(q[..., 0] - route[:, None, 0], q[..., 1] - route[:, None, 1])
            brute = float((d - w.walkers.radii).min())
            assert w.walkers.route_clearance(route, ENCOUNTER_DT) == pytest.approx(brute)
            assert brute < ROUTE_ENCOUNTER_M
    finally:
        w.close()


def test_encounters_off_draw_exactly_as_before():
    """``encounter_prob`` 0 makes no extra draw: the same seeds give the same episodes."""
    from sim.env import FarmNavEnv

    a = FarmNavEnv(mode="dynamic", reward="progress")
    b = FarmNavEnv(mode="dynamic", reward="progress", encounter_prob=0.0)
    for seed in (3, 4):
        oa, ia = a.reset(seed=seed)
        ob, ib = b.reset(seed=seed)
        assert np.array_equal(oa, ob) and ia["pose"] == ib["pose"] and not ia["encounter"]
        assert np.array_equal(a.world.people_positions(), b.world.people_positions())
    a.close()
    b.close()


def test_an_encounter_episode_ends_in_a_person_contact_if_the_robot_stays_parked():
    from sim.env import FarmNavEnv
    from ugv_stack.policy.train import TRAIN_FIELD_SEEDS

    env = FarmNavEnv(
        mode="dynamic", field_seeds=TRAIN_FIELD_SEEDS, reward="progress", encounter_prob=1.0
    )
    seen = 0
    for seed in range(40):
        _, info = env.reset(seed=seed)
        if not info["encounter"]:
            continue
        seen += 1
        for _ in range(int(11.0 / 0.1)):  # the encounter comes within 10 s
            _, _, term, trunc, info = env.step(np.array([-1.0, 0.0], np.float32))  # v = 0
            if term or trunc:
                break
        assert info["outcome"] == "person_contact"
        if seen == 3:
            break
    assert seen == 3
    env.close()
    with pytest.raises(ValueError, match="encounter_prob"):
        FarmNavEnv(mode="static", encounter_prob=0.5)
    with pytest.raises(ValueError, match="encounter_prob"):
        FarmNavEnv(mode="dynamic", encounter_prob=1.5)
    with pytest.raises(ValueError, match="encounter_route"):
        FarmNavEnv(mode="dynamic", encounter_route=True)
    env = FarmNavEnv(
        mode="dynamic",
        field_seeds=TRAIN_FIELD_SEEDS,
        reward="progress",
        encounter_prob=1.0,
        encounter_route=True,
    )
    got = [env.reset(seed=seed)[1]["encounter"] for seed in range(12)]
    assert any(got)  # some starts and routes allow one (about a quarter on training fields)
    env.close()


def test_gaps_from_matches_gap_from_for_every_command():
    sup = SafetySupervisor()
    pose = Pose2D(0.3, -0.2, 0.7)
    people = [_walker((2.0, 0.5), (-0.8, 0.1), NOW), _walker((-1.0, 1.0), (0.3, -0.6), NOW)]
    pred = sup.predict_people(people, NOW, 3.0)
    cmds = [(v, w) for v in (0.22, 0.0, -0.15) for w in (0.0, 1e-8, 0.5, -2.0)]
    for h in (None, 3.0):
        got = sup.gaps_from(pred, cmds, pose, h)
        want = [sup.gap_from(pred, v, w, pose, h)[0] for v, w in cmds]
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.all(np.isinf(sup.gaps_from(None, cmds, pose)))
