"""Runtime behaviours around the supervisor: recovery when blocked, yielding at walkways."""

import math

import numpy as np
from sim_fixtures import ARENA

from sim.sil import SilSession
from ugv_stack.global_planner import walkway_mask
from ugv_stack.messages import Goal, Pose2D
from ugv_stack.planning import build_grid
from ugv_stack.policy.observation import DEFAULT_LAYOUT
from ugv_stack.runtime import RuntimeConfig


class Straight:
    """A stubborn policy: always full speed ahead."""

    layout = DEFAULT_LAYOUT

    def __call__(self, obs):
        return 0.22, 0.0


def _drive_at_stone(config=None):
    # Facing the stone at (2, 3.2) r 0.15 from 0.5 m; the goal is behind it.
    s = SilSession(
        ARENA,
        Straight(),
        start=Pose2D(2.0, 2.55, math.pi / 2),
        seed=0,
        mode="static",
        config=config,
    )
    s.set_goal(Goal("g", 2.0, 3.75, "stone-goal"))
    cmds, outcome = [], None
    for _ in range(1500):
        out, _, outcome = s.step()
        cmds.append((out.cmd.v, out.cmd.w, out.decision.rule if out.decision else ""))
        if outcome:
            break
    s.close()
    return s, cmds, outcome


def test_blocked_robot_backs_up_and_turns_then_gets_round():
    # A policy that only ever drives straight at the stone: the recovery manoeuvres (back up,
    # turn in place) leave it at angles from which straight ahead passes the stone.
    s, cmds, outcome = _drive_at_stone()
    assert not s.contacts  # the supervisor kept it off the stone
    assert s.runtime.recoveries >= 2
    assert any(v < 0 for v, _, _ in cmds)  # backed up
    assert any(v == 0 and abs(w) > 0.1 for v, w, _ in cmds)  # turned in place
    assert outcome == "sprayed"


def test_a_robot_still_blocked_after_its_recoveries_fails_the_goal_blocked():
    # No recoveries allowed: the first time the stone holds it for recovery_after_s the goal
    # fails with the reason "blocked" instead of waiting for the time limit.
    cfg = RuntimeConfig(max_recoveries=0)
    s, cmds, outcome = _drive_at_stone(cfg)
    assert outcome == "failed:blocked"
    assert not s.contacts and s.runtime.recoveries == 0
    assert len(cmds) * 0.1 < 3 * cfg.recovery_after_s + 5.0  # long before any time limit
    assert not any(v < 0 for v, _, _ in cmds)  # it never backed up


def test_walkway_mask_covers_people_lines_only():
    grid = build_grid(ARENA)
    mask = walkway_mask(ARENA, grid, 0.55)
    # The person walks x = 1 m between y = 0.6 and 3.4 m.
    assert mask[grid.cell(1.0, 2.0)] and mask[grid.cell(1.4, 2.0)]
    assert not mask[grid.cell(2.0, 2.0)] and not mask[grid.cell(3.0, 1.0)]
    assert mask.sum() < 0.35 * mask.size


def test_robot_yields_before_a_walkway_while_a_person_is_near():
    # Start east of the walkway, the goal on its far side: the path must cross x = 1 m. From
    # 0.9 m east of the line the walkway is within the yield's look-ahead at once; from farther
    # (2.2 m) the supervisor's person rule (1.16 m between centres) stops the robot first.
    s = SilSession(ARENA, Straight(), start=Pose2D(1.9, 2.0, math.pi), seed=3, mode="dynamic")
    s.set_goal(Goal("g", 0.4, 2.0, "west"))
    yielded_outside = False
    for _ in range(400):
        out, _, outcome = s.step()
        pose = s.last_truth["pose"]
        if s.runtime.yields and not s.runtime._in_walkway(pose.x, pose.y):
            yielded_outside = True
        if outcome:
            break
    s.close()
    assert yielded_outside
    assert not [c for c in s.contacts if c["moving"]]
    assert np.isfinite(s.min_all)


def test_after_backing_up_and_turning_the_robot_creeps_past_a_row_end():
    """Seen on the demo field after a spray (start 2.01, 1.98 facing 0.56 rad, next goal
    R3-P5 round the west end of row y = 2.4): at the row end the shipped policy keeps turning
    into the first plant, the supervisor keeps refusing, and backing up and turning to the path
    changed nothing, recovery after recovery at the same spot, until the goal failed "blocked"
    (2 of 3 seeds). Blocked again where the last recovery started, the robot now creeps along
    the path after the turn, past the plant, shielded like every other command."""
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.policy.onnx_runner import OnnxPolicy

    fm = load_field(DEMO_FIELD)
    outcomes = {}
    for creep in (0.08, 0.0):
        cfg = RuntimeConfig(recovery_creep_mps=creep)
        s = SilSession(fm, OnnxPolicy(), start=Pose2D(2.01, 1.98, 0.56), seed=0, mode="static",
                       config=cfg)  # fmt: skip
        s.set_goal(Goal("g", 2.7, 2.8, "R3-P5"))
        crept, outcome = False, None
        for _ in range(1200):
            out, _, outcome = s.step()
            rec = s.runtime.goal.recovery if s.runtime.goal is not None else None
            crept |= rec is not None and rec[0] == "creep" and out.cmd.v > 0
            if outcome:
                break
        assert not s.contacts
        s.close()
        outcomes[creep] = (outcome, crept)
    assert outcomes[0.08] == ("sprayed", True)
    assert outcomes[0.0] == ("failed:blocked", False)  # the old recovery, for comparison
