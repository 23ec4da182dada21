"""Goal payloads (schema ``ugv.goal/1``): parse, validate against the field, normalise to Goal.

A goal object::

    {"schema": "ugv.goal/1", "goal_id": "<UUID>", "crop_id": "R3-P17",
     "x": 3.2, "y": 4.1,                      # field frame [m], or "lat"/"lon" (WGS84 degrees)
     "priority": 2, "disease": "leaf_blight", "confidence": 0.93,
     "created_at": 1718000000.0, "expires_at": 1718003600.0}   # UNIX time [s]; expires optional

A message body is one goal object, ``{"schema": "ugv.goal/1", "goals": [...]}``, or a GeoJSON
FeatureCollection of Point features (``coordinates: [lon, lat]``, RFC 7946) whose ``properties``
hold the other members. Every problem raises :class:`~ugv_stack.goals.reasons.Reject` with a
reason code from :mod:`ugv_stack.goals.reasons`.
"""

from __future__ import annotations

import json
import math
import uuid
from typing import Any

import numpy as np

from ugv_stack.errors import FieldMapError
from ugv_stack.field import FieldMap
from ugv_stack.goals import reasons as R
from ugv_stack.goals.reasons import Reject
from ugv_stack.goals.signing import content_hash
from ugv_stack.messages import Goal
from ugv_stack.planning import INFLATION_M

GOAL_SCHEMA = "ugv.goal/1"
MAX_PAYLOAD_BYTES = 64 * 1024  # larger messages are refused unread
MAX_GOALS_PER_MESSAGE = 500
MAX_PRIORITY = 100  # priority is an int in [0, MAX_PRIORITY]; higher is served first
MAX_TEXT = 64  # longest crop_id / disease label [characters]
DEFAULT_CLEARANCE_M = INFLATION_M  # spray point to plant/stone/fence surface [m], as the planner
_KNOWN = {
    "schema",
    "goal_id",
    "crop_id",
    "x",
    "y",
    "lat",
    "lon",
    "priority",
    "disease",
    "confidence",
    "created_at",
    "expires_at",
}


def _no_constants(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def _finite_float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"{text} is out of range for a number")
    return v


def strict_loads(text: str) -> Any:
    """``json.loads`` that refuses what JSON does not have (NaN, Infinity, numbers that overflow
    to inf) and over-deep nesting: ValueError, RecursionError included, for all of them."""
    try:
        return json.loads(text, parse_constant=_no_constants, parse_float=_finite_float)
    except RecursionError:
        raise ValueError("nested too deep") from None


def parse_json(raw: bytes) -> Any:
    """Decode a payload: ``too_large`` over 64 KiB, ``not_json`` unless strict UTF-8 JSON."""
    if len(raw) > MAX_PAYLOAD_BYTES:
        raise Reject(R.TOO_LARGE, f"{len(raw)} bytes; the limit is {MAX_PAYLOAD_BYTES}")
    try:
        return strict_loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise Reject(R.NOT_JSON, f"not UTF-8 at byte {e.start}") from None
    except json.JSONDecodeError as e:
        raise Reject(R.NOT_JSON, f"{e.msg} at line {e.lineno} column {e.colno}") from None
    except ValueError as e:  # NaN / Infinity / overflow / nesting, from strict_loads
        raise Reject(R.NOT_JSON, str(e)[:80]) from None


def goal_items(body: Any) -> list[dict | Reject]:
    """Split a message body into goal objects; a bad feature becomes a :class:`Reject` in place."""
    if not isinstance(body, dict):
        raise Reject(R.WRONG_TYPE, f"body: expected an object, got {type(body).__name__}")
    if body.get("type") == "FeatureCollection":
        feats = body.get("features")
        if not isinstance(feats, list):
            raise Reject(R.WRONG_TYPE, "features: expected a list")
        _check_count(len(feats))
        return [_feature(f, i) for i, f in enumerate(feats)]
    if "goals" in body:
        _check_schema(body)
        goals = body["goals"]
        if not isinstance(goals, list):
            raise Reject(R.WRONG_TYPE, "goals: expected a list")
        _check_count(len(goals))
        return [
            {"schema": GOAL_SCHEMA, **g}
            if isinstance(g, dict)
            else Reject(R.WRONG_TYPE, f"goals[{i}]: expected an object, got {type(g).__name__}")
            for i, g in enumerate(goals)
        ]
    return [body]


