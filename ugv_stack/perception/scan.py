"""LaserScan cleaning and reduction to angular sectors.

The same function feeds the policy in the simulator and on the robot, whatever the LiDAR:
any beam count, positive or negative increment, any ``angle_min`` (LDS-01, LDS-02, RPLIDAR).

Beam semantics (REP-117): +inf = no return within range (free up to ``range_max``);
-inf = too close (treated as an obstacle at ``range_min``: fail closed); NaN, 0, and values outside
[range_min, range_max] are invalid. Returns inside the robot's own footprint are invalid too.

Sector ``k`` of ``n`` covers robot-frame angles [-fov/2 + k*fov/n, -fov/2 + (k+1)*fov/n) [rad]
(sector 0 starts behind-right for a 360 deg fov; the front is the middle sector boundary).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from ugv_stack.jit import kernel
from ugv_stack.messages import Header, Scan

T = TypeVar("T")

SELF_RADIUS_M = 0.06  # returns closer than this to the LiDAR are the robot itself [m]
UNKNOWN_FRACTION = 0.5  # a sector with more invalid beams than this is unknown


@dataclass(frozen=True)
class CleanScan:
    """A cleaned scan: per beam angle [rad] (robot-frame orientation), range [m], validity.

    Angles and ranges are about the sensor, which sits at ``origin`` (x, y) [m] in the robot
    frame (base_scan in base_footprint); :meth:`points` gives robot-frame points.
    """

    angles: np.ndarray  # wrapped to [-pi, pi)
    ranges: np.ndarray  # metres; +inf beams set to range_max; invalid beams NaN
    valid: np.ndarray  # bool
    free: np.ndarray  # bool: +inf beams (no return up to range_max)
    range_max: float
    stamp: float
    origin: tuple[float, float] = (0.0, 0.0)

    def points(self) -> np.ndarray:
        """Valid returns (not free beams) as (n, 2) points [m] in the robot frame.

        Computed once per scan (the supervisor asks on every decision) and read-only."""
        pts = self.__dict__.get("_points")
        if pts is None:
            cos_a, sin_a = _trig(self.angles)
            pts = _points_kernel(
                self.ranges, self.valid, self.free, cos_a, sin_a, *map(float, self.origin)
            )
            pts.flags.writeable = False
            self.__dict__["_points"] = pts  # a cache, not a field: bypasses frozen on purpose
        return pts


_derived_cache: dict[tuple[str, int], tuple[np.ndarray, object]] = {}


def per_angle_table(angles: np.ndarray, name: str, compute: Callable[[np.ndarray], T]) -> T:
    """``compute(angles)``, remembered under ``name`` for the shared read-only angle tables of
    :func:`beam_angles` (one per scan geometry); computed afresh for any other array."""
    key = (name, id(angles))
    hit = _derived_cache.get(key)
    if hit is not None and hit[0] is angles:
        return hit[1]  # type: ignore[return-value]
    value = compute(angles)
    if not angles.flags.writeable:
        if len(_derived_cache) >= 4 * _CACHE_SIZE:
            _derived_cache.clear()
        _derived_cache[key] = (angles, value)
    return value


def _cos_sin(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.ascontiguousarray(angles, dtype=np.float64)
    return np.cos(a), np.sin(a)


def _trig(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """numpy's cos and sin of the beam angles (remembered per scan geometry)."""
    return per_angle_table(angles, "trig", _cos_sin)


@kernel
def _points_kernel(ranges, valid, free, cos_a, sin_a, ox, oy):
    """Robot-frame points (n, 2) [m] of the beams that are valid and not free, in beam order:
    ``range * (cos, sin)`` of the beam angle, plus the sensor's ``origin`` (ox, oy)."""
    n = 0
    for i in range(ranges.shape[0]):
        if valid[i] and not free[i]:
            n += 1
    out = np.empty((n, 2))
    k = 0
    shifted = ox != 0.0 or oy != 0.0
    for i in range(ranges.shape[0]):
        if valid[i] and not free[i]:
            x, y = ranges[i] * cos_a[i], ranges[i] * sin_a[i]
            out[k, 0], out[k, 1] = (x + ox, y + oy) if shifted else (x, y)
            k += 1
    return out


