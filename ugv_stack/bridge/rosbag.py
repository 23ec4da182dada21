"""Replay a rosbag2 recording (sqlite3 ``.db3`` or ``.mcap``) as :mod:`ugv_stack.messages`, and
record one (:class:`BagRecorder`: what the robot sent and received, as the CDR it was on the wire).

Uses the ``rosbags`` library (``AnyReader`` with a Humble or Jazzy typestore for bags that do not
embed their message definitions). Converted types:

==============================  =================================================================
sensor_msgs/msg/LaserScan       :class:`~ugv_stack.messages.Scan` (ranges as float64)
nav_msgs/msg/Odometry           :class:`~ugv_stack.messages.Odometry` (yaw from the quaternion;
                                covariances reduced to (x, y, yaw) and (vx, vy, wz), None if 0)
sensor_msgs/msg/Imu             :class:`~ugv_stack.messages.Imu` (angular_velocity.z)
geometry_msgs/msg/Twist         :class:`~ugv_stack.messages.Twist` stamped with the bag time
geometry_msgs/msg/TwistStamped  :class:`~ugv_stack.messages.Twist` stamped with its header
==============================  =================================================================

Messages come in stamp order (header stamp, or the bag's receive time where there is no header
or it is zero), re-sorted inside a REORDER_S window. A missing or unreadable bag raises
:class:`~ugv_stack.errors.UserError`; a message that fails to decode is skipped and counted.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ugv_stack.errors import UserError
from ugv_stack.messages import Header, Imu, Odometry, Pose2D, Scan, Twist

REORDER_S = 0.5  # header stamps may lag the bag time by up to this much [s]
TYPESTORES = ("humble", "jazzy")
SUPPORTED = {
    "sensor_msgs/msg/LaserScan",
    "nav_msgs/msg/Odometry",
    "sensor_msgs/msg/Imu",
    "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped",
}


class BagMessage(NamedTuple):
    """One converted message: ``topic``, ``stamp`` [s] and the ``ugv_stack.messages`` object."""

    topic: str
    stamp: float
    msg: Scan | Odometry | Imu | Twist


@dataclass
class BagStats:
    """Counts from one pass: messages yielded per topic and messages that failed to decode."""

    yielded: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)


def _typestore(name: str):
    from rosbags.typesys import Stores, get_typestore

    if name not in TYPESTORES:
        raise UserError(f"unknown ROS distribution {name!r}; expected one of {TYPESTORES}")
    return get_typestore(Stores.ROS2_HUMBLE if name == "humble" else Stores.ROS2_JAZZY)


def _detail(e: Exception) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _stamp(header: Any, fallback: float) -> float:
    t = float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9
    return t if t > 0 else fallback


def _yaw(q: Any) -> float:
    """Yaw [rad] of a quaternion (x, y, z, w), ZYX convention."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# (i, j, k) -> the np.ix_ index of that 3x3 block, built once (np.ix_ costs about 30 us).
_IX: dict[tuple[int, ...], tuple] = {}


def _cov3(c: Any, idx: tuple[int, int, int]) -> np.ndarray | None:
    ix = _IX.get(idx)
    if ix is None:
        ix = _IX[idx] = np.ix_(idx, idx)
    m = np.asarray(c, dtype=np.float64).reshape(6, 6)[ix]
    return None if not m.any() else m


def convert(msgtype: str, m: Any, t_bag: float) -> tuple[float, Scan | Odometry | Imu | Twist]:
    """Convert one deserialised rosbags message of ``msgtype``; returns (stamp [s], message)."""
    if msgtype == "sensor_msgs/msg/LaserScan":
        t = _stamp(m.header, t_bag)
        inten = np.asarray(m.intensities, dtype=np.float64)
        return t, Scan(
            Header(t, m.header.frame_id),
            float(m.angle_min),
            float(m.angle_max),
            float(m.angle_increment),
            float(m.range_min),
            float(m.range_max),
            np.asarray(m.ranges, dtype=np.float64),
            float(m.time_increment),
            float(m.scan_time),
            inten if len(inten) else None,
        )
    if msgtype == "nav_msgs/msg/Odometry":
        t = _stamp(m.header, t_bag)
        p = m.pose.pose
        return t, Odometry(
            Header(t, m.header.frame_id),
            Pose2D(float(p.position.x), float(p.position.y), _yaw(p.orientation)),
            float(m.twist.twist.linear.x),
            float(m.twist.twist.angular.z),
            m.child_frame_id,
            _cov3(m.pose.covariance, (0, 1, 5)),
            _cov3(m.twist.covariance, (0, 1, 5)),
        )
    if msgtype == "sensor_msgs/msg/Imu":
        t = _stamp(m.header, t_bag)
        var = float(np.asarray(m.angular_velocity_covariance, dtype=np.float64)[8])
        return t, Imu(
            Header(t, m.header.frame_id),
            float(m.angular_velocity.z),
            var if var > 0 else 1e-4,
            float(m.linear_acceleration.x),
            float(m.linear_acceleration.y),
        )
    if msgtype == "geometry_msgs/msg/Twist":
        return t_bag, Twist(float(m.linear.x), float(m.angular.z), t_bag)
    if msgtype == "geometry_msgs/msg/TwistStamped":
        t = _stamp(m.header, t_bag)
        return t, Twist(float(m.twist.linear.x), float(m.twist.angular.z), t)
    raise UserError(f"unsupported message type {msgtype!r}; supported: {sorted(SUPPORTED)}")


