"""ROS 2 Jazzy over zenoh without rclpy: rmw_zenoh_cpp's wire format (0.2.4 and later).

A robot that runs ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` (turtlebot3_node, the LDS driver) publishes
each topic on one zenoh key and reads its subscriptions from one key; this module speaks that
format from eclipse-zenoh directly, so the onboard process needs no ROS installation:

* key ``<domain>/<topic without the leading slash>/<pkg>::msg::dds_::<Name>_/<RIHS01 type hash>``
  (:func:`topic_key`); a subscriber with a wrong type name or hash receives nothing;
* payload: CDR with its 4-byte encapsulation header, as rosbag2 stores it (``rosbags``' Jazzy
  typestore encodes and decodes it);
* attachment, required by ROS subscribers: int64 LE sequence number (from 1, +1 per message),
  int64 LE source time [ns since the UNIX epoch], the GID length (16) and 16 GID bytes
  (:func:`attachment`, :func:`parse_attachment`);
* graph: liveliness tokens under the hermetic ``@ros2_lv`` prefix for the node and each of its
  publishers and subscriptions, so ``ros2 node list`` and ``ros2 topic info`` show it.

:class:`RmwZenohBridge` subscribes to /scan, /odom and /imu and hands their messages over as
:mod:`ugv_stack.messages` (converted by :func:`ugv_stack.bridge.rosbag.convert`, the function the
bag replay uses), and publishes the runtime's commands on /cmd_vel as TwistStamped (Jazzy's
turtlebot3 bringup) or Twist. zenoh delivers samples on its own threads: the bridge keeps them in a
bounded inbox that the control loop empties with :meth:`RmwZenohBridge.poll`; a ``tap`` (such as
:class:`~ugv_stack.bridge.rosbag.BagRecorder`) sees every sample received and sent, as the CDR it
was on the wire, from the control loop's thread, in the loop's order: a received sample at the
time the loop took it (one nanosecond apart within a poll), a command when it was sent, and the
session's own events (:meth:`RmwZenohBridge.note`). That order is what makes a recording
replayable tick for tick (:mod:`ugv_stack.bridge.replay`). A sample that does
not decode, or carries a malformed attachment, is counted and dropped, never raised; a gap in a
publisher's sequence numbers is counted as lost messages. The facts come from
``../shared/reference/rmw_zenoh_wire.md``; no live rmw_zenoh node was available to check them.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ugv_stack.bridge.rosbag import _typestore, convert
from ugv_stack.messages import Imu, Odometry, Scan, Twist

# RIHS01 type hashes (REP-2016) of ROS 2 Jazzy's messages, as rmw_zenoh puts them in the key.
TYPE_HASHES = {
    "sensor_msgs/msg/LaserScan": (
        "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828"
    ),
    "nav_msgs/msg/Odometry": (
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    ),
    "sensor_msgs/msg/Imu": (
        "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b"
    ),
    "geometry_msgs/msg/Twist": (
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    ),
    "geometry_msgs/msg/TwistStamped": (
        "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
    ),
}
GID_LEN = 16
ATTACHMENT_LEN = 8 + 8 + 1 + GID_LEN  # 33 bytes
# QoS fields of the liveliness tokens (defaults left empty): SensorDataQoS and "keep last 10".
QOS_SENSOR_DATA = "2::,5:,:,:,,"
QOS_DEFAULT_10 = "::,10:,:,:,,"
INBOX_MAX = 512  # messages kept between two polls (the oldest are dropped beyond it)
EVENT_TOPIC = "/ugv_stack/events"  # the session's events in a recording (std_msgs/String, JSON)
LAG_WINDOW = 64  # samples in the stamp-lag estimate


@dataclass(frozen=True)
class TopicSpec:
    """One ROS topic the bridge uses: name (with the leading slash), type and QoS string."""

    name: str
    msgtype: str
    qos: str = QOS_DEFAULT_10


# What turtlebot3_node and the LDS driver publish on Jazzy (../shared/reference/turtlebot3.md).
ROBOT_TOPICS = (
    TopicSpec("/scan", "sensor_msgs/msg/LaserScan", QOS_SENSOR_DATA),
    TopicSpec("/odom", "nav_msgs/msg/Odometry"),
    TopicSpec("/imu", "sensor_msgs/msg/Imu"),
)
CMD_TOPIC = TopicSpec("/cmd_vel", "geometry_msgs/msg/TwistStamped")
CMD_TYPES = {"stamped": CMD_TOPIC.msgtype, "plain": "geometry_msgs/msg/Twist"}  # --cmd-type


_ROS_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def check_namespace(namespace: str) -> str:
    """A ROS namespace (``/robot1``, ``farm/robot1`` or empty) without its outer slashes;
    ValueError naming the bad token otherwise (each token: letters, digits and _, not starting
    with a digit)."""
    ns = namespace.strip("/")
    for token in ns.split("/") if ns else ():
        if not _ROS_TOKEN.match(token):
            raise ValueError(
                f"namespace {namespace!r}: token {token!r} is not a ROS name "
                "(letters, digits and _, not starting with a digit)"
            )
    return ns


def ros_namespace(namespace: str) -> str:
    """A checked ROS namespace in the form topic names take it as a prefix: ``/farm/robot1``,
    or "" for none (ValueError as :func:`check_namespace`)."""
    ns = check_namespace(namespace)
    return f"/{ns}" if ns else ""


def check_cmd_type(msgtype: str) -> str:
    """``msgtype`` if it is one a /cmd_vel can carry (Twist or TwistStamped); ValueError else."""
    if msgtype not in CMD_TYPES.values():
        raise ValueError(f"/cmd_vel type {msgtype!r}: expected Twist or TwistStamped")
    return msgtype


def dds_type_name(msgtype: str) -> str:
    """``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_`` (the DDS name rmw_zenoh keys carry)."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(msgtype: str) -> str:
    try:
        return TYPE_HASHES[msgtype]
    except KeyError:
        raise ValueError(f"no type hash for {msgtype!r}; known: {sorted(TYPE_HASHES)}") from None


