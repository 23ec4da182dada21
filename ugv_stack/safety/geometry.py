"""Footprint geometry, unicycle arc simulation and the protective-field stopping distance.

Frames: poses are (x [m], y [m], yaw [rad]) in whatever planar frame the caller uses (robot
frame for scan checks, field frame for plant checks); yaw counter-clockwise from +x (REP-103).
All functions are pure and vectorised with numpy.

Unicycle motion under a constant twist (v [m/s], w [rad/s]) from (x0, y0, th0), exact::

    th(t) = th0 + w t
    x(t)  = x0 + v/w (sin th(t) - sin th0)        (v t cos th0 when |w| < W_EPS)
    y(t)  = y0 - v/w (cos th(t) - cos th0)        (v t sin th0 when |w| < W_EPS)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BURGER_RADIUS_M = 0.105  # TurtleBot3 Burger circle footprint (Nav2 uses 0.10) [m]
BURGER_LENGTH_M = 0.140  # footprint box length along x [m]
BURGER_WIDTH_M = 0.178  # footprint box width along y (wheels included) [m]
BURGER_BOX_X_M = -0.032  # box centre behind base_footprint (URDF base_link collision) [m]
W_EPS = 1e-6  # below this yaw rate the arc is a straight line [rad/s]


@dataclass(frozen=True)
class Footprint:
    """The robot's outline in its own frame: a circle of ``radius`` [m] or a box.

    ``kind`` is ``"circle"`` or ``"box"``; the box is ``length`` x ``width`` [m] centred at
    (``x_offset``, 0) in base_footprint.
    """

    kind: str = "circle"
    radius: float = BURGER_RADIUS_M
    length: float = BURGER_LENGTH_M
    width: float = BURGER_WIDTH_M
    x_offset: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("circle", "box"):
            raise ValueError(f"footprint kind: expected 'circle' or 'box', got {self.kind!r}")
        for name in ("radius", "length", "width"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v <= 2.0):
                raise ValueError(f"footprint {name}: must be in (0, 2] m, got {v!r}")

    @classmethod
    def burger_box(cls) -> Footprint:
        """The URDF outline 0.140 x 0.178 m centred 0.032 m behind the wheel axle."""
        return cls("box", length=BURGER_LENGTH_M, width=BURGER_WIDTH_M, x_offset=BURGER_BOX_X_M)

    @property
    def bounding_radius(self) -> float:
        """Radius [m] of the smallest origin-centred circle that holds the footprint."""
        if self.kind == "circle":
            return self.radius
        return math.hypot(abs(self.x_offset) + self.length / 2, self.width / 2)

    def distance(self, poses: np.ndarray, centers: np.ndarray, radii=0.0) -> np.ndarray:
        """Signed gap [m] between the footprint at each pose and each circle (point if radius 0).

        ``poses`` (K, 3), ``centers`` (M, 2), ``radii`` scalar or (M,); returns (K, M).
        Negative means overlap. For the box the gap is exact outside the box and a lower bound
        inside it.
        """
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        centers = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
        dx = centers[None, :, 0] - poses[:, None, 0]
        dy = centers[None, :, 1] - poses[:, None, 1]
        if self.kind == "circle":
            return np.hypot(dx, dy) - self.radius - radii
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        lx = c * dx + s * dy - self.x_offset
        ly = -s * dx + c * dy
        qx = np.abs(lx) - self.length / 2
        qy = np.abs(ly) - self.width / 2
        outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
        inside = np.minimum(np.maximum(qx, qy), 0.0)
        return outside + inside - radii


def arc_poses(
    pose: tuple[float, float, float], v: float, w: float, times: np.ndarray
) -> np.ndarray:
    """Poses (K, 3) reached at ``times`` [s] (K,) under the constant twist (v, w), exactly."""
    x0, y0, th0 = (float(p) for p in pose)
    t = np.asarray(times, dtype=np.float64)
    out = np.empty((len(t), 3))
    th = out[:, 2]
    np.multiply(t, w, out=th)
    th += th0
    if abs(w) < W_EPS:
        out[:, 0] = x0 + v * math.cos(th0) * t
        out[:, 1] = y0 + v * math.sin(th0) * t
    else:
        r = v / w
        out[:, 0] = x0 + r * (np.sin(th) - math.sin(th0))
        out[:, 1] = y0 - r * (np.cos(th) - math.cos(th0))
    return out


def arc_points(pose: tuple[float, float, float], cmds: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Positions (M, K, 2) [m] reached at ``times`` (K,) [s] under each constant twist of
    ``cmds`` (M, 2) = (v [m/s], w [rad/s]): :func:`arc_poses` for many commands at once, the
    same arithmetic (so the same numbers), without the headings."""
    x0, y0, th0 = (float(p) for p in pose)
    c = np.asarray(cmds, dtype=np.float64).reshape(-1, 2)
    t = np.asarray(times, dtype=np.float64)[None, :]
    v, w = c[:, :1], c[:, 1:]
    th = t * w + th0  # (M, K)
    straight = np.abs(w) < W_EPS
    r = v / np.where(straight, 1.0, w)
    out = np.empty((len(c), t.shape[1], 2))
    out[..., 0] = np.where(
        straight, x0 + v * math.cos(th0) * t, x0 + r * (np.sin(th) - math.sin(th0))
    )
    out[..., 1] = np.where(
        straight, y0 + v * math.sin(th0) * t, y0 - r * (np.cos(th) - math.cos(th0))
    )
    return out


def stopping_distance(v: float, t_response: float, a_brake: float, margin: float) -> float:
    """Protective-field length S [m] = |v| t_response + v^2 / (2 a_brake) + margin.

    ``v`` [m/s], ``t_response`` [s] (scanner + controller), ``a_brake`` [m/s^2], ``margin`` [m].
    """
    v = abs(v)
    return v * t_response + v * v / (2.0 * a_brake) + margin


def sample_times(v: float, w: float, horizon: float, ds: float, dth: float) -> np.ndarray:
    """Times [s] in [0, ``horizon``] spaced so each step moves <= ``ds`` [m] and <= ``dth`` [rad]."""
    rate = max(abs(v) / ds, abs(w) / dth, 1e-9)
    n = int(min(max(math.ceil(horizon * rate), 1), 400))
    return np.arange(n + 1) * (horizon / n)