class BagReader:
    """A rosbag2 directory (or a single .db3/.mcap file) read with ``rosbags``.

    ``typestore`` ("humble" or "jazzy") decodes bags that carry no message definitions.
    """

    def __init__(self, path: str | Path, typestore: str = "humble") -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise UserError(f"{self.path}: rosbag2 not found")
        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file():
            raise UserError(f"{self.path}: not a rosbag2 directory (no metadata.yaml)")
        self._store = _typestore(typestore)
        self.stats = BagStats()
        self.topics = self._open(lambda r: {c.topic: c.msgtype for c in r.connections})

    def _open(self, fn):
        from rosbags.highlevel import AnyReader

        try:
            with AnyReader([self.path], default_typestore=self._store) as reader:
                return fn(reader)
        except UserError:
            raise
        except Exception as e:  # rosbags raises several types for bad bags (and sqlite3 errors)
            raise UserError(f"{self.path}: not a readable rosbag2 ({_detail(e)})") from None

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Converted messages of ``topics`` (default: every supported topic), in stamp order."""
        wanted = set(topics) if topics is not None else None
        if wanted is not None:
            missing = wanted - set(self.topics)
            if missing:
                raise UserError(
                    f"{self.path}: no topic {sorted(missing)} in the bag "
                    f"(has {sorted(self.topics)})"
                )
            bad = {t for t in wanted if self.topics[t] not in SUPPORTED}
            if bad:
                raise UserError(
                    f"{self.path}: topic {sorted(bad)} has an unsupported type "
                    f"({', '.join(self.topics[t] for t in sorted(bad))})"
                )
        from rosbags.highlevel import AnyReader

        try:
            with AnyReader([self.path], default_typestore=self._store) as reader:
                yield from self._iter(reader, wanted)
        except UserError:
            raise
        except Exception as e:  # rosbags raises several types for bad bags (and sqlite3 errors)
            raise UserError(f"{self.path}: not a readable rosbag2 ({_detail(e)})") from None

    def _iter(self, reader, wanted: set[str] | None) -> Iterator[BagMessage]:
        conns = [
            c
            for c in reader.connections
            if c.msgtype in SUPPORTED and (wanted is None or c.topic in wanted)
        ]
        if not conns:
            return
        heap: list[tuple[float, int, BagMessage]] = []
        seq = itertools.count()
        for conn, t_ns, raw in reader.messages(connections=conns):
            t_bag = t_ns * 1e-9
            try:
                stamp, msg = convert(conn.msgtype, reader.deserialize(raw, conn.msgtype), t_bag)
            except Exception:  # a corrupt message: skip it, count it
                self.stats.skipped[conn.topic] = self.stats.skipped.get(conn.topic, 0) + 1
                continue
            heapq.heappush(heap, (stamp, next(seq), BagMessage(conn.topic, stamp, msg)))
            while heap and heap[0][0] < t_bag - REORDER_S:
                yield self._count(heapq.heappop(heap)[2])
        while heap:
            yield self._count(heapq.heappop(heap)[2])

    def _count(self, m: BagMessage) -> BagMessage:
        self.stats.yielded[m.topic] = self.stats.yielded.get(m.topic, 0) + 1
        return m

    def static_yaw(self, child_frame: str) -> float | None:
        """Yaw [rad] of ``child_frame`` in its parent from /tf_static, or None if absent."""
        if "/tf_static" not in self.topics:
            return None

        def find(reader):
            conns = [c for c in reader.connections if c.topic == "/tf_static"]
            for conn, _, raw in reader.messages(connections=conns):
                for tf in reader.deserialize(raw, conn.msgtype).transforms:
                    if tf.child_frame_id == child_frame:
                        return _yaw(tf.transform.rotation)
            return None

        return self._open(find)


def read_bag(
    path: str | Path, topics: Iterable[str] | None = None, typestore: str = "humble"
) -> Iterator[BagMessage]:
    """Shorthand: ``BagReader(path, typestore).messages(topics)``."""
    return BagReader(path, typestore).messages(topics)


def _default_qos():
    from ugv_stack.bridge.rmw_zenoh import QOS_DEFAULT_10, qos_profile

    return qos_profile(QOS_DEFAULT_10)


class BagRecorder:
    """Write CDR samples as they were on the wire into a new rosbag2 (ROS 2 Jazzy, bag version 9).

    Call it as ``recorder(topic, msgtype, t_ns, raw)`` from one thread; ``storage`` is ``"mcap"``
    or ``"sqlite3"``. ``path`` must not exist yet (rosbag2's rule). The writing happens on a
    thread of its own, in call order, so a slow disk does not cost the caller (the control
    loop) time; past ``queue_max`` waiting samples a call drops its sample (counted in
    ``dropped``). Once a write has failed (a full disk), calls raise OSError with the reason,
    which the rmw_zenoh bridge takes as the end of the recording. :meth:`close` writes what is
    queued and finishes the bag (its metadata.yaml); a bag left unclosed by a crash is not
    readable.

    ``qos`` maps a topic to its publisher's QoS as rosbags' ``Qos`` (rmw_zenoh's QoS strings
    convert with :func:`ugv_stack.bridge.rmw_zenoh.qos_profile`); it is stored in the bag's
    metadata as rosbag2 does (``offered_qos_profiles``), so ``ros2 bag play`` offers each topic
    with the QoS it had (best effort for /scan). A topic not in it is recorded as reliable, keep
    last 10 (rclcpp's default).
    """

    def __init__(
        self,
        path: str | Path,
        storage: str = "mcap",
        queue_max: int = 4096,
        qos: dict[str, Any] | None = None,
    ) -> None:
        import queue
        import threading

        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise UserError(f"{self.path}: already exists (a rosbag2 is written to a new folder)")
        plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise UserError(f"bag storage {storage!r}: expected one of {sorted(plugins)}")
        self._store = _typestore("jazzy")
        self._writer = Writer(self.path, version=9, storage_plugin=plugins[storage])
        try:
            self._writer.open()
        except Exception as e:  # noqa: BLE001 - rosbags raises its own types for bad paths
            raise UserError(f"{self.path}: cannot write a rosbag2 ({_detail(e)})") from None
        self._conns: dict[str, Any] = {}
        self.qos: dict[str, Any] = dict(qos or {})  # topic -> rosbags Qos (read by the writer)
        self.written = 0  # samples in the bag
        self.dropped = 0  # samples not queued: the writer was behind by queue_max
        self.error = ""  # why writing stopped (empty while it works)
        self._queue: queue.Queue = queue.Queue(maxsize=queue_max)
        self._full = queue.Full
        self._thread = threading.Thread(target=self._write_all, name="bag-recorder", daemon=True)
        self._thread.start()

    def __call__(self, topic: str, msgtype: str, t_ns: int, raw: bytes) -> None:
        if self.error:
            raise OSError(f"recording {self.path} stopped: {self.error}")
        try:
            self._queue.put_nowait((topic, msgtype, int(t_ns), bytes(raw)))
        except self._full:
            self.dropped += 1

    def _write_all(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self.error:
                continue  # a write failed: keep emptying the queue, write nothing more
            topic, msgtype, t_ns, raw = item
            try:
                conn = self._conns.get(topic)
                if conn is None:
                    conn = self._conns[topic] = self._writer.add_connection(
                        topic,
                        msgtype,
                        typestore=self._store,
                        offered_qos_profiles=[self.qos.get(topic) or _default_qos()],
                    )
                self._writer.write(conn, t_ns, raw)
                self.written += 1
            except Exception as e:  # noqa: BLE001 - reported through the next call
                self.error = f"{type(e).__name__}: {e}"

    def close(self) -> None:
        """Write what is queued, then finish the bag."""
        if self._writer is None:
            return
        self._queue.put(None)
        self._thread.join()
        writer, self._writer = self._writer, None
        writer.close()
