"""The omniscient reachability check (sim.oracle) on constructed cases with known answers."""

import math

import pytest

from sim.oracle import OracleConfig, reachable
from sim.people import Walkers
from ugv_stack.field import CropRow, FieldMap, PersonPath


def corridor(people=()):
    """A 6 x 3 m field split by two plant rows into a 0.8 m wide corridor along y = 1.5."""
    rows = [
        CropRow((0.3, 1.0), (5.7, 1.0), 0.2, 0.08),
        CropRow((0.3, 2.0), (5.7, 2.0), 0.2, 0.08),
    ]
    return FieldMap("corridor", (6.0, 3.0), rows, [], list(people))


def test_empty_way_takes_the_time_at_top_speed():
    fm = corridor()
    res = reachable(fm, (1.0, 1.5), (5.0, 1.5), Walkers([]), 60.0)
    assert res.feasible and not res.start_blocked
    # 4 m less the goal tolerance at 0.22 m/s, rounded up to whole steps (never slower)
    assert (4.0 - 0.12) / 0.22 - 1.0 <= res.time_s <= 4.0 / 0.22 + OracleConfig().dt + 1e-9
    diag = reachable(corridor(), (1.0, 1.4), (3.0, 1.6), Walkers([]), 60.0)
    assert diag.time_s <= math.dist((1.0, 1.4), (3.0, 1.6)) / 0.22 + OracleConfig().dt


def test_time_limit_too_short_is_infeasible():
    res = reachable(corridor(), (1.0, 1.5), (5.0, 1.5), Walkers([]), 10.0)
    assert not res.feasible and res.time_s is None


def test_a_person_standing_in_the_corridor_blocks_it():
    standing = PersonPath(((3.0, 1.5),), speed=0.0)
    res = reachable(corridor([standing]), (1.0, 1.5), (5.0, 1.5), Walkers([standing]), 120.0)
    assert not res.feasible


def test_a_person_walking_away_ahead_is_followed_at_a_distance():
    # A slow walker (0.1 m/s) leads the robot down the 0.8 m corridor and leaves it at the far
    # end: the robot cannot pass, so it follows at least 0.5 m + radii behind and arrives later
    # than in the empty corridor, no earlier than the walker's lead allows.
    walker = PersonPath(((2.5, 1.5), (5.9, 1.5), (5.9, 2.9)), speed=0.1, loop=False)
    w = Walkers([walker])
    res = reachable(corridor([walker]), (1.0, 1.5), (4.0, 1.5), w, 120.0)
    empty = reachable(corridor(), (1.0, 1.5), (4.0, 1.5), Walkers([]), 120.0)
    assert res.feasible and empty.feasible
    assert res.time_s > empty.time_s + 5.0
    # Following: the robot's centre stays 0.5 m + person radius + footprint behind the walker.
    gap = OracleConfig().moving_clear_m + walker.radius + OracleConfig().footprint_m
    reach_x = 4.0 - OracleConfig().goal_tol_m
    assert res.time_s >= (reach_x + gap - 2.5) / 0.1 - 1.0


def test_a_pacer_in_a_corridor_too_narrow_to_pass_blocks_the_far_end():
    # The same corridor, with a pacer between x = 2.5 and 5.7: whatever the robot does, the
    # pacer walks back through every point beyond 2.5 m, and a 0.8 m corridor leaves no room
    # to stand aside, so the far goal is out of reach while a goal short of 2.5 m is not.
    pacer = PersonPath(((2.5, 1.5), (5.7, 1.5)), speed=0.3, loop=False)
    w = Walkers([pacer])
    far = reachable(corridor([pacer]), (1.0, 1.5), (5.0, 1.5), w, 200.0)
    assert not far.feasible and far.time_s is None
    near = reachable(corridor([pacer]), (1.0, 1.5), (1.5, 1.5), w, 60.0)
    assert near.feasible


def test_start_inside_a_plants_clearance_is_reported():
    res = reachable(corridor(), (1.0, 1.05), (5.0, 1.5), Walkers([]), 60.0)
    assert res.start_blocked and not res.feasible


@pytest.mark.parametrize("speed", [0.4, 1.2])
def test_a_pacer_across_the_way_makes_it_wait_never_touch(speed):
    # A 4 x 4 m field, a person pacing x = 2 from y = 0.5 to 3.5; the robot crosses at y = 2.
    walker = PersonPath(((2.0, 0.5), (2.0, 3.5)), speed=speed, loop=False)
    fm = FieldMap("cross", (4.0, 4.0), [], [], [walker])
    res = reachable(fm, (0.6, 2.0), (3.4, 2.0), Walkers([walker]), 120.0)
    assert res.feasible
    assert res.time_s >= (math.dist((0.6, 2.0), (3.4, 2.0)) - 0.12) / 0.24
