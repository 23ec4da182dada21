"""SIL missions: the runtime drives the pybullet robot through messages only (run_mission)."""

from __future__ import annotations

import math

from sim_fixtures import ARENA

from sim.sil import run_mission
from ugv_stack.field import field_from_dict
from ugv_stack.messages import Goal, Pose2D
from ugv_stack.policy.heuristic import HeadingPolicy
from ugv_stack.runtime import RuntimeConfig

# 8 m x 8 m, one person walking x = 4 m from y = 0.5 to 7.5 m and back at 0.6 m/s, straight
# across the robot's lane y = 2 m. The walk's phase comes from the simulation seed.
CROSSING = field_from_dict(
    {
        "name": "crossing",
        "size": [8.0, 8.0],
        "people": [{"waypoints": [[4.0, 0.5], [4.0, 7.5]], "speed": 0.6, "loop": False}],
    }
)
# The runtime's own yielding at people's walkways (where it has it) switched off, so that only
# the supervisor stands between the policy and the person.
NO_YIELD = {
    k: v
    for k, v in {"yield_radius_m": 0.0, "walkway_cost": 0.0}.items()
    if k in RuntimeConfig.__dataclass_fields__
}
STONE = field_from_dict(
    {"name": "stone", "size": [6.0, 4.0], "stones": [{"center": [3.0, 2.0], "radius": 0.15}]}
)


def _static(fm, goals, start, **kw):
    """The heuristic policy's mission on ``fm`` without people (seed 0)."""
    return run_mission(fm, goals, HeadingPolicy(), start=start, seed=0, mode="static", **kw)


def test_static_goal_straight_ahead_is_sprayed():
    res = _static(ARENA, [Goal("g1", 3.0, 1.0, "P1")], Pose2D(1.8, 1.0, 0.0))
    (g,) = res.goals
    assert g.outcome == "sprayed" and g.final_error_m <= 0.2
    assert 1.0 <= g.path_m <= 1.3 and g.time_s < 12.0
    assert res.contacts == [] and res.ticks == len(res.trajectory)
    assert res.interventions == []  # open ground; spraying is not an intervention
    assert math.isinf(res.min_person_dist_m)  # static: nobody there
    # The robot stopped to spray: it is where the runtime said it arrived.
    assert abs(res.trajectory[-1][0] - res.trajectory[-5][0]) < 0.01


def _crossing(supervisor: bool, seed: int = 3):
    return run_mission(
        CROSSING,
        [Goal("g", 7.0, 2.0, "P")],
        HeadingPolicy(),
        start=Pose2D(1.0, 2.0, 0.0),
        seed=seed,
        mode="dynamic",
        supervisor=supervisor,
        config=RuntimeConfig(**NO_YIELD),
    )


def test_person_crossing_supervisor_keeps_its_distance_while_moving():
    on, off = _crossing(True), _crossing(False)
    # Without the supervisor the heuristic (which ignores people) walks into the person ...
    assert any(c["kind"] == "person" and c["moving"] for c in off.contacts)
    assert off.min_person_dist_moving_m < 0.0
    # ... with it, the same seed (same walk) ends with no contact while moving, at least the
    # person clearance of 0.5 m kept while moving, and the goal still sprayed.
    assert not any(c["kind"] == "person" and c["moving"] for c in on.contacts)
    assert on.min_person_dist_moving_m >= 0.5
    assert on.min_person_dist_m < 1.0  # the person did come close (while the robot stood)
    assert "person" in {e["rule"] for e in on.interventions}
    assert on.goals[0].outcome == "sprayed"


def test_person_crossing_with_the_default_runtime_has_no_contact_while_moving():
    res = run_mission(
        CROSSING,
        [Goal("g", 7.0, 2.0, "P")],
        HeadingPolicy(),
        start=Pose2D(1.0, 2.0, 0.0),
        seed=3,
        mode="dynamic",
    )
    assert not any(c["kind"] == "person" and c["moving"] for c in res.contacts)
    # The person passes close (the robot waits, or steps aside) but never near a moving robot.
    assert res.min_person_dist_moving_m > 0.5 and res.min_person_dist_m < 1.5
    assert res.goals[0].outcome == "sprayed"


def test_stop_on_contact_ends_the_mission():
    """The raw heuristic, carrot on the goal behind a stone (long lookahead, no line-of-sight
    sub-goals), supervisor off: it clips the stone; the mission stops there and the second goal
    is never started."""
    goals = [Goal("g1", 5.0, 2.22, "P1"), Goal("g2", 1.0, 1.0, "P2")]
    res = _static(
        STONE,
        goals,
        Pose2D(1.0, 2.22, 0.0),
        supervisor=False,
        config=RuntimeConfig(lookahead_m=6.0, carrot_clearance_m=0.0),
        stop_on_contact=True,
    )
    assert [g.outcome for g in res.goals] == ["collision"]
    assert [(c["kind"], c["moving"]) for c in res.contacts] == [("stone", True)]
    c = res.contacts[0]
    assert math.hypot(c["x"] - 3.0, c["y"] - 2.0) < 0.4
    assert res.goals[0].time_s < 15.0  # stopped at the contact, not at the time limit


class _StandStill:
    """A policy that never moves (the worst case for a person walking at the robot)."""

    from ugv_stack.policy.observation import DEFAULT_LAYOUT as layout

    def __call__(self, obs):
        return 0.0, 0.0


# 10 m x 3 m lane; a person walks its centre line y = 1.5 m back and forth at 1 m/s.
LANE = field_from_dict(
    {
        "name": "lane",
        "size": [10.0, 3.0],
        "people": [{"waypoints": [[0.5, 1.5], [9.5, 1.5]], "speed": 1.0, "loop": False}],
    }
)


def _lane(evade: bool):
    return run_mission(
        LANE,
        [Goal("g", 5.0, 2.7, "P")],
        _StandStill(),
        start=Pose2D(5.0, 1.5, math.pi / 2),  # on the person's line, facing across it
        seed=1,
        mode="dynamic",
        config=RuntimeConfig(evade=evade),
        stop_on_contact=True,
    )


def test_runtime_steps_out_of_the_way_of_a_person_walking_at_it():
    """Standing on a walking line, a robot whose policy never moves is walked into; with
    evasion the runtime steps it aside, and the supervisor reports each evasion."""
    off, on = _lane(False), _lane(True)
    assert any(c["kind"] == "person" for c in off.contacts)
    assert not any(c["kind"] == "person" for c in on.contacts)
    assert "evade" in {e["rule"] for e in on.interventions}
    assert abs(on.trajectory[-1][1] - 1.5) > 0.3  # it left the person's line


def test_a_goal_round_the_end_of_a_row_is_reached_without_cutting_the_corner():
    """The goal lies just north of a row's east end, the robot south of it: steering straight
    at the goal (or at a carrot 1 m along the path) would cut across the last plant, where the
    supervisor stops it for good; sub-goals with a clear line of sight take it round the end
    (without them this mission ends at its time limit)."""
    row = field_from_dict(
        {
            "name": "row",
            "size": [6.0, 4.0],
            "crop_rows": [
                {"start": [1.0, 2.0], "end": [3.4, 2.0], "plant_spacing": 0.3, "plant_radius": 0.08}
            ],
        }
    )
    res = _static(row, [Goal("g", 3.2, 2.45, "P")], Pose2D(3.0, 1.6, 0.0))
    (g,) = res.goals
    assert g.outcome == "sprayed" and g.final_error_m <= 0.2 and g.time_s < 20.0
    assert res.contacts == []
    assert "protective_field" not in {e["rule"] for e in res.interventions}
