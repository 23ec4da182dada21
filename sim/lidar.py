"""A 2-D analytic LiDAR: rays against circles (plants, stones, people) and the fence rectangle.

The scan plane is horizontal at the sensor's height; obstacles are vertical cylinders (circles in
the plane) and the four fence walls (the rectangle [0, W] x [0, H]). Output is a
:class:`ugv_stack.messages.Scan` with ROS LaserScan semantics (REP-117): +inf where no return
within ``range_max``, -inf for a return closer than ``range_min``, NaN for a dropped beam.

Exact (to float precision) without noise; about 10x faster than pybullet's batched ray test,
because only circles within ``range_max`` of the sensor are tested.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ugv_stack.messages import Header, Scan


@dataclass(frozen=True)
class LidarConfig:
    """Beam layout, range and noise of a 2-D LiDAR (defaults: ROBOTIS LDS-01 on a Burger).

    ``fov`` [rad] from ``angle_min`` [rad]; a full circle spaces ``beams`` by fov / beams,
    a partial one by fov / (beams - 1). ``range_min`` / ``range_max`` [m]; ``rate_hz`` [Hz];
    ``noise_std`` [m] Gaussian range noise; ``dropout`` probability a beam is NaN;
    ``negative_increment`` sweeps clockwise (angle_increment < 0).
    ``beams_range`` (lo, hi): when set, each scan draws its beam count in [lo, hi] (LDS-02).
    """

    beams: int = 360
    fov: float = 2 * math.pi
    angle_min: float = 0.0
    range_min: float = 0.12
    range_max: float = 3.5
    rate_hz: float = 5.0
    noise_std: float = 0.01
    dropout: float = 0.0
    negative_increment: bool = False
    beams_range: tuple[int, int] | None = None
    frame_id: str = "base_scan"

    def __post_init__(self) -> None:
        if self.beams < 2:
            raise ValueError(f"LidarConfig.beams: need >= 2 beams, got {self.beams}")
        if not 0 < self.fov <= 2 * math.pi + 1e-9:
            raise ValueError(f"LidarConfig.fov: must be in (0, 2*pi] rad, got {self.fov}")
        if not 0 <= self.range_min < self.range_max:
            raise ValueError("LidarConfig: need 0 <= range_min < range_max")
        if self.rate_hz <= 0:
            raise ValueError(f"LidarConfig.rate_hz: must be > 0, got {self.rate_hz}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"LidarConfig.dropout: must be in [0, 1), got {self.dropout}")

    @classmethod
    def lds01(cls) -> LidarConfig:
        """LDS-01 (HLS-LFCD): 360 beams of 1 deg, 0.12-3.5 m, 5 Hz, sigma 0.01 m."""
        return cls()

    @classmethod
    def lds02(cls, rng: np.random.Generator) -> LidarConfig:
        """LDS-02 (LD08): 0.16-8 m, the beam count varies scan to scan (about 380-460)."""
        return cls(
            beams=int(rng.integers(380, 461)),
            range_min=0.16,
            range_max=8.0,
            rate_hz=5.0,
            noise_std=0.015,
            beams_range=(380, 460),
        )

    def with_beams(self, beams: int) -> LidarConfig:
        return replace(self, beams=int(beams))

    @property
    def angle_increment(self) -> float:
        full = self.fov >= 2 * math.pi - 1e-9
        inc = self.fov / (self.beams if full else self.beams - 1)
        return -inc if self.negative_increment else inc

    def beam_angles(self) -> np.ndarray:
        """Beam angles [rad] in the scan frame."""
        return self.angle_min + self.angle_increment * np.arange(self.beams, dtype=np.float64)


LDS01 = LidarConfig()  # the default sensor


def cast_rays(
    origin: tuple[float, float],
    angles: np.ndarray,
    centers: np.ndarray,
    radii: np.ndarray,
    size: tuple[float, float],
    range_max: float,
) -> np.ndarray:
    """Exact hit distance [m] along each world-frame ray ``angles`` [rad] from ``origin`` [m].

    Circles ``centers`` (m, 2), ``radii`` (m,); the fence is the rectangle [0, W] x [0, H] seen
    from inside. Returns +inf beyond ``range_max``; 0 where the origin lies inside a circle.
    """
    ox, oy = float(origin[0]), float(origin[1])
    dx, dy = np.cos(angles), np.sin(angles)
    w, h = float(size[0]), float(size[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(dx > 0, (w - ox) / dx, np.where(dx < 0, -ox / dx, np.inf))
        ty = np.where(dy > 0, (h - oy) / dy, np.where(dy < 0, -oy / dy, np.inf))
    t = np.minimum(tx, ty)
    if not (0.0 <= ox <= w and 0.0 <= oy <= h):
        t = np.full_like(t, np.inf)  # outside the fence: the walls face away
    t = np.maximum(t, 0.0)
    if len(centers):
        rel = centers - (ox, oy)
        d2 = np.einsum("ij,ij->i", rel, rel)
        near = d2 < (range_max + radii) ** 2
        if near.any():
            rel, r2, d2 = rel[near], radii[near] ** 2, d2[near]
            b = np.outer(dx, rel[:, 0]) + np.outer(dy, rel[:, 1])  # (n, m) projection
            disc = b * b - (d2 - r2)
            with np.errstate(invalid="ignore"):
                hit = b - np.sqrt(disc)
            inside = d2 < r2
            hit = np.where(inside, 0.0, hit)
            hit = np.where((disc >= 0) & ((hit >= 0) | inside), hit, np.inf)
            t = np.minimum(t, hit.min(axis=1))
    return np.where(t > range_max, np.inf, t)


def cast_uniform(
    origin: tuple[float, float],
    angle0: float,
    increment: float,
    beams: int,
    centers: np.ndarray,
    radii: np.ndarray,
    size: tuple[float, float],
    range_max: float,
) -> np.ndarray:
    """:func:`cast_rays` for evenly spaced rays ``angle0 + i * increment`` [rad], faster.

    Each circle is tested only against the beams inside its angular span asin(r / d), so the
    cost grows with the number of (beam, circle) hits instead of beams x circles.
    """
    angles = angle0 + increment * np.arange(beams, dtype=np.float64)
    t = cast_rays(origin, angles, _EMPTY_C, _EMPTY_R, size, range_max)
    if not len(centers):
        return t
    ox, oy = float(origin[0]), float(origin[1])
    rel = centers - (ox, oy)
    d2 = np.einsum("ij,ij->i", rel, rel)
    near = d2 < (range_max + radii) ** 2
    if not near.any():
        return t
    rel, r, d2 = rel[near], radii[near], d2[near]
    inside = d2 <= r * r
    if inside.any():
        return np.zeros(beams)  # the sensor is inside an obstacle: everything at 0
    d = np.sqrt(d2)
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    half = np.arcsin(np.minimum(r / d, 1.0))
    step = abs(increment)
    full = abs(increment) * beams >= 2 * math.pi - 1e-9
    # Fractional beam index of each bearing, measured along the sweep direction.
    centre = ((bearing - angle0) * np.sign(increment)) % (2 * math.pi) / step
    lo = np.ceil(centre - half / step - 1e-9).astype(np.int64)
    hi = np.floor(centre + half / step + 1e-9).astype(np.int64)
    count = np.maximum(hi - lo + 1, 0)
    total = int(count.sum())
    if total == 0:
        return t
    which = np.repeat(np.arange(len(r)), count)
    offs = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    beam = lo[which] + offs
    if full:
        beam %= beams
    else:
        beam = np.where(beam >= beams, beam - int(round(2 * math.pi / step)), beam)
        ok = (beam >= 0) & (beam < beams)
        beam, which = beam[ok], which[ok]
    a = angles[beam]
    rx, ry = rel[which, 0], rel[which, 1]
    b = np.cos(a) * rx + np.sin(a) * ry
    disc = b * b - (d2[which] - r[which] ** 2)
    hit = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0.0)), np.inf)
    hit = np.where(hit >= 0, hit, np.inf)
    np.minimum.at(t, beam, hit)
    return np.where(t > range_max, np.inf, t)


_EMPTY_C = np.zeros((0, 2))
_EMPTY_R = np.zeros(0)


class Lidar:
    """Produces :class:`Scan` messages from circles and the fence with ``config`` noise."""

    def __init__(self, config: LidarConfig = LDS01) -> None:
        self.config = config

    def scan(
        self,
        sensor_pose: tuple[float, float, float],
        centers: np.ndarray,
        radii: np.ndarray,
        size: tuple[float, float],
        stamp: float,
        rng: np.random.Generator | None = None,
        noise_std: float | None = None,
        dropout: float | None = None,
    ) -> Scan:
        """One scan from ``sensor_pose`` (x [m], y [m], yaw [rad]) in the field frame.

        ``noise_std`` / ``dropout`` override the config (domain randomisation); noise and
        dropout need ``rng``.
        """
        cfg = self.config
        beams = cfg.beams
        if cfg.beams_range is not None and rng is not None:
            beams = int(rng.integers(cfg.beams_range[0], cfg.beams_range[1] + 1))
        inc = cfg.with_beams(beams).angle_increment
        x, y, yaw = sensor_pose
        r = cast_uniform(
            (x, y), cfg.angle_min + yaw, inc, beams, centers, radii, size, cfg.range_max
        )
        sigma = cfg.noise_std if noise_std is None else noise_std
        p_drop = cfg.dropout if dropout is None else dropout
        if rng is not None and sigma > 0:
            r = r + rng.normal(0.0, sigma, beams)  # inf + noise stays inf
            r = np.where(r > cfg.range_max, np.inf, r)
        r = np.where(r < cfg.range_min, -np.inf, r)
        if rng is not None and p_drop > 0:
            r = np.where(rng.random(beams) < p_drop, np.nan, r)
        scan_time = 1.0 / cfg.rate_hz
        return Scan(
            header=Header(stamp, cfg.frame_id),
            angle_min=cfg.angle_min,
            angle_max=cfg.angle_min + inc * (beams - 1),
            angle_increment=inc,
            range_min=cfg.range_min,
            range_max=cfg.range_max,
            ranges=r.astype(np.float32),
            time_increment=scan_time / beams,
            scan_time=scan_time,
        )