def _check_count(n: int) -> None:
    if n == 0:
        raise Reject(R.MISSING_FIELD, "no goals in the message")
    if n > MAX_GOALS_PER_MESSAGE:
        raise Reject(R.TOO_MANY, f"{n} goals; at most {MAX_GOALS_PER_MESSAGE} per message")


def _check_schema(d: dict) -> None:
    if "schema" not in d:
        raise Reject(R.MISSING_FIELD, "schema")
    if d["schema"] != GOAL_SCHEMA:
        raise Reject(R.UNKNOWN_SCHEMA, f"schema {d['schema']!r}; this robot speaks {GOAL_SCHEMA!r}")


def _feature(f: Any, i: int) -> dict | Reject:
    k = f"features[{i}]"
    if not isinstance(f, dict) or f.get("type") != "Feature":
        return Reject(R.WRONG_TYPE, f"{k}: expected a GeoJSON Feature")
    props = f.get("properties")
    if not isinstance(props, dict):
        return Reject(R.WRONG_TYPE, f"{k}.properties: expected an object")
    item = {"schema": GOAL_SCHEMA, **props}
    geom = f.get("geometry")
    if geom is None and ("x" in props or "lat" in props):
        return item  # position given in the properties
    if not isinstance(geom, dict) or geom.get("type") != "Point":
        return Reject(R.WRONG_TYPE, f"{k}.geometry: expected a Point")
    c = geom.get("coordinates")
    if not isinstance(c, list) or len(c) not in (2, 3):
        return Reject(R.WRONG_TYPE, f"{k}.geometry.coordinates: expected [lon, lat]")
    item["lon"], item["lat"] = c[0], c[1]
    return item


def _number(d: dict, key: str, default: Any = ...) -> float | None:
    if key not in d or d[key] is None:
        if default is ...:
            raise Reject(R.MISSING_FIELD, key)
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise Reject(R.WRONG_TYPE, f"{key}: expected a number, got {type(v).__name__}")
    if not math.isfinite(v):
        raise Reject(R.BAD_VALUE, f"{key}: not finite")
    return float(v)


def _text(d: dict, key: str, default: str | None = None) -> str:
    if key not in d:
        if default is None:
            raise Reject(R.MISSING_FIELD, key)
        return default
    v = d[key]
    if not isinstance(v, str):
        raise Reject(R.WRONG_TYPE, f"{key}: expected a string, got {type(v).__name__}")
    if len(v) > MAX_TEXT or not v.isprintable():
        raise Reject(R.BAD_VALUE, f"{key}: at most {MAX_TEXT} printable characters")
    return v


def _position(d: dict, field: FieldMap) -> tuple[float, float, dict]:
    has_xy = "x" in d or "y" in d
    has_ll = "lat" in d or "lon" in d
    if has_xy and has_ll:
        raise Reject(R.BAD_VALUE, "give x/y or lat/lon, not both")
    if has_ll:
        lat, lon = _number(d, "lat"), _number(d, "lon")
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise Reject(R.BAD_VALUE, f"lat/lon out of range: {lat}, {lon}")
        try:
            x, y = field.latlon_to_xy(lat, lon)
        except FieldMapError as e:
            raise Reject(R.NO_DATUM, str(e)) from None
        return x, y, {"lat": lat, "lon": lon}
    if not has_xy:
        raise Reject(R.MISSING_FIELD, "x/y (field frame, m) or lat/lon (WGS84)")
    return _number(d, "x"), _number(d, "y"), {}