@dataclass(frozen=True)
class Sectors:
    """Per-sector minimum range [m], invalid fraction and the unknown flag."""

    minima: np.ndarray  # [m]; range_max where the sector is free or unknown
    invalid_fraction: np.ndarray
    unknown: np.ndarray  # bool
    centers: np.ndarray  # sector centre angles [rad], robot frame
    range_max: float


_CACHE_SIZE = 8  # scan geometries remembered (one per LiDAR / yaw offset in practice)
_angle_cache: dict[tuple[int, float, float, float], np.ndarray] = {}


def beam_angles(n: int, angle_min: float, angle_increment: float, yaw_offset: float = 0.0):
    """Robot-frame beam angles [rad], wrapped to [-pi, pi); cached per scan geometry.

    The array is shared between scans of the same geometry and is read-only.
    """
    key = (n, float(angle_min), float(angle_increment), float(yaw_offset))
    a = _angle_cache.get(key)
    if a is None:
        a = angle_min + angle_increment * np.arange(n) + yaw_offset
        a = (a + np.pi) % (2 * np.pi) - np.pi
        a.flags.writeable = False
        if len(_angle_cache) >= _CACHE_SIZE:
            _angle_cache.clear()
        _angle_cache[key] = a
    return a


def clean_scan(
    scan: Scan,
    *,
    yaw_offset: float = 0.0,
    self_radius: float = SELF_RADIUS_M,
    max_range: float | None = None,
    far_is_free: bool = False,
    origin: tuple[float, float] = (0.0, 0.0),
) -> CleanScan:
    """Clean ``scan``; ``yaw_offset`` [rad] rotates the scan frame into the robot frame and
    ``origin`` (x, y) [m] is the sensor's position in it.

    ``max_range`` caps the usable range (defaults to ``scan.range_max``; LDS-02 drivers report
    100 m although the sensor reaches 8 m). ``far_is_free`` treats finite returns beyond the
    driver's ``range_max`` as free space instead of invalid (some RPLIDAR drivers report 18 m
    returns with range_max 12 m); off by default, as REP-117 says they are invalid.
    The returned ``angles`` array is cached per scan geometry (shared, read-only).
    """
    r = np.array(scan.ranges, dtype=np.float64).reshape(-1)  # a copy: contiguous, writable
    n = len(r)
    rmin = float(scan.range_min) if math.isfinite(scan.range_min) else 0.0
    rmax = float(scan.range_max) if math.isfinite(scan.range_max) and scan.range_max > 0 else 3.5
    if max_range is not None:
        rmax = min(rmax, max_range)
    if n == 0 or not math.isfinite(scan.angle_min) or not math.isfinite(scan.angle_increment):
        empty = np.zeros(0)
        return CleanScan(
            empty, empty, empty.astype(bool), empty.astype(bool), rmax, scan.header.stamp, origin
        )
    angles = beam_angles(n, scan.angle_min, scan.angle_increment, yaw_offset)
    far_limit = np.inf if far_is_free else float(scan.range_max)
    out, valid, free = _clean_kernel(r, max(rmin, self_radius), rmax, far_limit, max(rmin, 0.0))
    origin = (float(origin[0]), float(origin[1]))
    return CleanScan(angles, out, valid, free, rmax, scan.header.stamp, origin)


