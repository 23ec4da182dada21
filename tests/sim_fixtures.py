"""Shared constructed field for the simulator tests (not a test module)."""

from ugv_stack.field import field_from_dict

# 6 m x 4 m: one crop row north-south at x = 4 m, a stone at (2, 3.2), a person walking
# x = 1 m between y = 0.6 and 3.4 m and back at 1 m/s.
ARENA = field_from_dict(
    {
        "name": "arena",
        "size": [6.0, 4.0],
        "crop_rows": [
            {"start": [4.0, 0.8], "end": [4.0, 3.2], "plant_spacing": 0.3, "plant_radius": 0.08}
        ],
        "stones": [{"center": [2.0, 3.2], "radius": 0.15}],
        "people": [{"waypoints": [[1.0, 0.6], [1.0, 3.4]], "speed": 1.0, "loop": False}],
    }
)

# 8 m x 8 m, open: one person walking x = 4 m north and south at 0.6 m/s.
CROSSING = field_from_dict(
    {
        "name": "crossing",
        "size": [8.0, 8.0],
        "people": [{"waypoints": [[4.0, 0.5], [4.0, 7.5]], "speed": 0.6, "loop": False}],
    }
)


def runtime_view(rt):
    """What the runtime knows at its last tick: (pose in the map frame, tracked people's
    positions [m] (n, 2), their velocities [m/s] (n, 2))."""
    import numpy as np

    st = rt.last_state
    tracks = rt.tracker.tracks(stamp=st.stamp)
    pos = np.array([t.position for t in tracks]).reshape(-1, 2)
    vel = np.array([t.velocity for t in tracks]).reshape(-1, 2)
    return rt._to_map(st.pose), pos, vel


def drive_across_the_walker(pol, ticks: int = 400) -> None:
    """Let the SIL robot, driven by ``pol`` (which gets the runtime as ``pol.rt``), cross
    :data:`CROSSING` from (1.5, 2) east to (6.5, 2)."""
    from sim.sil import SilSession
    from ugv_stack.messages import Goal, Pose2D

    s = SilSession(CROSSING, pol, start=Pose2D(1.5, 2.0, 0.0), seed=0, mode="dynamic")
    pol.rt = s.runtime
    s.set_goal(Goal("across", 6.5, 2.0, "P1"))
    for _ in range(ticks):
        _, _, outcome = s.step()
        if outcome is not None:
            break
