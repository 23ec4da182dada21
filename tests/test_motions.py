"""Motion entries (observation layout 6): the motions' geometry, their clearances to people and
plants, the teacher's choice among them, the layout and its card check, and the simulator and
the runtime filling them the same way."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sim_fixtures import drive_across_the_walker, runtime_view

from ugv_stack.errors import ModelError
from ugv_stack.policy.card import check_layout, runtime_layout
from ugv_stack.policy.distill import student_layout, teacher_action
from ugv_stack.policy.heuristic import HeadingPolicy
from ugv_stack.policy.motions import (
    CONTACT_NORM_S,
    FIRST_COMMANDS,
    MOTION_ENTRIES,
    MOTION_HORIZON_S,
    MOTION_RADIUS_M,
    MOTIONS,
    ROBOT_FRAME_PATHS,
    arc_path,
    best_motion,
    command_contact,
    contact_entries,
    contact_times,
    motion_contacts,
    motion_entries,
    motion_observation,
    motion_paths,
    motion_rule,
)
from ugv_stack.policy.observation import DEFAULT_LAYOUT, ObservationLayout, build_observation

LAY5 = DEFAULT_LAYOUT.with_walkway().with_conflict(True, walkways=True)
LAY6 = LAY5.with_motions()
LAY7 = LAY6.with_motion_contacts()
STRAIGHT = MOTIONS.index((0.0, 0.0, 0.22, 0.0))
STAND = MOTIONS.index((0.0, 0.0, 0.0, 0.0))


def test_the_motions_drive_as_a_unicycle_would():
    end = ROBOT_FRAME_PATHS[:, -1]
    np.testing.assert_allclose(end[STRAIGHT], [0.22 * MOTION_HORIZON_S, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(end[STAND], [0.0, 0.0, 0.0])
    arc = MOTIONS.index((0.0, 0.0, 0.22, 1.0))  # radius 0.22 m about (0, 0.22)
    r = np.hypot(ROBOT_FRAME_PATHS[arc, :, 0], ROBOT_FRAME_PATHS[arc, :, 1] - 0.22)
    np.testing.assert_allclose(r, 0.22, atol=1e-12)
    turn = MOTIONS.index((0.8, 2.0, 0.22, 0.0))  # 1.6 rad in place, then 2.2 s straight
    np.testing.assert_allclose(
        end[turn], [0.22 * 2.2 * math.cos(1.6), 0.22 * 2.2 * math.sin(1.6), 1.6], atol=1e-12
    )
    assert FIRST_COMMANDS[turn].tolist() == [0.0, 2.0]
    assert FIRST_COMMANDS[arc].tolist() == [0.22, 1.0]
    # From a pose: rotated and moved there (facing +y, straight on goes north).
    p = motion_paths((2.0, 3.0, math.pi / 2))
    np.testing.assert_allclose(p[STRAIGHT, -1], [2.0, 3.0 + 0.66], atol=1e-12)


def test_a_person_ahead_makes_driving_on_the_worst_motion_and_turning_away_clearer():
    pose = (1.0, 1.0, 0.0)
    nobody = motion_entries(pose, np.zeros((0, 2)), np.zeros((0, 2)), 3.5, 1.0)
    assert nobody.tolist() == [1.0] * MOTION_ENTRIES
    # Someone standing 1.2 m ahead: straight on comes to 1.2 - 0.66 m (centres).
    e = motion_entries(pose, [[2.2, 1.0]], [[0.0, 0.0]], 3.5, 1.0)
    assert e[STRAIGHT] == pytest.approx(1.2 - 0.66 - MOTION_RADIUS_M, abs=1e-9)
    assert e[STAND] == pytest.approx(1.2 - MOTION_RADIUS_M, abs=1e-9)
    away = MOTIONS.index((1.6, 2.0, 0.22, 0.0))  # turn 3.2 rad, then drive back
    assert e[away] == e[STAND] > e[STRAIGHT]  # nothing is clearer than where the robot is
    # Beyond the people range, nobody is seen; entries are normalised and clipped.
    assert motion_entries(pose, [[5.0, 1.0]], [[0.0, 0.0]], 3.5, 1.0).min() == 1.0
    assert motion_entries(pose, [[2.2, 1.0]], [[0.0, 0.0]], 3.5, 0.5)[STAND] == 1.0
    # A walker coming at 0.8 m/s from 3 m ahead: driving on meets them, standing lets them
    # come to 0.6 m (centres), turning back (3.2 rad) keeps about 0.9 m.
    e = motion_entries(pose, [[4.0, 1.0]], [[-0.8, 0.0]], 3.5, 1.0)
    assert e[STRAIGHT] == 0.0
    assert e[STAND] == pytest.approx(0.6 - MOTION_RADIUS_M, abs=1e-9)
    back = (1.0 + 0.308 * math.cos(3.2) - 1.6, 0.308 * math.sin(3.2))
    assert e[away] == pytest.approx(math.hypot(*back) - MOTION_RADIUS_M, abs=1e-9)


def test_a_motion_into_a_plant_is_no_way_out():
    def wall_ahead(x, y):  # a row of plants 0.3 m in front of the robot at x = 1
        return np.where(np.asarray(x) > 1.2, 0.0, 1.0)

    e = motion_entries((1.0, 1.0, 0.0), [[1.0, 3.0]], [[0.0, 0.0]], 3.5, 1.0, None, wall_ahead)
    assert e[STRAIGHT] == 0.0
    assert e[STAND] > 0.0
    back = MOTIONS.index((1.6, 2.0, 0.22, 0.0))
    assert e[back] > 0.0


def test_the_walkway_prediction_counts_where_it_is_closer():
    # A walker at (3, 1) heading north whose walkway turns west at (3, 2): the straight line
    # passes the robot (at (1, 2) facing east) far off; the walkway brings the walker to it.
    def along(p, v, t):
        s = np.hypot(*v) * np.asarray(t)
        up = np.minimum(s, 1.0)
        return np.stack([p[0] - np.maximum(s - 1.0, 0.0), p[1] + up], axis=1)

    pose = (1.0, 2.0, 0.0)
    straight = motion_entries(pose, [[3.0, 1.0]], [[0.0, 1.0]], 3.5, 1.0)
    both = motion_entries(pose, [[3.0, 1.0]], [[0.0, 1.0]], 3.5, 1.0, along)
    assert (both <= straight).all() and both[STAND] < straight[STAND]


def test_best_motion_takes_the_clearest_then_the_one_towards_the_subgoal():
    e = np.full(MOTION_ENTRIES, 0.9)
    k, c = best_motion(e, (1.0, 0.0), 0.5)
    assert k == STRAIGHT and c == pytest.approx(0.9)
    k, _ = best_motion(e, (0.0, 1.0), 0.5)  # sub-goal to the left: a motion that turns left
    assert ROBOT_FRAME_PATHS[k, -1, 1] > 0.3
    e[:] = 0.1
    e[STAND] = 0.3  # all others run into someone: stand, whatever the sub-goal
    assert best_motion(e, (1.0, 0.0), 0.5) == (STAND, pytest.approx(0.3))


def test_layout_six_adds_the_motion_entries_after_the_conflict_entries():
    assert LAY6.version == 6 and LAY6.motions
    assert LAY6.size == LAY5.size + MOTION_ENTRIES and LAY6.motion_offset == LAY5.size
    assert LAY6.with_motions(False) == LAY5
    assert LAY6.with_people(2).version == 6 and LAY6.with_people(2).size == LAY6.size + 10
    check_layout({"observation": LAY6.to_dict()}, runtime_layout(LAY6))
    with pytest.raises(ModelError, match="motions needs the conflict entries"):
        runtime_layout(DEFAULT_LAYOUT.with_motions())
    with pytest.raises(ModelError, match="motions must be true or false"):
        runtime_layout(ObservationLayout(**{**LAY6.to_dict(), "motions": "yes"}))
    with pytest.raises(
        ModelError, match="mismatch: version is 6 in the card, the runtime produces 5"
    ):
        check_layout({"observation": LAY6.to_dict()}, LAY5)
    obs = build_observation(LAY6, np.ones(40), 1.0, 0.0, conflict=(0.5, 0.5))
    assert (
        obs.shape == (LAY6.size,) and obs[LAY6.motion_offset :].tolist() == [1.0] * MOTION_ENTRIES
    )
    with pytest.raises(ValueError, match=f"expected {MOTION_ENTRIES} motion entries"):
        build_observation(LAY6, np.ones(40), 1.0, 0.0, motions=np.ones(3))
    assert student_layout(DEFAULT_LAYOUT, motions=True) == LAY6


def test_layout_seven_signs_the_motion_entries_and_adds_their_contact_times():
    assert LAY7.version == 7 and LAY7.motions and LAY7.motion_contacts
    assert LAY7.size == LAY6.size + MOTION_ENTRIES and LAY7.contact_offset == LAY6.size
    assert LAY7.with_motion_contacts(False) == LAY6 and LAY7.with_motions(False) == LAY5
    assert LAY5.with_motion_contacts() == LAY7  # the motion entries come with them
    assert LAY7.with_people(2).version == 7
    check_layout({"observation": LAY7.to_dict()}, runtime_layout(LAY7))
    with pytest.raises(ModelError, match="motion_contacts needs the motion entries"):
        runtime_layout(ObservationLayout(**{**LAY5.to_dict(), "motion_contacts": True}))
    with pytest.raises(ModelError, match="motion_contacts must be true or false"):
        runtime_layout(ObservationLayout(**{**LAY7.to_dict(), "motion_contacts": 1}))
    with pytest.raises(ModelError, match="version is 7 in the card, the runtime produces 6"):
        check_layout({"observation": LAY7.to_dict()}, LAY6)
    # Signed motion entries in [-1, 1], contact entries in [0, 1]; None: nobody, no contact.
    m = np.linspace(-2.0, 2.0, MOTION_ENTRIES)
    obs = build_observation(LAY7, np.ones(40), 1.0, 0.0, motions=m)
    mo = obs[LAY7.motion_offset : LAY7.contact_offset]
    assert mo.min() == -1.0 and mo.max() == 1.0 and (mo < 0).sum() == (m < 0).sum()
    assert obs[LAY7.contact_offset :].tolist() == [1.0] * MOTION_ENTRIES
    assert (
        build_observation(LAY6, np.ones(40), 1.0, 0.0, motions=m)[LAY6.motion_offset :].min() == 0
    )
    with pytest.raises(ValueError, match=f"expected {MOTION_ENTRIES} contact entries"):
        build_observation(LAY7, np.ones(40), 1.0, 0.0, contacts=np.ones(3))
    assert student_layout(DEFAULT_LAYOUT, motions=True, contacts=True) == LAY7
    # Contact times survive the float32 observation on the prediction's 0.2 s steps.
    t = np.append(0.2 * np.array([0, 1, 7, 15]), math.inf)  # as motion_contacts makes them
    e = contact_entries(t).astype(np.float32)
    assert e[-1] == 1.0 and e[3] == pytest.approx(3.0 / CONTACT_NORM_S) and e[3] < 1.0
    np.testing.assert_array_equal(contact_times(e), t)


def test_motion_observation_is_the_entries_of_either_layout():
    pose, walker, vel = (1.0, 1.0, 0.0), [[3.0, 1.0]], [[-1.0, 0.0]]
    e6, none = motion_observation(pose, walker, vel, 3.5, 1.0, None, None, False)
    assert none is None
    np.testing.assert_array_equal(e6, motion_entries(pose, walker, vel, 3.5, 1.0))
    e7, c7 = motion_observation(pose, walker, vel, 3.5, 1.0, None, None, True)
    clear, tc = motion_contacts(pose, walker, vel, 3.5)
    np.testing.assert_array_equal(np.clip(e7, 0.0, 1.0), e6)
    np.testing.assert_allclose(e7, np.clip(clear, -1.0, 1.0))
    np.testing.assert_array_equal(contact_times(c7), tc)
    assert (e7 < 0).any()  # the walker is close enough for overlaps to show


def _obs6(drive_m: float, motions_m: np.ndarray, goal=(1.0, 0.0)) -> np.ndarray:
    o = np.zeros(LAY6.size, np.float32)
    o[40], o[41] = goal[0] / 3.5, goal[1] / math.pi
    o[LAY6.conflict_offset : LAY6.conflict_offset + 2] = (drive_m, 0.5)
    o[LAY6.motion_offset :] = motions_m
    return o


def test_the_motion_teacher_keeps_the_policy_unless_the_path_is_not_clear_and_a_motion_is():
    go = np.array([0.8, -0.2], np.float32)
    e = np.full(MOTION_ENTRIES, 0.05, np.float32)
    turn = MOTIONS.index((0.8, 2.0, 0.22, 0.0))
    e[turn] = 0.6
    a, over = teacher_action(_obs6(0.5, e), go, LAY6, 0.3)  # the path is clear
    assert not over and a.tolist() == go.tolist()
    a, over = teacher_action(_obs6(0.1, e), go, LAY6, 0.3)  # not clear: turn away, in place
    assert over and a.tolist() == [-1.0, 1.0]
    e[turn] = 0.08
    a, over = teacher_action(_obs6(0.1, e), go, LAY6, 0.3)  # nothing clearer than the path
    assert not over and a.tolist() == go.tolist()


def test_the_layout_seven_teacher_applies_the_latest_contact_rule_from_the_observation():
    go = np.array([0.8, -0.2], np.float32)
    turn = MOTIONS.index((0.8, 2.0, 0.22, 0.0))
    clear = np.full(MOTION_ENTRIES, -0.2)
    tc = np.full(MOTION_ENTRIES, 1.0)
    tc[turn] = 2.4
    o = np.zeros(LAY7.size, np.float32)
    o[40], o[41] = 1.0 / 3.5, 0.0
    o[LAY7.conflict_offset : LAY7.conflict_offset + 2] = (0.1, 0.5)
    o[LAY7.motion_offset : LAY7.contact_offset] = clear
    o[LAY7.contact_offset :] = contact_entries(tc)
    want = motion_rule(0.1, clear, (1.0, 0.0), 0.3, 0.5, -0.3, tc, 1.0)
    assert want == turn
    a, over = teacher_action(o, go, LAY7, 0.3, 0.5, -0.3, 1.0)
    assert over and a.tolist() == [-1.0, 1.0]  # the turn in place, as the rule says
    # The command touches later than any motion: kept. Without its contact time: the plain
    # rule on the same entries (which all tie at or below 0 and so keep the command too).
    assert teacher_action(o, go, LAY7, 0.3, 0.5, -0.3, 2.8) == (pytest.approx(go), False)
    a, over = teacher_action(o, go, LAY7, 0.3, 0.5, -0.3, None)
    assert over == (motion_rule(0.1, clear, (1.0, 0.0), 0.3, 0.5, -0.3) is not None)


def test_a_held_command_is_predicted_as_the_motion_of_the_same_arc():
    pose = (1.0, 2.0, 0.7)
    people = ([[2.5, 2.6], [0.2, 3.0]], [[-0.6, 0.1], [0.5, -0.4]])
    for k, (ts, _, v, w) in enumerate(MOTIONS):
        if ts:  # turns in place then straight are not one held command
            continue
        np.testing.assert_allclose(arc_path(pose, v, w), motion_paths(pose)[k], atol=1e-12)
        e = motion_entries(pose, *people, 3.5, 1000.0)[k] * 1000.0
        c = command_contact(pose, v, w, *people, 3.5)[0]
        assert max(c, 0.0) == pytest.approx(e, abs=1e-9)
    assert command_contact(pose, 0.2, 0.0, [[9.0, 9.0]], [[0.0, 0.0]], 3.5)[0] == math.inf


def test_the_growth_margin_takes_growth_times_t_off_each_predicted_clearance():
    pose = (1.0, 1.0, 0.0)
    # Standing, a person standing 1.2 m ahead: closest at every t, so the margin's largest
    # (growth * 3 s) counts; a walker coming at 0.8 m/s is closest at the horizon too.
    e = motion_entries(pose, [[2.2, 1.0]], [[0.0, 0.0]], 3.5, 1.0, growth_mps=0.1)
    assert e[STAND] == pytest.approx(1.2 - 0.3 - MOTION_RADIUS_M, abs=1e-9)
    c = command_contact(pose, 0.0, 0.0, [[4.0, 1.0]], [[-0.8, 0.0]], 3.5, growth_mps=0.1)[0]
    assert c == pytest.approx(0.6 - 0.3 - MOTION_RADIUS_M, abs=1e-9)
    # Zero growth is the observation's entries exactly.
    np.testing.assert_array_equal(
        motion_entries(pose, [[2.2, 1.4]], [[-0.3, 0.1]], 3.5, 1.0, growth_mps=0.0),
        motion_entries(pose, [[2.2, 1.4]], [[-0.3, 0.1]], 3.5, 1.0),
    )


def test_first_contact_times_say_when_each_motion_would_touch_the_walker():
    pose = (1.0, 1.0, 0.0)
    # A walker 2 m ahead coming at 1 m/s: straight on closes at 1.22 m/s, so the clearance
    # (2 - 0.355 - 1.22 t) first drops below 0 at the step after t = 1.35 s (1.4 s); standing
    # at 1 m/s: after 1.645 s (1.8 s); both unclipped and below zero at the horizon.
    walker, vel = [[3.0, 1.0]], [[-1.0, 0.0]]
    clear, tc = motion_contacts(pose, walker, vel, 3.5)
    assert tc[STRAIGHT] == pytest.approx(1.4) and tc[STAND] == pytest.approx(1.8)
    assert clear[STRAIGHT] < 0 and clear[STAND] < 0
    # The entries are the same clearances, / norm and clipped to [0, 1].
    np.testing.assert_array_equal(
        motion_entries(pose, walker, vel, 3.5, 1.0), np.clip(clear, 0.0, 1.0)
    )
    # The held command's figures are those of the motion with the same arc.
    c, t = command_contact(pose, 0.22, 0.0, walker, vel, 3.5)
    assert (c, t) == (pytest.approx(clear[STRAIGHT]), pytest.approx(1.4))
    # Nobody seen: no contact; a motion into a plant: blocked at once.
    nobody = motion_contacts(pose, np.zeros((0, 2)), np.zeros((0, 2)), 3.5)
    assert np.isinf(nobody[0]).all() and np.isinf(nobody[1]).all()
    assert command_contact(pose, 0.22, 0.0, np.zeros((0, 2)), np.zeros((0, 2)), 3.5) == (
        math.inf,
        math.inf,
    )
    plant = lambda x, y: np.where(x > 1.3, 0.0, 1.0)  # noqa: E731  (a wall at x = 1.3 m)
    clear, tc = motion_contacts(pose, walker, vel, 3.5, clearance_at=plant)
    assert tc[STRAIGHT] == 0.0 and clear[STRAIGHT] == -math.inf
    assert tc[STAND] == pytest.approx(1.8)


def test_where_every_motion_touches_someone_the_latest_contact_wins():
    clear = np.full(MOTION_ENTRIES, -0.2)  # every motion touches: clipped entries would tie
    tc = np.full(MOTION_ENTRIES, 1.0)
    turn = MOTIONS.index((0.8, 2.0, 0.22, 0.0))
    tc[turn] = 2.4
    sub = (1.0, 0.0)
    # Without the times the tie goes to the motion ending nearest the sub-goal: straight on.
    assert best_motion(np.clip(clear, 0, 1), sub, 0.5)[0] == STRAIGHT
    assert best_motion(clear, sub, 0.5, tc)[0] == turn
    # Taken only if it touches later than the command, or as late and is clearer.
    assert motion_rule(0.1, clear, sub, 0.3, 0.5, -0.3, tc, 1.0) == turn
    assert motion_rule(0.1, clear, sub, 0.3, 0.5, -0.3, tc, 2.4) == turn  # as late, clearer
    assert motion_rule(0.1, clear, sub, 0.3, 0.5, -0.1, tc, 2.4) is None  # as late, not
    assert motion_rule(0.1, clear, sub, 0.3, 0.5, -0.3, tc, 2.8) is None  # later: kept
    # Among motions with no contact at all, the clearance rule as before.
    free = np.full(MOTION_ENTRIES, math.inf)
    e = np.full(MOTION_ENTRIES, 0.1)
    e[turn] = 0.6
    assert motion_rule(0.1, e, sub, 0.3, 0.5, 0.05, free, math.inf) == turn
    with pytest.raises(ValueError, match="contact_s needs command_m"):
        motion_rule(0.1, e, sub, 0.3, 0.5, None, free, None)


def test_the_rule_with_the_command_check_also_acts_where_only_the_command_is_not_clear():
    e = np.full(MOTION_ENTRIES, 0.1)
    turn = MOTIONS.index((0.8, 2.0, 0.22, 0.0))
    e[turn] = 0.6
    sub = (1.0, 0.0)
    # The path is clear: without the check the policy keeps its command whatever it is.
    assert motion_rule(0.5, e, sub, 0.3, 0.5) is None
    assert motion_rule(0.5, e, sub, 0.3, 0.5, command_m=0.5) is None  # and its command is too
    # Its command (e.g. turning on the spot where someone will walk) is not clear: the
    # clearest motion, if it is clearer than that command.
    assert motion_rule(0.5, e, sub, 0.3, 0.5, command_m=0.05) == turn
    assert motion_rule(0.5, e, sub, 0.3, 0.5, command_m=0.7) is None
    # The path is not clear but the policy's own command is clearer than any motion: kept.
    assert motion_rule(0.1, e, sub, 0.3, 0.5) == turn
    assert motion_rule(0.1, e, sub, 0.3, 0.5, command_m=0.65) is None


def _lockstep(lay_a, lay_b, steps: int = 150):
    """Two simulators on the demo field, one layout each, the same seed and actions: yields
    their observations side by side, each checked against its observation space."""
    from sim.env import FarmNavEnv

    demo = "deploy/fields/demo_field.yaml"
    a = FarmNavEnv(mode="dynamic", field=demo, layout=lay_a)
    b = FarmNavEnv(mode="dynamic", field=demo, layout=lay_b)
    try:
        oa, _ = a.reset(seed=3)
        ob, _ = b.reset(seed=3)
        assert b.observation_space.shape == (lay_b.size,)
        act = np.array([0.6, 0.1], np.float32)
        for _ in range(steps):
            assert a.observation_space.contains(oa) and b.observation_space.contains(ob)
            yield oa, ob
            oa, _, ta, ra, _ = a.step(act)
            ob, _, tb, rb, _ = b.step(act)
            if ta or ra or tb or rb:
                break
    finally:
        a.close()
        b.close()


def test_the_simulator_fills_the_motion_entries_without_changing_the_rest():
    low = []
    for oa, ob in _lockstep(LAY5, LAY6):
        np.testing.assert_array_equal(oa, ob[: LAY5.size])
        low.append(float(ob[LAY6.motion_offset :].min()))
    assert min(low) < 1.0  # a person or a plant came near some motion


def test_the_simulator_fills_layout_seven_consistently_with_layout_six():
    touched = False
    for oa, ob in _lockstep(LAY6, LAY7):
        np.testing.assert_array_equal(oa[: LAY6.motion_offset], ob[: LAY6.motion_offset])
        signed, tc = ob[LAY7.motion_offset : LAY7.contact_offset], ob[LAY7.contact_offset :]
        np.testing.assert_array_equal(oa[LAY6.motion_offset :], np.clip(signed, 0.0, 1.0))
        assert (tc[signed > 0] == 1.0).all()  # clear motions: no contact predicted
        assert (tc[signed <= -1.0] < 1.0).all()  # blocked ones: at once
        touched |= bool((tc < 1.0).any())
    assert touched


class _Recorder:
    """The heading heuristic on a v6 (or v7) observation; records the motion entries (and
    contact entries) and what :func:`motion_observation` gives on the runtime's own tracks,
    pose and grid at that moment."""

    def __init__(self, layout=LAY6) -> None:
        self.layout = layout
        self.rt = None
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []
        self._drive = HeadingPolicy(layout)

    def __call__(self, obs):
        from ugv_stack.safety.walkways import Walkways

        rt, lay = self.rt, self.layout
        pose, pos, vel = runtime_view(rt)
        mo, mc = motion_observation(
            (pose.x, pose.y, pose.yaw),
            pos,
            vel,
            lay.people_range_m,
            lay.conflict_norm_m,
            Walkways(rt.field.people).follow,
            rt.field.clearance_at,
            lay.motion_contacts,
        )
        want = mo if mc is None else np.concatenate([mo, mc])
        self.pairs.append((np.array(obs[lay.motion_offset :]), want.astype(np.float32)))
        return self._drive(obs)


def test_runtime_fills_the_motion_entries_from_its_tracks_pose_and_grid():
    """The SIL robot drives east across a person's route (x = 4 m, 0.6 m/s north-south)."""
    pol = _Recorder()
    drive_across_the_walker(pol)
    got = np.array([p[0] for p in pol.pairs])
    want = np.array([p[1] for p in pol.pairs])
    assert len(got) > 50
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert got.min() < 1.0  # the person was tracked and came near some motion


def test_runtime_fills_layout_seven_as_the_rule_computes_it():
    pol = _Recorder(LAY7)
    drive_across_the_walker(pol)
    got = np.array([p[0] for p in pol.pairs])
    want = np.array([p[1] for p in pol.pairs])
    assert len(got) > 50 and got.shape[1] == 2 * MOTION_ENTRIES
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert got[:, :MOTION_ENTRIES].min() < 1.0  # the person came near some motion
