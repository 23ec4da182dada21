"""Where the robot's odometry frame lies in the field, saved for ``run --ros --start resume``.

A ROS robot's odometry frame outlives the onboard service: after the service is restarted under a
running turtlebot3_node, ``map -> odom`` is still what it was. The service saves it, with the
robot's odometry pose and the identity of the /odom publisher (its rmw_zenoh GID and the
sequence number of its last sample), in the goal queue's SQLite file; a restarted service takes
it back only while the odometry demonstrably continues: the same publisher, a later sequence
number, and a pose within RESUME_MAX_M of the saved one. A restarted turtlebot3_node has a new
GID and starts its sequence again, so its new odometry frame is never mistaken for the old one.
The anchor is also tied to the robot's name, its namespace and the field map.

:class:`AnchorStore` writes on a thread and a connection of its own with a short busy timeout, so
the control loop never waits on the disk; a failed write is counted and reported, never raised.
"""

from __future__ import annotations

import hashlib
import json
import math
import sqlite3
import threading
from dataclasses import asdict, dataclass
from pathlib import Path

from ugv_stack.messages import Pose2D

# The robot's first odometry after the restart must lie this close to the saved pose [m]: saved
# every second, then the watchdog's 0.5 s and braking, at most 0.22 m/s.
RESUME_MAX_M = 0.5


def field_fingerprint(fm) -> str:
    """A short hash of a field map's content (the anchor belongs to one field)."""
    text = json.dumps(fm.to_dict(), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class SavedAnchor:
    """``map -> odom`` with what proves the odometry frame is still the same one."""

    map_from_odom: Pose2D
    odom: Pose2D  # the robot's odometry pose when saved (odom frame)
    odom_gid: str  # the /odom publisher's GID (hex)
    odom_seq: int  # the sequence number of its last sample then
    robot: str
    namespace: str
    field: str  # field_fingerprint of the field map
    t: float  # wall time when saved [s]

    def refusal(self, gid: str | None, seq: int | None, pose: Pose2D) -> str:
        """Why the robot's odometry now (publisher ``gid``/``seq``, ``pose``) does not continue
        this anchor's; "" when it does."""
        restart = "did turtlebot3_node restart? Give --start x,y,yaw where the robot stands"
        if gid is None or seq is None:
            return f"the robot's odometry carries no publisher id, so it cannot be shown to continue the saved anchor's: {restart}"
        if gid != self.odom_gid or seq <= self.odom_seq:
            return f"the robot's odometry comes from another publisher than the saved anchor's: {restart}"
        d = math.hypot(pose.x - self.odom.x, pose.y - self.odom.y)
        if not d <= RESUME_MAX_M:
            return (
                f"the robot's odometry ({pose.x:.2f}, {pose.y:.2f}) lies {d:.2f} m from the saved "
                f"({self.odom.x:.2f}, {self.odom.y:.2f}), more than {RESUME_MAX_M} m: {restart}"
            )
        return ""


def _to_json(a: SavedAnchor) -> str:
    d = asdict(a)
    d["map_from_odom"] = [a.map_from_odom.x, a.map_from_odom.y, a.map_from_odom.yaw]
    d["odom"] = [a.odom.x, a.odom.y, a.odom.yaw]
    return json.dumps(d)


def _from_json(text: str) -> SavedAnchor | None:
    try:
        d = json.loads(text)
        mo, od = (Pose2D(*(float(v) for v in d[k])) for k in ("map_from_odom", "odom"))
        if not all(math.isfinite(v) for p in (mo, od) for v in (p.x, p.y, p.yaw)):
            return None
        return SavedAnchor(
            mo,
            od,
            str(d["odom_gid"]),
            int(d["odom_seq"]),
            str(d["robot"]),
            str(d["namespace"]),
            str(d["field"]),
            float(d["t"]),
        )
    except (ValueError, TypeError, KeyError):
        return None


class AnchorStore:
    """The saved anchor in the queue file ``path`` (its ``meta`` table, key ``anchor``)."""

    def __init__(self, path: str | Path, busy_timeout_s: float = 0.2) -> None:
        self.path = Path(path)
        self._db = sqlite3.connect(
            str(self.path), isolation_level=None, check_same_thread=False, timeout=busy_timeout_s
        )
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)"
        )
        self.saved = 0
        self.failed = 0
        self.error = ""  # the last failed write's reason
        self._pending: SavedAnchor | None = None
        self._cv = threading.Condition()
        self._closing = False
        self._thread: threading.Thread | None = None

    def load(self) -> SavedAnchor | None:
        """The saved anchor, or None (none saved, or damaged)."""
        row = self._db.execute("SELECT value FROM meta WHERE key='anchor'").fetchone()
        return None if row is None else _from_json(row[0])

    def save(self, a: SavedAnchor) -> bool:
        """Write ``a`` now; False (counted, ``error`` set) when the disk or a lock says no."""
        try:
            self._db.execute("INSERT OR REPLACE INTO meta VALUES ('anchor', ?)", (_to_json(a),))
            self.saved += 1
            return True
        except sqlite3.Error as e:
            self.failed += 1
            self.error = f"{type(e).__name__}: {e}"
            return False

    # -- background writing -------------------------------------------------------------------
    def offer(self, a: SavedAnchor) -> None:
        """Have ``a`` written on the store's thread; a newer offer replaces one not yet written."""
        with self._cv:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="anchor-store", daemon=True)
                self._thread.start()
            self._pending = a
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._closing:
                    self._cv.wait()
                a, self._pending = self._pending, None
                closing = self._closing
            if a is not None:
                self.save(a)
            if closing and a is None:
                return

    def close(self, timeout: float = 2.0) -> None:
        """Write what was offered last (within ``timeout`` [s]) and close."""
        with self._cv:
            self._closing = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._thread is None or not self._thread.is_alive():
            self._db.close()