def topic_key(domain: int, topic: str, msgtype: str) -> str:
    """The zenoh key of ``topic`` (e.g. ``/cmd_vel``) of ``msgtype`` in ROS domain ``domain``."""
    name = topic.strip("/")
    if not name:
        raise ValueError(f"topic name {topic!r} is empty")
    return f"{int(domain)}/{name}/{dds_type_name(msgtype)}/{type_hash(msgtype)}"


def attachment(seq: int, t_ns: int, gid: bytes) -> bytes:
    """The 33-byte attachment of one sample: sequence number, source time [ns], GID."""
    if len(gid) != GID_LEN:
        raise ValueError(f"GID must be {GID_LEN} bytes, got {len(gid)}")
    return struct.pack("<qqB", seq, t_ns, GID_LEN) + bytes(gid)


def parse_attachment(raw: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source time [ns], GID) of an attachment; ValueError if malformed."""
    if len(raw) != ATTACHMENT_LEN:
        raise ValueError(f"attachment of {len(raw)} bytes, expected {ATTACHMENT_LEN}")
    seq, t_ns, n = struct.unpack_from("<qqB", raw)
    if n != GID_LEN:
        raise ValueError(f"attachment GID length {n}, expected {GID_LEN}")
    return seq, t_ns, bytes(raw[17:])


def mangle(name: str) -> str:
    """A name in a liveliness key: ``/`` becomes ``%``; empty is ``%``."""
    return name.replace("/", "%") if name else "%"


def node_token(domain: int, zid: str, node_id: int, namespace: str, node: str, enclave="") -> str:
    """The liveliness key that announces a node."""
    return (
        f"@ros2_lv/{int(domain)}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/"
        f"{mangle(namespace)}/{node}"
    )


def entity_token(
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: str,
    namespace: str,
    node: str,
    spec: TopicSpec,
    enclave: str = "",
) -> str:
    """The liveliness key that announces a publisher (``MP``) or subscription (``MS``)."""
    if kind not in ("MP", "MS", "SS", "SC"):
        raise ValueError(f"entity kind {kind!r}: expected MP, MS, SS or SC")
    return (
        f"@ros2_lv/{int(domain)}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
        f"{mangle(namespace)}/{node}/{mangle(spec.name)}/{dds_type_name(spec.msgtype)}/"
        f"{type_hash(spec.msgtype)}/{spec.qos}"
    )


def declare_graph(
    session,
    domain: int,
    namespace: str,
    node: str,
    entities: tuple[tuple[str, TopicSpec], ...],
    node_id: int = 0,
) -> list:
    """The liveliness tokens that put ``node`` (``namespace`` as :func:`ros_namespace` gives
    it) and its ``entities`` (``("MP" | "MS", spec)``: a publisher or a subscription) in the
    ROS graph; ids count on from ``node_id`` in order (one counter per context)."""
    zid, lv = str(session.zid()), session.liveliness()
    tokens = [lv.declare_token(node_token(domain, zid, node_id, namespace, node))]
    for i, (kind, spec) in enumerate(entities, start=node_id + 1):
        tokens.append(
            lv.declare_token(entity_token(domain, zid, node_id, i, kind, namespace, node, spec))
        )
    return tokens


WATCHDOG_NODE = "cmd_vel_watchdog"  # ugv-stack watchdog's node name (not the base)


def graph_entities(
    session, domain: int, kind: str, topic: str, timeout: float = 1.0
) -> list[tuple[str, str, str]]:
    """(node, namespace, DDS type name) of every publisher (``kind`` "MP") or subscription
    ("MS") of ``topic`` (namespaced, e.g. ``/robot1/cmd_vel``) in domain ``domain`` of the ROS
    graph, from its liveliness tokens: what ``ros2 topic info`` lists."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"entity kind {kind!r}: expected MP or MS")
    key = f"@ros2_lv/{int(domain)}/*/*/*/{kind}/*/*/*/{mangle(topic)}/*/*/*"
    out = []
    for reply in session.liveliness().get(key, timeout=timeout):
        ok = getattr(reply, "ok", None)
        if ok is None:
            continue
        parts = str(ok.key_expr).split("/")  # @ros2_lv dom zid nid eid kind enc ns node topic type
        if len(parts) >= 11:
            ns = "" if parts[7] == "%" else parts[7].replace("%", "/")
            out.append((parts[8], ns, parts[10]))
    return out


