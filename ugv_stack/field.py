"""The field map: size, fence, crop rows (expanded to plants), stones, walking people, datum.

Shared by the simulator (what to build), the safety layer (where the plants are) and the
ground-station link (is a goal inside the field, WGS84 <-> field frame).

Field frame: origin at the south-west fence corner, x east, y north, metres (REP-103 ENU).
A YAML file looks like::

    name: demo-field
    size: [10.0, 8.0]
    datum: {lat: 19.1234, lon: 72.8361}      # optional
    crop_rows:
      - {start: [1.0, 1.5], end: [9.0, 1.5], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
    stones:
      - {center: [4.2, 3.1], radius: 0.15}
    people:
      - {waypoints: [[0.6, 0.6], [9.4, 0.6]], speed: 0.8, loop: true}

:func:`load_field` raises :class:`~ugv_stack.errors.FieldMapError` naming the key and the problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ugv_stack.errors import FieldMapError

EARTH_RADIUS_M = 6_378_137.0  # WGS84 equatorial radius [m]
PERSON_RADIUS_M = 0.25  # body radius of a walking person [m]
PERSON_HEIGHT_M = 1.7  # [m]


@dataclass(frozen=True)
class CropRow:
    start: tuple[float, float]
    end: tuple[float, float]
    plant_spacing: float = 0.30
    plant_radius: float = 0.08
    height: float = 0.5

    def plant_positions(self) -> np.ndarray:
        """Plant centres [m] from ``start`` to ``end`` every ``plant_spacing``, shape (n, 2)."""
        a, b = np.asarray(self.start), np.asarray(self.end)
        length = float(np.linalg.norm(b - a))
        n = int(math.floor(length / self.plant_spacing + 1e-9)) + 1
        t = np.arange(n) * self.plant_spacing / max(length, 1e-12)
        return a + t[:, None] * (b - a)


@dataclass(frozen=True)
class Stone:
    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class PersonPath:
    """A person walking ``waypoints`` [m] at ``speed`` [m/s], looping or back and forth."""

    waypoints: tuple[tuple[float, float], ...]
    speed: float = 0.8
    loop: bool = True
    radius: float = PERSON_RADIUS_M

    def polyline(self) -> np.ndarray:
        """The walked polyline, closed when ``loop`` and bounced (there and back) otherwise."""
        pts = np.asarray(self.waypoints, dtype=np.float64)
        if self.loop:
            return np.vstack([pts, pts[:1]])
        return np.vstack([pts, pts[-2::-1]])

    def position(self, t: float, phase: float = 0.0) -> np.ndarray:
        """Position [m] at time ``t`` [s]; ``phase`` [m] shifts the start along the path."""
        poly = self.polyline()
        seg = np.diff(poly, axis=0)
        lens = np.linalg.norm(seg, axis=1)
        total = float(lens.sum())
        if total <= 0:
            return poly[0].copy()
        s = (self.speed * t + phase) % total
        cum = np.concatenate([[0.0], np.cumsum(lens)])
        i = int(np.searchsorted(cum, s, side="right") - 1)
        i = min(max(i, 0), len(seg) - 1)
        u = (s - cum[i]) / max(lens[i], 1e-12)
        return poly[i] + u * seg[i]

    def velocity(self, t: float, phase: float = 0.0, dt: float = 1e-3) -> np.ndarray:
        return (self.position(t + dt, phase) - self.position(t, phase)) / dt


@dataclass(frozen=True)
class Datum:
    lat: float
    lon: float


@dataclass
class FieldMap:
    """A validated field. ``plants`` is (n, 2) [m], ``plant_radii`` / ``plant_heights`` (n,)."""

    name: str
    size: tuple[float, float]
    crop_rows: list[CropRow] = field(default_factory=list)
    stones: list[Stone] = field(default_factory=list)
    people: list[PersonPath] = field(default_factory=list)
    datum: Datum | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts, radii, heights, rows = [], [], [], []
        for r, row in enumerate(self.crop_rows):
            p = row.plant_positions()
            pts.append(p)
            radii.append(np.full(len(p), row.plant_radius))
            heights.append(np.full(len(p), row.height))
            rows.append(np.full(len(p), r))
        self.plants = np.vstack(pts) if pts else np.zeros((0, 2))
        self.plant_radii = np.concatenate(radii) if radii else np.zeros(0)
        self.plant_heights = np.concatenate(heights) if heights else np.zeros(0)
        self.plant_rows = np.concatenate(rows).astype(int) if rows else np.zeros(0, int)
        ids = []
        for r in range(len(self.crop_rows)):
            n = int((self.plant_rows == r).sum())
            ids += [f"R{r + 1}-P{i + 1}" for i in range(n)]
        self.plant_ids: list[str] = ids
        self.stone_centers = (
            np.array([s.center for s in self.stones], float) if self.stones else np.zeros((0, 2))
        )
        self.stone_radii = np.array([s.radius for s in self.stones], float)

    # -- geometry -----------------------------------------------------------------------
    @property
    def width(self) -> float:
        return float(self.size[0])

    @property
    def height(self) -> float:
        return float(self.size[1])

    def static_circles(self) -> tuple[np.ndarray, np.ndarray]:
        """All static round obstacles (plants then stones): centres (n, 2), radii (n,)."""
        return (
            np.vstack([self.plants, self.stone_centers]),
            np.concatenate([self.plant_radii, self.stone_radii]),
        )

    def inside(self, x: float, y: float, margin: float = 0.0) -> bool:
        return margin <= x <= self.width - margin and margin <= y <= self.height - margin

    def clearance(self, x: float, y: float) -> float:
        """Distance [m] from (x, y) to the nearest plant, stone or fence surface."""
        return float(self.clearance_at(np.float64(x), np.float64(y)))

    def clearance_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`clearance` [m] at many points (arrays of x, y [m], one shape), exact; only the
        obstacles that can be nearest to some point are compared with every point."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        out = np.minimum(np.minimum(x, y), np.minimum(self.width - x, self.height - y))
        c, r = self.static_circles()
        if not len(c) or not x.size:
            return out
        # Circles that could be the nearest for some point: within the bounding box's half
        # diagonal hd of the distance that the box's centre has to its nearest surface.
        cx, cy = 0.5 * (x.min() + x.max()), 0.5 * (y.min() + y.max())
        hd = 0.5 * math.hypot(x.max() - x.min(), y.max() - y.min())
        dc = np.hypot(c[:, 0] - cx, c[:, 1] - cy) - r
        near = dc - hd <= min(float(dc.min()) + hd, float(out.max()))
        if near.any():
            c, r = c[near], r[near]
            d = np.hypot(x[..., None] - c[:, 0], y[..., None] - c[:, 1]) - r
            out = np.minimum(out, d.min(axis=-1))
        return out

    def plant_clearance(self, x: float, y: float) -> float:
        """Distance [m] from (x, y) to the nearest plant surface (inf without plants)."""
        if len(self.plants) == 0:
            return math.inf
        d = np.hypot(self.plants[:, 0] - x, self.plants[:, 1] - y) - self.plant_radii
        return float(d.min())

    def plant_index(self, crop_id: str) -> int:
        try:
            return self.plant_ids.index(crop_id)
        except ValueError:
            raise FieldMapError(f"unknown crop_id {crop_id!r} in field {self.name!r}") from None

    # -- WGS84 --------------------------------------------------------------------------
    def latlon_to_xy(self, lat: float, lon: float) -> tuple[float, float]:
        """WGS84 -> field frame [m] (local equirectangular about the datum; < 1 mm over 100 m)."""
        if self.datum is None:
            raise FieldMapError(f"field {self.name!r} has no datum: cannot convert lat/lon")
        dlat = math.radians(lat - self.datum.lat)
        dlon = math.radians(lon - self.datum.lon)
        return (
            EARTH_RADIUS_M * dlon * math.cos(math.radians(self.datum.lat)),
            EARTH_RADIUS_M * dlat,
        )

    def xy_to_latlon(self, x: float, y: float) -> tuple[float, float]:
        if self.datum is None:
            raise FieldMapError(f"field {self.name!r} has no datum: cannot convert x/y")
        lat = self.datum.lat + math.degrees(y / EARTH_RADIUS_M)
        lon = self.datum.lon + math.degrees(
            x / (EARTH_RADIUS_M * math.cos(math.radians(self.datum.lat)))
        )
        return lat, lon

    # -- serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "size": [self.width, self.height]}
        if self.datum:
            d["datum"] = {"lat": self.datum.lat, "lon": self.datum.lon}
        d["crop_rows"] = [
            {
                "start": list(r.start),
                "end": list(r.end),
                "plant_spacing": r.plant_spacing,
                "plant_radius": r.plant_radius,
                "height": r.height,
            }
            for r in self.crop_rows
        ]
        d["stones"] = [{"center": list(s.center), "radius": s.radius} for s in self.stones]
        d["people"] = [
            {"waypoints": [list(w) for w in p.waypoints], "speed": p.speed, "loop": p.loop}
            for p in self.people
        ]
        return d

    def save(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))


# -- validation ---------------------------------------------------------------------------
def _num(v: Any, key: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise FieldMapError(f"{key}: expected a finite number, got {v!r}")
    if positive and v <= 0:
        raise FieldMapError(f"{key}: must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise FieldMapError(f"{key}: must be >= 0, got {v!r}")
    return float(v)


def _point(v: Any, key: str) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise FieldMapError(f"{key}: expected [x, y] in metres, got {v!r}")
    return (_num(v[0], f"{key}[0]"), _num(v[1], f"{key}[1]"))


def _mapping(v: Any, key: str) -> dict:
    if not isinstance(v, dict):
        raise FieldMapError(f"{key}: expected a mapping, got {type(v).__name__}")
    return v


def _list(d: dict, key: str) -> list:
    v = d.get(key, [])
    if v is None:
        return []
    if not isinstance(v, list):
        raise FieldMapError(f"{key}: expected a list, got {type(v).__name__}")
    return v


def _seg_point_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points p (n, 2) to segment a-b."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def field_from_dict(d: Any, source: str = "<field>") -> FieldMap:
    """Validate a parsed field document and build a :class:`FieldMap`."""
    d = _mapping(d, "field")
    name = d.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise FieldMapError(f"name: expected a non-empty string, got {name!r}")
    if "size" not in d:
        raise FieldMapError("size: missing (expected [x, y] in metres)")
    size = _point(d["size"], "size")
    if size[0] <= 0 or size[1] <= 0 or size[0] > 1000 or size[1] > 1000:
        raise FieldMapError(f"size: each side must be in (0, 1000] m, got {list(size)}")
    datum = None
    if d.get("datum") is not None:
        dd = _mapping(d["datum"], "datum")
        for k in ("lat", "lon"):
            if k not in dd:
                raise FieldMapError(f"datum.{k}: missing")
        lat, lon = _num(dd["lat"], "datum.lat"), _num(dd["lon"], "datum.lon")
        if not -90 <= lat <= 90 or not -180 <= lon <= 180:
            raise FieldMapError(f"datum: lat/lon out of range: {lat}, {lon}")
        datum = Datum(lat, lon)

    def in_field(p: tuple[float, float], key: str) -> None:
        if not (0 <= p[0] <= size[0] and 0 <= p[1] <= size[1]):
            raise FieldMapError(f"{key}: {list(p)} lies outside the field {list(size)}")

    rows = []
    for i, r in enumerate(_list(d, "crop_rows")):
        k = f"crop_rows[{i}]"
        r = _mapping(r, k)
        for req in ("start", "end"):
            if req not in r:
                raise FieldMapError(f"{k}.{req}: missing")
        start, end = _point(r["start"], f"{k}.start"), _point(r["end"], f"{k}.end")
        in_field(start, f"{k}.start")
        in_field(end, f"{k}.end")
        row = CropRow(
            start,
            end,
            _num(r.get("plant_spacing", 0.30), f"{k}.plant_spacing", positive=True),
            _num(r.get("plant_radius", 0.08), f"{k}.plant_radius", positive=True),
            _num(r.get("height", 0.5), f"{k}.height", positive=True),
        )
        if row.plant_spacing < 2 * row.plant_radius * 0.5:
            raise FieldMapError(f"{k}.plant_spacing: {row.plant_spacing} m is too dense")
        if len(row.plant_positions()) > 5000:
            raise FieldMapError(f"{k}: more than 5000 plants in one row")
        rows.append(row)
    stones = []
    for i, s in enumerate(_list(d, "stones")):
        k = f"stones[{i}]"
        s = _mapping(s, k)
        if "center" not in s:
            raise FieldMapError(f"{k}.center: missing")
        c = _point(s["center"], f"{k}.center")
        in_field(c, f"{k}.center")
        stones.append(Stone(c, _num(s.get("radius", 0.15), f"{k}.radius", positive=True)))
    people = []
    for i, p in enumerate(_list(d, "people")):
        k = f"people[{i}]"
        p = _mapping(p, k)
        wps = p.get("waypoints")
        if not isinstance(wps, list) or len(wps) < 2:
            raise FieldMapError(f"{k}.waypoints: expected a list of at least 2 [x, y] points")
        pts = tuple(_point(w, f"{k}.waypoints[{j}]") for j, w in enumerate(wps))
        for j, w in enumerate(pts):
            in_field(w, f"{k}.waypoints[{j}]")
        speed = _num(p.get("speed", 0.8), f"{k}.speed", positive=True)
        if speed > 3.0:
            raise FieldMapError(f"{k}.speed: {speed} m/s is not a walking speed (max 3)")
        loop = p.get("loop", True)
        if not isinstance(loop, bool):
            raise FieldMapError(f"{k}.loop: expected true or false, got {loop!r}")
        people.append(PersonPath(pts, speed, loop))
    known = {"name", "size", "datum", "crop_rows", "stones", "people"}
    fm = FieldMap(
        name, size, rows, stones, people, datum, {k: v for k, v in d.items() if k not in known}
    )
    # People walk in the lanes: their body never overlaps a plant.
    for i, p in enumerate(fm.people):
        poly = p.polyline()
        for j in range(len(poly) - 1):
            if len(fm.plants) == 0:
                break
            dist = _seg_point_dist(fm.plants, poly[j], poly[j + 1]) - fm.plant_radii
            if dist.min() < p.radius:
                q = fm.plants[int(np.argmin(dist))]
                raise FieldMapError(
                    f"people[{i}].waypoints: the leg {j} -> {j + 1} passes within "
                    f"{dist.min() + fm.plant_radii[int(np.argmin(dist))]:.2f} m of the plant at "
                    f"[{q[0]:.2f}, {q[1]:.2f}]; people must walk in the lanes"
                )
    return fm


def load_field(path: str | Path) -> FieldMap:
    """Load and validate a field YAML file."""
    path = Path(path)
    if not path.is_file():
        raise FieldMapError(f"{path}: field map file not found")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise FieldMapError(f"{path}: not valid YAML{where}") from None
    except UnicodeDecodeError as e:
        raise FieldMapError(f"{path}: not a text file (not UTF-8 at byte {e.start})") from None
    try:
        return field_from_dict(doc, str(path))
    except FieldMapError as e:
        raise FieldMapError(f"{path}: {e}") from None


DEMO_FIELD = Path(__file__).resolve().parent.parent / "deploy" / "fields" / "demo_field.yaml"