@kernel
def _clean_kernel(r, lo, rmax, far_limit, close_value):
    """Per beam of ``r`` [m]: in range ``[lo, rmax]`` (and > 0) keeps its range; +inf, or a
    finite range in ``(rmax, far_limit]``, is free (``rmax``); -inf is too close
    (``close_value``); anything else (NaN, 0, out of range) is invalid (NaN). Returns
    (ranges, valid, free)."""
    n = r.shape[0]
    out = np.empty(n)
    valid = np.zeros(n, np.bool_)
    free = np.zeros(n, np.bool_)
    for i in range(n):
        x = r[i]
        if math.isfinite(x):
            if x > 0.0 and x >= lo and x <= rmax:
                out[i] = x
                valid[i] = True
            elif x > rmax and x <= far_limit:
                out[i] = rmax
                valid[i] = free[i] = True
            else:
                out[i] = math.nan
        elif x > 0.0:  # +inf
            out[i] = rmax
            valid[i] = free[i] = True
        elif x < 0.0:  # -inf
            out[i] = close_value
            valid[i] = True
        else:
            out[i] = math.nan
    return out, valid, free


def scan_sectors(
    clean: CleanScan,
    n_sectors: int = 40,
    fov: float = 2 * math.pi,
    unknown_fraction: float = UNKNOWN_FRACTION,
) -> Sectors:
    """Reduce a cleaned scan to ``n_sectors`` minima over ``fov`` [rad] centred on the front."""
    width = fov / n_sectors
    centers = -fov / 2 + width * (np.arange(n_sectors) + 0.5)
    minima, invalid_fraction = _sector_kernel(
        clean.angles,
        clean.ranges,
        clean.valid,
        n_sectors,
        float(fov),
        width,
        fov >= 2 * math.pi - 1e-9,
        float(clean.range_max),
    )
    unknown = invalid_fraction > unknown_fraction
    return Sectors(minima, invalid_fraction, unknown, centers, clean.range_max)


@kernel
def _sector_kernel(angles, ranges, valid, n, fov, width, full, range_max):
    """Per sector of :func:`scan_sectors`: the smallest valid range (at most ``range_max``;
    ``range_max`` where none) and the share of invalid beams (1 where no beam falls in it).
    Beam ``i`` falls in sector ``floor((angles[i] + fov / 2) / width)``, modulo ``n`` when the
    sectors cover the full circle (``full``); beams outside the fov count nowhere."""
    mins = np.full(n, np.inf)
    bad = np.zeros(n)
    counts = np.zeros(n, np.int64)
    for i in range(angles.shape[0]):
        k = int(np.floor((angles[i] + fov / 2) / width))
        if full:
            k %= n
        if k < 0 or k >= n:
            continue
        counts[k] += 1
        if valid[i]:
            if ranges[i] < mins[k]:
                mins[k] = ranges[i]
        else:
            bad[k] += 1.0
    minima = np.empty(n)
    frac = np.empty(n)
    for k in range(n):
        minima[k] = min(mins[k], range_max) if math.isfinite(mins[k]) else range_max
        frac[k] = bad[k] / max(counts[k], 1) if counts[k] > 0 else 1.0
    return minima, frac


def warm_up() -> CleanScan:
    """Compile (or load) this module's kernels now (for the argument types a scan gives them),
    not on a control loop's first scan; returns the small cleaned scan it used."""
    clean = clean_scan(Scan(Header(0.0), -math.pi, math.pi, math.pi / 4, 0.1, 3.5, np.ones(8)))
    scan_sectors(clean, 8)
    clean.points()
    return clean


class SectorMedian:
    """Optional temporal median over the last ``n`` sector vectors (odd ``n``)."""

    def __init__(self, n: int = 3) -> None:
        if n < 1 or n % 2 == 0:
            raise ValueError(f"SectorMedian: n must be odd and >= 1, got {n}")
        self.n = n
        self._hist: list[np.ndarray] = []

    def __call__(self, minima: np.ndarray) -> np.ndarray:
        if self._hist and self._hist[-1].shape != minima.shape:
            self._hist.clear()
        self._hist.append(np.asarray(minima, float))
        self._hist = self._hist[-self.n :]
        return np.median(np.stack(self._hist), axis=0)
