"""Property: no command the supervisor lets through drives the footprint into a known plant.

The forward simulation is re-implemented here independently (closed-form unicycle arc, plain
circle/box distances) and checked at the supervisor's sample times and at a 10x finer step.
"""

from __future__ import annotations

import math

import numpy as np
from helpers_safety import inputs
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from ugv_stack.field import CropRow, FieldMap
from ugv_stack.messages import Pose2D, Twist
from ugv_stack.safety.supervisor import SafetyConfig, SafetySupervisor

BOX = (0.140, 0.178, -0.032)  # Burger box: length, width, centre offset [m]


def sim(pose, v, w, t):
    """Closed-form unicycle poses at times t (independent of ugv_stack.safety.geometry)."""
    x0, y0, th0 = pose
    out = []
    for ti in t:
        th = th0 + w * ti
        if abs(w) < 1e-9:
            out.append((x0 + v * ti * math.cos(th0), y0 + v * ti * math.sin(th0), th))
        else:
            out.append(
                (x0 + v / w * (math.sin(th) - math.sin(th0)),
                 y0 - v / w * (math.cos(th) - math.cos(th0)), th)
            )  # fmt: skip
    return np.array(out)


def gaps(poses, plants, radii, kind, radius):
    """Smallest footprint-to-plant-surface gap [m] per pose (negative = contact)."""
    out = []
    for x, y, th in poses:
        best = math.inf
        for (px, py), r in zip(plants, radii, strict=True):
            if kind == "circle":
                g = math.hypot(px - x, py - y) - radius - r
            else:
                L, W, off = BOX
                lx = math.cos(th) * (px - x) + math.sin(th) * (py - y) - off
                ly = -math.sin(th) * (px - x) + math.cos(th) * (py - y)
                qx, qy = abs(lx) - L / 2, abs(ly) - W / 2
                g = math.hypot(max(qx, 0), max(qy, 0)) + min(max(qx, qy), 0) - r
            best = min(best, g)
        out.append(best)
    return np.array(out)


# Plants placed around the start pose (most within reach of the horizon): range [m],
# bearing [rad], radius [m].
plant = st.tuples(st.floats(0.15, 0.8), st.floats(-math.pi, math.pi), st.floats(0.04, 0.15))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    plants=st.lists(plant, min_size=1, max_size=12),
    x=st.floats(1.0, 2.5),
    y=st.floats(1.0, 2.5),
    yaw=st.floats(-math.pi, math.pi),
    v=st.floats(-0.22, 0.22),
    w=st.floats(-2.84, 2.84),
    kind=st.sampled_from(["circle", "box"]),
)
@example(  # found by hypothesis: a creep below MOVE_EPS, 0.02 m from a plant's clearance
    plants=[(0.21875, 0.0, 0.09375)],
    x=1.0,
    y=1.0,
    yaw=2.0,
    v=-6.103515625e-05,
    w=0.0,
    kind="circle",
)
def test_no_let_through_command_hits_a_plant(plants, x, y, yaw, v, w, kind):
    pts = [(x + d * math.cos(b), y + d * math.sin(b), r) for d, b, r in plants]
    rows = [CropRow((px, py), (px, py), 0.3, r) for px, py, r in pts]
    fm = FieldMap("prop", (3.5, 3.5), rows)
    cfg = SafetyConfig(footprint=kind)
    centers, radii = fm.plants, fm.plant_radii
    start = (x, y, yaw)
    g0 = gaps([start], centers, radii, kind, cfg.footprint_radius)[0]
    if g0 < 0:  # the robot cannot start inside a plant
        return
    sv = SafetySupervisor(cfg, fm)
    d = sv.decide(Twist(v, w), inputs(pose=Pose2D(x, y, yaw)), 10.0)
    assert d.twist.is_finite()
    vo, wo = d.twist.v, d.twist.w
    n = round(cfg.horizon / cfg.step)
    t_same = cfg.step * np.arange(1, n + 1)
    g_same = gaps(sim(start, vo, wo, t_same), centers, radii, kind, cfg.footprint_radius)
    assert g_same.min() >= min(cfg.plant_clearance, g0) - 1e-9
    t_fine = np.linspace(0.0, cfg.horizon, 10 * n + 1)
    g_fine = gaps(sim(start, vo, wo, t_fine), centers, radii, kind, cfg.footprint_radius)
    # Between samples the path can dip by at most the chord sagitta (< 1 mm at these speeds).
    assert g_fine.min() >= (0.0 if g0 >= cfg.plant_clearance else -1e-3)