def cmd_subscription_problem(
    session, domain: int, topic: str, msgtype: str, timeout: float = 1.0
) -> str:
    """Why commands on ``topic`` as ``msgtype`` may reach no base: "" when a subscription with
    that type is in the graph (a watchdog's does not count); otherwise one line saying that no
    one subscribes, or with which type the base does (what ``--cmd-type`` must say)."""
    subs = [
        e for e in graph_entities(session, domain, "MS", topic, timeout) if e[0] != WATCHDOG_NODE
    ]
    want = dds_type_name(msgtype)
    if any(t == want for _, _, t in subs):
        return ""
    if not subs:
        return (
            f"no subscriber of {topic} in ROS domain {domain} (is the base up, and are "
            "--domain and --namespace right?)"
        )
    others = sorted({t for _, _, t in subs})
    hint = {dds_type_name(v): k for k, v in CMD_TYPES.items()}
    fix = ", ".join(f"--cmd-type {hint[t]}" for t in others if t in hint)
    return (
        f"{topic} is subscribed as {', '.join(others)} by "
        f"{', '.join(sorted({n for n, _, _ in subs}))}, not as {want}"
        + (f": use {fix}" if fix else "")
    )


_INFINITE = (9223372036, 854775807)  # rmw's "infinite" duration as rosbag2 writes it (s, ns)


