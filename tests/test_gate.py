"""The conflict gate (``sim/gate.py``, ``eval --gate-m``): its decision, the walkway-aware
prediction it can use, and the environment switch that leaves the observation as it was."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sim.env import FarmNavEnv
from sim.gate import ConflictGate, GateConfig, gate_command
from ugv_stack.field import DEMO_FIELD, PersonPath, load_field
from ugv_stack.policy.observation import CONFLICT_RADIUS_M, DEFAULT_LAYOUT, conflict_entries
from ugv_stack.safety.walkways import Walkways

LAY4 = DEFAULT_LAYOUT.with_conflict()
PATH = np.column_stack([np.arange(0.1, 5.01, 0.1), np.zeros(50)])  # east along y = 0
# A worker walking east along y = -1 who turns north at x = 1, across the robot's path.
CORNER = PersonPath(((-3.0, -1.0), (1.0, -1.0), (1.0, 3.0)), speed=1.0, loop=False)
WORKER = ([[-1.0, -1.0]], [[1.0, 0.0]])


def test_a_walkway_prediction_sees_the_worker_who_turns_the_corner():
    # In a straight line the worker passes 1 m beside the robot, driving or standing.
    straight = conflict_entries(LAY4, PATH, 0, (0.0, 0.0), *WORKER)
    np.testing.assert_allclose(straight, 1.0 - CONFLICT_RADIUS_M, atol=0.005)  # 0.2 s steps
    # Along the walkway the worker is at the corner at t = 2 s and on the path at t = 3 s, where
    # the robot driving at 0.22 m/s is at x = 0.66 m (0.34 m apart); standing keeps 1 m.
    go, stand = conflict_entries(LAY4, PATH, 0, (0.0, 0.0), *WORKER, Walkways([CORNER]).follow)
    assert go == 0.0
    assert stand == pytest.approx(1.0 - CONFLICT_RADIUS_M, abs=1e-9)
    # A person the walkway does not match (walking west, against it) keeps the straight line.
    back = ([[-1.0, -1.0]], [[-1.0, 0.0]])
    assert conflict_entries(LAY4, PATH, 0, (0.0, 0.0), *back, Walkways([CORNER]).follow)[0] > 0.6


def test_gate_command_stops_only_when_driving_is_the_danger():
    assert gate_command(0.2, 0.5, 0.1, 0.6, 0.3) == (0.0, 0.0, True)  # driving runs into them
    assert gate_command(0.2, 0.5, 0.4, 0.6, 0.3) == (0.2, 0.5, False)  # clear enough
    assert gate_command(0.2, 0.5, 0.1, 0.05, 0.3) == (0.2, 0.5, False)  # standing is worse
    gate = ConflictGate(GateConfig(clear_m=0.3, walkways=True), load_field(DEMO_FIELD))
    assert gate.walkways is not None and len(gate.walkways) == 2
    assert gate(0.2, 0.0, PATH, 0, (0.0, 0.0), np.zeros((0, 2)), np.zeros((0, 2)))[2] is False
    crossing = ([[0.6, -2.0]], [[0.0, 1.0]])  # north across the path ahead, 1 m/s
    drive, stand = gate.clearances(PATH, 0, (0.0, 0.0), *crossing)
    assert drive == 0.0 and stand == pytest.approx(0.6 - CONFLICT_RADIUS_M, abs=1e-9)
    assert gate(0.2, 0.5, PATH, 0, (0.0, 0.0), *crossing) == (0.0, 0.0, True)
    # Outside-only: the same conflict stops the robot outside a walkway, not inside one.
    cfg = GateConfig(clear_m=0.3, outside_only=True)
    inside_left = ConflictGate(cfg, load_field(DEMO_FIELD), lambda x, y: x < 0.5)
    assert inside_left(0.2, 0.5, PATH, 0, (0.0, 0.0), *crossing) == (0.2, 0.5, False)
    assert inside_left(0.2, 0.5, PATH, 5, (0.6, 0.0), [[1.2, -2.0]], [[0.0, 1.0]])[2] is True
    with pytest.raises(ValueError, match="outside_only: needs in_walkway"):
        ConflictGate(cfg, load_field(DEMO_FIELD))


def test_the_motion_gate_turns_away_where_standing_is_no_way_out():
    """A walker coming head-on along the robot's path at 0.8 m/s: stopping does not help,
    turning away does, so the motion gate turns in place (a motion rule, not a stop)."""
    from ugv_stack.field import field_from_dict

    open_field = field_from_dict({"name": "open", "size": [12.0, 6.0]})
    path = np.column_stack([np.arange(3.1, 9.01, 0.1), np.full(60, 3.0)])
    head_on = ([[6.0, 3.0]], [[-0.8, 0.0]])
    gate = ConflictGate(GateConfig(clear_m=0.3, motions=True), open_field)
    drive, stand = gate.clearances(path, 0, (3.0, 3.0), *head_on)
    assert drive == 0.0 and stand < 0.3
    v, w, over = gate(0.2, 0.0, path, 0, (3.0, 3.0), *head_on, 0.0, (4.0, 3.0))
    assert over and v == 0.0 and abs(w) == 2.0
    # Nobody near, or the path clear: the policy's command stands.
    nobody = (np.zeros((0, 2)), np.zeros((0, 2)))
    assert gate(0.2, 0.1, path, 0, (3.0, 3.0), *nobody, 0.0, (4.0, 3.0)) == (0.2, 0.1, False)
    # The plain gate stops where the motion gate turns away.
    plain = ConflictGate(GateConfig(clear_m=0.3), open_field)
    assert plain(0.2, 0.0, path, 0, (3.0, 3.0), *head_on) == (0.0, 0.0, True)
    with pytest.raises(ValueError, match="motions: not with outside_only"):
        GateConfig(motions=True, outside_only=True)


def test_the_command_check_stops_a_policy_turning_on_the_spot_in_a_walkers_way():
    """A walker 2 m to the robot's left walking at it, the path east clear of them: the plain
    motion gate lets the policy turn on the spot there; with check_command the gate moves off."""
    from ugv_stack.field import field_from_dict

    open_field = field_from_dict({"name": "open", "size": [12.0, 6.0]})
    path = np.column_stack([np.arange(3.1, 9.01, 0.1), np.full(60, 3.0)])
    crossing = ([[3.0, 5.0]], [[0.0, -0.5]])  # reaches (3, 3) in 4 s
    plain = ConflictGate(GateConfig(clear_m=0.3, motions=True), open_field)
    drive, _ = plain.clearances(path, 0, (3.0, 3.0), *crossing)
    assert drive >= 0.3
    assert plain(0.0, 2.0, path, 0, (3.0, 3.0), *crossing, 0.0, (4.0, 3.0)) == (0.0, 2.0, False)
    cfg = GateConfig(clear_m=0.3, motions=True, check_command=True)
    v, w, over = ConflictGate(cfg, open_field)(
        0.0, 2.0, path, 0, (3.0, 3.0), *crossing, 0.0, (4.0, 3.0)
    )
    assert over and v > 0.0  # drives off, out of the walker's line
    with pytest.raises(ValueError, match="check_command: only with motions"):
        GateConfig(check_command=True)


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"cap_m": -1.0}, "gate cap_m: must be > 0"),
        ({"motions": 1}, "gate motions: expected true or false"),
        ({"clear_m": 0.0}, "gate clear_m: must be > 0"),
        ({"range_m": float("nan")}, "gate range_m: expected a finite number"),
        ({"horizon_s": True}, "gate horizon_s: expected a finite number"),
        ({"walkways": 1}, "gate walkways: expected true or false"),
        ({"outside_only": "yes"}, "gate outside_only: expected true or false"),
        ({"motions": True, "check_command": 1}, "gate check_command: expected true or false"),
        ({"motions": True, "growth_mps": 0.1}, "gate growth_mps: only with check_command"),
        (
            {"motions": True, "check_command": True, "growth_mps": -0.1},
            "gate growth_mps: expected a finite number >= 0",
        ),
        ({"growth_mps": float("inf")}, "gate growth_mps: expected a finite number >= 0"),
        ({"motions": True, "latest_contact": True}, "gate latest_contact: only with check_comm"),
        (
            {"motions": True, "check_command": True, "latest_contact": 1},
            "gate latest_contact: expected true or false",
        ),
    ],
)
def test_gate_config_names_the_bad_value(kw, needle):
    with pytest.raises(ValueError, match=needle):
        GateConfig(**kw)


def _drive(env, seed, steps=150):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    infos = []
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        out.append(obs)
        infos.append(info)
        if term or trunc:
            break
    return out, infos


def test_the_gate_stops_the_robot_and_leaves_the_observation_alone():
    field = load_field(DEMO_FIELD)
    kw = {"mode": "dynamic", "field": field, "layout": DEFAULT_LAYOUT.with_people(2)}
    raw, raw_info = _drive(FarmNavEnv(**kw), 3)
    # A gate that never fires: the same observations (its people estimates draw from their own
    # generator), and it says so at every step.
    never, never_info = _drive(FarmNavEnv(**kw, gate=GateConfig(clear_m=1e-9)), 3)
    assert len(never) == len(raw)
    for a, b in zip(raw, never, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not any(i["gate_stopped"] for i in never_info)
    assert "gate_stopped" not in raw_info[0] and raw_info[0]["cmd"] == (0.22, 0.0)
    # A gate that fires whenever anyone is in sight of the whole field stops the robot.
    _, info = _drive(FarmNavEnv(**kw, gate=GateConfig(clear_m=50.0, range_m=20.0)), 3, 20)
    assert all(i["gate_stopped"] and i["cmd"] == (0.0, 0.0) for i in info)
    with pytest.raises(ValueError, match="gate must be a GateConfig"):
        FarmNavEnv(**kw, gate={"clear_m": 0.3})


def test_latest_contact_turns_away_where_every_motion_touches_the_walker():
    """A walker 1.5 m ahead coming head-on at 1.2 m/s: every motion is predicted to touch
    them within 1-1.4 s, so clearances clipped at 0 tie and the plain rule drives straight on at
    them; ranking by the first contact (then the unclipped clearance) curves away."""
    from ugv_stack.field import field_from_dict
    from ugv_stack.policy.motions import FIRST_COMMANDS, motion_contacts

    open_field = field_from_dict({"name": "open", "size": [12.0, 6.0]})
    path = np.column_stack([np.arange(3.1, 9.01, 0.1), np.full(60, 3.0)])
    head_on = ([[4.5, 3.0]], [[-1.2, 0.0]])
    clear, tc = motion_contacts((3.0, 3.0, 0.0), *head_on, 3.5, None, open_field.clearance_at)
    assert np.isfinite(tc).all()  # no motion escapes within the horizon
    cfg = GateConfig(clear_m=0.3, motions=True, check_command=True)
    plain = ConflictGate(cfg, open_field)(0.22, 0.0, path, 0, (3.0, 3.0), *head_on, 0.0, (4.0, 3.0))
    assert plain == (0.22, 0.0, True)  # straight at the walker: the tie goes to the sub-goal
    latest = ConflictGate(replace(cfg, latest_contact=True), open_field)
    v, w, over = latest(0.22, 0.0, path, 0, (3.0, 3.0), *head_on, 0.0, (4.0, 3.0))
    k = [tuple(c) for c in FIRST_COMMANDS.tolist()].index((v, w))
    assert over and w != 0.0
    assert tc[k] == tc.max()  # among the latest to touch ...
    assert clear[k] == clear[tc == tc.max()].max()  # ... the clearest