def check_reachable(field: FieldMap, x: float, y: float, clearance_m: float) -> None:
    """``outside_field`` / ``in_clearance`` unless a robot can stand at (x, y) [m]."""
    if not field.inside(x, y):
        raise Reject(
            R.OUTSIDE_FIELD,
            f"({x:.2f}, {y:.2f}) m is outside the {field.width:g} x {field.height:g} m field",
        )
    fence = min(x, y, field.width - x, field.height - y)
    if fence < clearance_m:
        raise Reject(
            R.OUTSIDE_FIELD,
            f"({x:.2f}, {y:.2f}) m is {fence:.2f} m from the fence (< {clearance_m:g})",
        )
    centres, radii = field.static_circles()
    if len(centres) == 0:
        return
    d = np.hypot(centres[:, 0] - x, centres[:, 1] - y) - radii
    i = int(np.argmin(d))
    if d[i] < clearance_m:
        n = len(field.plants)
        what = f"plant {field.plant_ids[i]}" if i < n else f"stone {i - n}"
        where = f"inside {what}" if d[i] < 0 else f"{d[i]:.2f} m from {what}"
        raise Reject(R.IN_CLEARANCE, f"({x:.2f}, {y:.2f}) m is {where} (needs {clearance_m:g} m)")


def validate_goal(
    item: dict, field: FieldMap, now: float, clearance_m: float = DEFAULT_CLEARANCE_M
) -> tuple[Goal, str]:
    """Validate one goal object; return the normalised Goal and its content hash."""
    if not isinstance(item, dict):
        raise Reject(R.WRONG_TYPE, f"goal: expected an object, got {type(item).__name__}")
    _check_schema(item)
    gid = _text(item, "goal_id")
    try:
        gid = str(uuid.UUID(gid))
    except ValueError:
        raise Reject(R.BAD_VALUE, f"goal_id: {gid!r} is not a UUID") from None
    crop = _text(item, "crop_id")
    if not crop:
        raise Reject(R.BAD_VALUE, "crop_id: empty")
    prio = item.get("priority", 0)
    if isinstance(prio, bool) or not isinstance(prio, int):
        raise Reject(R.WRONG_TYPE, f"priority: expected an integer, got {type(prio).__name__}")
    if not 0 <= prio <= MAX_PRIORITY:
        raise Reject(R.BAD_VALUE, f"priority: {prio} not in [0, {MAX_PRIORITY}]")
    disease = _text(item, "disease", "")
    conf = _number(item, "confidence", 1.0)
    if not 0.0 <= conf <= 1.0:
        raise Reject(R.BAD_VALUE, f"confidence: {conf} not in [0, 1]")
    created = _number(item, "created_at")
    if created <= 0:
        raise Reject(R.BAD_VALUE, "created_at: expected UNIX time [s]")
    expires = _number(item, "expires_at", None)
    if expires is not None and expires <= created:
        raise Reject(R.BAD_VALUE, "expires_at: not after created_at")
    x, y, where = _position(item, field)
    extra = {**where, **{k: v for k, v in item.items() if k not in _KNOWN}}
    if expires is not None and expires <= now:
        raise Reject(R.EXPIRED, f"expired {now - expires:.1f} s ago")
    check_reachable(field, x, y, clearance_m)
    goal = Goal(gid, x, y, crop, prio, disease, conf, created, expires, extra)
    try:
        return goal, content_hash(goal_to_dict(goal))
    except ValueError:  # an extra member held 1e999 (parsed as infinity)
        raise Reject(R.BAD_VALUE, "a member is not a finite number") from None


def goal_to_dict(g: Goal) -> dict:
    """A Goal as a JSON-ready object (the stored form; ``extra`` holds lat/lon if given)."""
    return {
        "goal_id": g.goal_id,
        "x": g.x,
        "y": g.y,
        "crop_id": g.crop_id,
        "priority": g.priority,
        "disease": g.disease,
        "confidence": g.confidence,
        "created_at": g.created_at,
        "expires_at": g.expires_at,
        "extra": dict(g.extra),
    }


def goal_from_dict(d: dict) -> Goal:
    """Inverse of :func:`goal_to_dict`."""
    return Goal(
        d["goal_id"],
        float(d["x"]),
        float(d["y"]),
        d.get("crop_id", ""),
        int(d.get("priority", 0)),
        d.get("disease", ""),
        float(d.get("confidence", 1.0)),
        float(d.get("created_at", 0.0)),
        None if d.get("expires_at") is None else float(d["expires_at"]),
        dict(d.get("extra") or {}),
    )