def qos_profile(qos: str):
    """rmw_zenoh's QoS string (``R:D:H,depth:DLs,DLns:LSs,LSns:LV,LLs,LLns``, a default field
    left empty) as rosbags' ``Qos``, for a recording's ``offered_qos_profiles``; ValueError when
    malformed. Defaults: reliable, volatile, keep last, depth 42, infinite times, automatic
    liveliness."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    parts = qos.split(":")
    if len(parts) != 6:
        raise ValueError(f"QoS {qos!r}: expected 6 ':'-separated fields")
    try:
        hist_depth = parts[2].split(",")
        times = [p.split(",") for p in parts[3:5]]
        live = parts[5].split(",")
        if len(hist_depth) != 2 or any(len(t) != 2 for t in times) or len(live) != 3:
            raise ValueError("field count")

        def num(text: str, default: int) -> int:
            if not text:
                return default
            if not text.isdigit():
                raise ValueError(f"{text!r} is not a non-negative integer")
            return int(text)

        def dur(pair: list[str]) -> QosTime:  # an empty part is that part of "infinite"
            return QosTime(num(pair[0], _INFINITE[0]), num(pair[1], _INFINITE[1]))

        return Qos(
            history=QosHistory(num(hist_depth[0], 1)),
            depth=num(hist_depth[1], 42),
            reliability=QosReliability(num(parts[0], 1)),
            durability=QosDurability(num(parts[1], 2)),
            deadline=dur(times[0]),
            lifespan=dur(times[1]),
            liveliness=QosLiveliness(num(live[0], 1)),
            liveliness_lease_duration=dur(live[1:]),
            avoid_ros_namespace_conventions=False,
        )
    except ValueError as e:
        raise ValueError(f"QoS {qos!r}: {e}") from None


def _ros_stamp(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a time [s], as a ROS builtin_interfaces/Time."""
    ns = max(int(round(float(t) * 1e9)), 0)
    return ns // 1_000_000_000, ns % 1_000_000_000


def ros_time(t: float) -> float:
    """``t`` [s] as it comes back from a ROS stamp (``sec + nanosec * 1e-9``), a value that
    survives the round trip exactly: ticking at it makes a recorded TwistStamped give the tick's
    time back bit for bit (a raw clock value does not, about one time in fifteen)."""
    q = t
    for _ in range(4):
        sec, nsec = _ros_stamp(q)
        q2 = sec + nsec * 1e-9
        if q2 == q:
            break
        q = q2
    return q


class RosCodec:
    """CDR of the robot's messages (ROS 2 Jazzy) to and from :mod:`ugv_stack.messages`: what a
    robot-side emulator or a recorder needs; decoding uses the bag replay's conversion."""

    def __init__(self) -> None:
        self.store = _typestore("jazzy")
        self.T = self.store.types

    def _time(self, t: float):
        return self.T["builtin_interfaces/msg/Time"](*_ros_stamp(t))

    def _header(self, stamp: float, frame: str):
        return self.T["std_msgs/msg/Header"](self._time(stamp), frame)

    def _ser(self, m, msgtype: str) -> bytes:
        return bytes(self.store.serialize_cdr(m, msgtype))

    def decode(self, msgtype: str, payload: bytes, t_recv: float):
        """The :mod:`ugv_stack.messages` object of one CDR sample (``t_recv`` [s]: the stamp of
        a message without a header); raises on a sample that does not decode."""
        return convert(msgtype, self.store.deserialize_cdr(payload, msgtype), t_recv)[1]

    def scan(self, m: Scan) -> bytes:
        inten = np.zeros(0, np.float32) if m.intensities is None else m.intensities
        msg = self.T["sensor_msgs/msg/LaserScan"](
            self._header(m.header.stamp, m.header.frame_id or "base_scan"),
            float(m.angle_min),
            float(m.angle_max),
            float(m.angle_increment),
            float(m.time_increment),
            float(m.scan_time),
            float(m.range_min),
            float(m.range_max),
            np.asarray(m.ranges, dtype=np.float32),
            np.asarray(inten, dtype=np.float32),
        )
        return self._ser(msg, "sensor_msgs/msg/LaserScan")

    def odometry(self, m: Odometry) -> bytes:
        T = self.T
        q = T["geometry_msgs/msg/Quaternion"](
            0.0, 0.0, math.sin(m.pose.yaw / 2), math.cos(m.pose.yaw / 2)
        )
        pose = T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](m.pose.x, m.pose.y, 0.0), q)

        def cov6(c) -> np.ndarray:  # our 3x3 over (x, y, yaw) -> ROS 6x6 over (x y z r p yaw)
            out = np.zeros((6, 6))
            if c is not None:
                out[np.ix_((0, 1, 5), (0, 1, 5))] = np.asarray(c, dtype=np.float64)
            return out.ravel()

        vec = T["geometry_msgs/msg/Vector3"]
        twist = T["geometry_msgs/msg/Twist"](vec(float(m.v), 0.0, 0.0), vec(0.0, 0.0, float(m.w)))
        msg = T["nav_msgs/msg/Odometry"](
            self._header(m.header.stamp, m.header.frame_id or "odom"),
            m.child_frame_id,
            T["geometry_msgs/msg/PoseWithCovariance"](pose, cov6(m.pose_covariance)),
            T["geometry_msgs/msg/TwistWithCovariance"](twist, cov6(m.twist_covariance)),
        )
        return self._ser(msg, "nav_msgs/msg/Odometry")

    def imu(self, m: Imu) -> bytes:
        T = self.T
        vec = T["geometry_msgs/msg/Vector3"]
        orientation_cov = np.zeros(9)
        orientation_cov[0] = -1.0  # REP-145: no orientation estimate
        gyro_cov = np.zeros(9)
        gyro_cov[8] = float(m.wz_variance)
        msg = T["sensor_msgs/msg/Imu"](
            self._header(m.header.stamp, m.header.frame_id or "imu_link"),
            T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
            orientation_cov,
            vec(0.0, 0.0, float(m.wz)),
            gyro_cov,
            vec(float(m.ax), float(m.ay), 9.80665),
            np.zeros(9),
        )
        return self._ser(msg, "sensor_msgs/msg/Imu")

    def twist(self, cmd: Twist, msgtype: str, frame: str = "base_footprint") -> bytes:
        """CDR of ``cmd`` as Twist or TwistStamped (stamped with ``cmd.stamp`` [s])."""
        T = self.T
        vec = T["geometry_msgs/msg/Vector3"]
        tw = T["geometry_msgs/msg/Twist"](vec(float(cmd.v), 0.0, 0.0), vec(0.0, 0.0, float(cmd.w)))
        if msgtype == "geometry_msgs/msg/Twist":
            return self._ser(tw, msgtype)
        if msgtype != "geometry_msgs/msg/TwistStamped":
            raise ValueError(f"command type {msgtype!r}: expected Twist or TwistStamped")
        msg = T["geometry_msgs/msg/TwistStamped"](self._header(cmd.stamp, frame), tw)
        return self._ser(msg, msgtype)

    def encode(self, m: Scan | Odometry | Imu) -> tuple[str, bytes]:
        """(ROS type, CDR) of a robot message."""
        if isinstance(m, Scan):
            return "sensor_msgs/msg/LaserScan", self.scan(m)
        if isinstance(m, Odometry):
            return "nav_msgs/msg/Odometry", self.odometry(m)
        if isinstance(m, Imu):
            return "sensor_msgs/msg/Imu", self.imu(m)
        raise TypeError(f"no ROS encoding for {type(m).__name__}")


@dataclass
class BridgeCounters:
    """What happened to samples (all counts, per topic where keyed)."""

    received: dict[str, int] = field(default_factory=dict)
    malformed: dict[str, int] = field(default_factory=dict)  # CDR or attachment did not decode
    lost: dict[str, int] = field(default_factory=dict)  # sequence-number gaps
    dropped: int = 0  # inbox overflow (the control loop did not poll)
    published: int = 0
    tap_errors: int = 0  # the tap (recorder) raised and was switched off


class RmwZenohBridge:
    """The robot's ROS 2 topics over an open zenoh ``session``; see the module docstring.

    ``namespace`` (e.g. ``/robot1``) prefixes every topic name and goes into the graph tokens;
    ``clock`` gives wall time [s] (the attachments' source time and the recording's times);
    ``cmd`` chooses /cmd_vel's type (TwistStamped on Jazzy, Twist for
    robots brought up without ``enable_stamped_cmd_vel``).
    """

    def __init__(
        self,
        session,
        *,
        domain: int = 0,
        node: str = "ugv_stack",
        namespace: str = "",
        topics: tuple[TopicSpec, ...] = ROBOT_TOPICS,
        cmd: TopicSpec = CMD_TOPIC,
        cmd_frame: str = "base_footprint",
        clock: Callable[[], float] = time.time,
        tap: Callable[[str, str, int, bytes], None] | None = None,
    ) -> None:
        check_cmd_type(cmd.msgtype)
        namespace = ros_namespace(namespace)
        if not _ROS_TOKEN.match(node):
            raise ValueError(
                f"node name {node!r}: letters, digits and _, not starting with a digit"
            )
        topics = tuple(TopicSpec(namespace + t.name, t.msgtype, t.qos) for t in topics)
        cmd = TopicSpec(namespace + cmd.name, cmd.msgtype, cmd.qos)
        self.topics = topics
        self.session = session
        self.domain = int(domain)
        self.clock = clock
        self.cmd = cmd
        self.cmd_frame = cmd_frame
        self.tap = tap  # (topic, msgtype, time [ns], CDR) for every sample, in the loop's order
        self._tap_last = 0
        self.counters = BridgeCounters()
        self.codec = RosCodec()
        self._lock = threading.Lock()
        self._inbox: deque[tuple[TopicSpec, bytes, float]] = deque()  # (topic, CDR, received)
        self.tap_error = ""  # why the tap was switched off (empty while it works)
        self._last_seq: dict[tuple[str, bytes], int] = {}
        self._latest_pub: dict[str, tuple[bytes, int]] = {}  # topic -> (GID, seq) last heard
        self._lags: deque[float] = deque(maxlen=LAG_WINDOW)  # receive time - stamp [s]
        self._gid = os.urandom(GID_LEN)
        self._seq = itertools.count(1)
        self._subs = [
            session.declare_subscriber(
                topic_key(self.domain, spec.name, spec.msgtype), self._on_sample(spec)
            )
            for spec in topics
        ]
        self.cmd_key = topic_key(self.domain, cmd.name, cmd.msgtype)
        self._pub = session.declare_publisher(self.cmd_key)
        entities = (*(("MS", spec) for spec in topics), ("MP", cmd))
        self._tokens = declare_graph(session, self.domain, namespace, node, entities)

    # -- receiving --------------------------------------------------------------------
    def _on_sample(self, spec: TopicSpec):
        def on_sample(sample) -> None:  # a zenoh thread: never raise
            c = self.counters
            try:
                t_recv = self.clock()
                raw = sample.payload.to_bytes()
                att = sample.attachment
                seq = gid = None
                if att is not None:
                    seq, _, gid = parse_attachment(att.to_bytes())
            except Exception:  # noqa: BLE001 - any unreadable sample is counted, not raised
                with self._lock:
                    c.malformed[spec.name] = c.malformed.get(spec.name, 0) + 1
                return
            with self._lock:
                c.received[spec.name] = c.received.get(spec.name, 0) + 1
                if seq is not None:
                    last = self._last_seq.get((spec.name, gid))
                    if last is not None and seq > last + 1:
                        c.lost[spec.name] = c.lost.get(spec.name, 0) + seq - last - 1
                    if last is None or seq > last:  # a late or repeated one is not a new gap
                        self._last_seq[(spec.name, gid)] = seq
                    self._latest_pub[spec.name] = (gid, seq)
                if len(self._inbox) >= INBOX_MAX:
                    self._inbox.popleft()
                    c.dropped += 1
                self._inbox.append((spec, raw, t_recv))

        return on_sample

    def poll(self) -> list[Scan | Odometry | Imu]:
        """The messages received since the last poll, in arrival order, decoded here on the
        caller's thread (a sample without a header stamp gets the poll's time, the time the
        recording keeps, so a replay decodes it alike); each is also given to the tap."""
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
        out: list[Scan | Odometry | Imu] = []
        c = self.counters
        for spec, raw, t_recv in items:
            t_ns = self._tap_ns()
            self._to_tap(spec.name, spec.msgtype, t_ns, raw)
            try:
                msg = self.codec.decode(spec.msgtype, raw, t_ns * 1e-9)
            except Exception:  # noqa: BLE001 - any undecodable sample is counted, not raised
                with self._lock:
                    c.malformed[spec.name] = c.malformed.get(spec.name, 0) + 1
                continue
            stamp = float(msg.header.stamp)
            if stamp != t_ns * 1e-9:  # a real stamp: what the robot's clock said
                with self._lock:
                    self._lags.append(t_recv - stamp)
            out.append(msg)
        return out

    def _to_tap(self, topic: str, msgtype: str, t_ns: int, raw: bytes) -> None:
        """Hand one sample to the tap; a tap that raises (a full disk under a recorder) is
        switched off and counted, never allowed to take the control loop down."""
        if self.tap is None:
            return
        try:
            self.tap(topic, msgtype, t_ns, raw)
        except Exception as e:  # noqa: BLE001 - recording is never worth a crash
            self.tap = None
            self.counters.tap_errors += 1
            self.tap_error = f"{type(e).__name__}: {e}"

    def _tap_ns(self) -> int:
        """Now [ns] for the tap, strictly after the last one (the recording's order)."""
        t = max(int(self.clock() * 1e9), self._tap_last + 1)
        self._tap_last = t
        return t

    def note(self, text: str, topic: str = EVENT_TOPIC) -> None:
        """Give the tap an event of the session (a JSON line as std_msgs/String); not sent."""
        if self.tap is not None:
            raw = self.codec._ser(self.codec.T["std_msgs/msg/String"](text), "std_msgs/msg/String")
            self._to_tap(topic, "std_msgs/msg/String", self._tap_ns(), raw)

    def publisher(self, msgtype: str) -> tuple[str, int] | None:
        """(GID in hex, sequence number) of the last sample received of this bridge's topic of
        type ``msgtype`` (e.g. its /odom), from the sample's attachment; None before one with an
        attachment. A restarted ROS node publishes with a new GID."""
        name = next((t.name for t in self.topics if t.msgtype == msgtype), None)
        with self._lock:
            pub = self._latest_pub.get(name) if name is not None else None
        return None if pub is None else (pub[0].hex(), pub[1])

    def stamp_lag_s(self) -> float | None:
        """Median of (receive time - header stamp) [s] over the last LAG_WINDOW samples: the
        transport delay plus the offset between the robot's clock and this one (None before
        16 samples). The watchdogs compare stamps with this clock: a lag of more than 0.3 s
        makes odometry look stale and keeps the robot stopped."""
        with self._lock:
            lags = list(self._lags)
        return float(np.median(lags)) if len(lags) >= 16 else None

    # -- sending ----------------------------------------------------------------------
    def send(self, cmd: Twist) -> None:
        """Publish one command on /cmd_vel with its attachment (a non-finite one is refused)."""
        if not cmd.is_finite():
            raise ValueError(f"refusing to publish a non-finite command: {cmd}")
        payload = self.codec.twist(cmd, self.cmd.msgtype, self.cmd_frame)
        t_ns = int(self.clock() * 1e9)
        self._pub.put(payload, attachment=attachment(next(self._seq), t_ns, self._gid))
        self.counters.published += 1
        if self.tap is not None:
            self._to_tap(self.cmd.name, self.cmd.msgtype, self._tap_ns(), payload)

    def close(self) -> None:
        """Undeclare the subscriptions, the publisher and the graph tokens."""
        for x in (*self._subs, self._pub, *self._tokens):
            try:
                x.undeclare()
            except Exception:  # noqa: BLE001 - already closed with the session
                pass
        self._subs, self._tokens = [], []
