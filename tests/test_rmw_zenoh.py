"""The ROS 2 (rmw_zenoh) wire format, against a ROS side emulated from the reference facts.

Two real zenoh sessions on 127.0.0.1 (multicast scouting off): ``robot`` plays turtlebot3_node
and the LDS driver (CDR payloads built with rosbags' Jazzy typestore, 33-byte attachments, the
exact keys a ROS subscriber uses), ``bridge`` is the onboard side under test.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from link_support import wait_for
from rosbags.typesys import Stores, get_typestore

from ugv_stack.bridge.link_process import free_port
from ugv_stack.bridge.rmw_zenoh import (
    ATTACHMENT_LEN,
    CMD_TOPIC,
    QOS_SENSOR_DATA,
    TYPE_HASHES,
    RmwZenohBridge,
    TopicSpec,
    attachment,
    dds_type_name,
    entity_token,
    parse_attachment,
    topic_key,
)
from ugv_stack.bridge.zenoh_session import make_config, open_session
from ugv_stack.messages import Header, Imu, Odometry, Scan, Twist

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
GID = bytes(range(16))


def test_type_hashes_are_those_rosbags_computes_for_jazzy():
    for msgtype, h in TYPE_HASHES.items():
        assert TS.hash_rihs01(msgtype) == h, msgtype


def test_qos_strings_convert_to_the_profiles_a_recording_stores():
    from rosbags.interfaces import QosDurability, QosHistory, QosReliability

    from ugv_stack.bridge.rmw_zenoh import QOS_DEFAULT_10, qos_profile

    sensor = qos_profile(QOS_SENSOR_DATA)
    assert sensor.reliability == QosReliability.BEST_EFFORT and sensor.depth == 5
    assert sensor.durability == QosDurability.VOLATILE and sensor.history == QosHistory.KEEP_LAST
    assert qos_profile(QOS_DEFAULT_10).reliability == QosReliability.RELIABLE
    latched = qos_profile("1:1:2,:1,500:,:,,")  # transient local, keep all, 1.5 s deadline
    assert latched.durability == QosDurability.TRANSIENT_LOCAL
    assert latched.history == QosHistory.KEEP_ALL and latched.depth == 42
    assert (latched.deadline.sec, latched.deadline.nsec) == (1, 500)
    half = qos_profile("::,10:0,:,:,,")  # an empty part of a time is that part of "infinite"
    assert (half.deadline.sec, half.deadline.nsec) == (0, 854775807)
    for bad in ("", "1:2", "x::,5:,:,:,,", "9::,5:,:,:,,", "::5:,:,:,,", "::,-5:,:,:,,"):
        with pytest.raises(ValueError, match="QoS"):
            qos_profile(bad)


def test_keys_attachment_and_graph_tokens_follow_the_reference():
    assert topic_key(0, "/cmd_vel", "geometry_msgs/msg/TwistStamped") == (
        "0/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/" + TYPE_HASHES[CMD_TOPIC.msgtype]
    )
    assert topic_key(7, "/robot1/scan", "sensor_msgs/msg/LaserScan").startswith(
        "7/robot1/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c1"
    )
    raw = attachment(5, 1_700_000_000_123_456_789, GID)
    assert len(raw) == ATTACHMENT_LEN == 33
    assert raw == struct.pack("<qqB", 5, 1_700_000_000_123_456_789, 16) + GID
    assert parse_attachment(raw) == (5, 1_700_000_000_123_456_789, GID)
    for bad in (raw[:-1], raw + b"\0", raw[:16] + b"\x08" + GID):
        with pytest.raises(ValueError):
            parse_attachment(bad)
    spec = TopicSpec("/scan", "sensor_msgs/msg/LaserScan", QOS_SENSOR_DATA)
    tok = entity_token(0, "abcd", 0, 3, "MS", "", "ugv_stack", spec)
    assert tok == (
        "@ros2_lv/0/abcd/0/3/MS/%/%/ugv_stack/%scan/sensor_msgs::msg::dds_::LaserScan_/"
        f"{TYPE_HASHES['sensor_msgs/msg/LaserScan']}/2::,5:,:,:,,"
    )
    assert dds_type_name("nav_msgs/msg/Odometry") == "nav_msgs::msg::dds_::Odometry_"


@pytest.fixture()
def pair():
    """(robot session, bridge session) connected over loopback."""
    port = free_port()
    robot = open_session(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    onboard = open_session(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        yield robot, onboard
    finally:
        onboard.close()
        robot.close()


def _time(t: float):
    ns = int(round(t * 1e9))
    return T["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9)


def _header(t: float, frame: str):
    return T["std_msgs/msg/Header"](_time(t), frame)


def _scan(t: float) -> bytes:
    ranges = np.full(360, 2.0, dtype=np.float32)
    ranges[10:20] = np.inf  # free beams (REP-117)
    ranges[90] = np.nan
    m = T["sensor_msgs/msg/LaserScan"](
        _header(t, "base_scan"), 0.0, 2 * math.pi - math.radians(1), math.radians(1), 0.0, 0.2,
        0.12, 3.5, ranges, np.zeros(0, dtype=np.float32),
    )  # fmt: skip
    return bytes(TS.serialize_cdr(m, "sensor_msgs/msg/LaserScan"))


def _odom(t: float, x: float, yaw: float) -> bytes:
    g = T
    q = g["geometry_msgs/msg/Quaternion"](0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    pose = g["geometry_msgs/msg/Pose"](g["geometry_msgs/msg/Point"](x, 0.5, 0.0), q)
    cov = np.zeros(36)
    cov[0] = cov[7] = 1e-4
    cov[35] = 4e-4
    twist = g["geometry_msgs/msg/Twist"](
        g["geometry_msgs/msg/Vector3"](0.2, 0.0, 0.0), g["geometry_msgs/msg/Vector3"](0, 0, 0.1)
    )
    m = g["nav_msgs/msg/Odometry"](
        _header(t, "odom"),
        "base_footprint",
        g["geometry_msgs/msg/PoseWithCovariance"](pose, cov),
        g["geometry_msgs/msg/TwistWithCovariance"](twist, np.zeros(36)),
    )
    return bytes(TS.serialize_cdr(m, "nav_msgs/msg/Odometry"))


def _imu(t: float, wz: float) -> bytes:
    g = T
    v = g["geometry_msgs/msg/Vector3"]
    cov = np.zeros(9)
    cov[8] = 2.5e-5
    m = g["sensor_msgs/msg/Imu"](
        _header(t, "imu_link"), g["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
        np.zeros(9), v(0.0, 0.0, wz), cov, v(0.1, 0.0, 9.8), np.zeros(9),
    )  # fmt: skip
    return bytes(TS.serialize_cdr(m, "sensor_msgs/msg/Imu"))


def _put(session, topic: str, msgtype: str, payload: bytes, seq: int) -> None:
    session.put(
        topic_key(0, topic, msgtype), payload, attachment=attachment(seq, 1_000_000 * seq, GID)
    )


def test_robot_topics_arrive_as_messages_in_ros_units(pair):
    robot, onboard = pair
    bridge = RmwZenohBridge(onboard, clock=lambda: 100.0)
    try:
        got: list = []

        def everything_arrived() -> bool:  # late discovery samples (stamp 12.5) may come too
            got.extend(m for m in bridge.poll() if m.header.stamp > 12.55)
            return len(got) >= 3

        # Discovery takes a moment: publish until the first samples arrive.
        assert wait_for(lambda: (_put(robot, "/odom", "nav_msgs/msg/Odometry",
                                      _odom(12.5, 1.0, 0.3), 1) or bridge.counters.received),
                        timeout_s=10.0)  # fmt: skip
        _put(robot, "/scan", "sensor_msgs/msg/LaserScan", _scan(12.6), 1)
        _put(robot, "/odom", "nav_msgs/msg/Odometry", _odom(12.65, 1.1, -0.4), 5)
        _put(robot, "/imu", "sensor_msgs/msg/Imu", _imu(12.66, 0.25), 1)
        assert wait_for(everything_arrived, timeout_s=5.0)
        scan = next(m for m in got if isinstance(m, Scan))
        assert scan.header.stamp == pytest.approx(12.6) and scan.header.frame_id == "base_scan"
        assert len(scan.ranges) == 360 and np.isinf(scan.ranges[15]) and np.isnan(scan.ranges[90])
        assert scan.range_max == pytest.approx(3.5)
        odom = next(m for m in got if isinstance(m, Odometry))
        assert odom.header.stamp == pytest.approx(12.65)
        assert (odom.pose.x, odom.pose.y, odom.pose.yaw) == pytest.approx((1.1, 0.5, -0.4))
        assert (odom.v, odom.w) == pytest.approx((0.2, 0.1))
        assert odom.pose_covariance[2, 2] == pytest.approx(4e-4)
        imu = next(m for m in got if isinstance(m, Imu))
        assert imu.wz == pytest.approx(0.25) and imu.wz_variance == pytest.approx(2.5e-5)
        # The odometry publisher skipped sequence numbers 2-4: three messages lost.
        assert bridge.counters.lost.get("/odom", 0) >= 3
    finally:
        bridge.close()


def test_a_malformed_sample_is_counted_and_dropped_never_raised(pair):
    robot, onboard = pair
    bridge = RmwZenohBridge(onboard)
    got: list = []
    try:
        key = topic_key(0, "/scan", "sensor_msgs/msg/LaserScan")

        def sent_and_counted() -> bool:  # decoding happens when the control loop polls
            robot.put(key, b"\x00\x01\x00\x00garbage", attachment=attachment(1, 0, GID))
            got.extend(bridge.poll())
            return bridge.counters.malformed.get("/scan", 0) > 0

        assert wait_for(sent_and_counted, timeout_s=10.0)
        robot.put(key, _scan(1.0), attachment=b"short")  # a bad attachment: dropped too
        _put(robot, "/scan", "sensor_msgs/msg/LaserScan", _scan(2.0), 2)

        def good_scan() -> bool:
            got.extend(bridge.poll())
            return any(m.header.stamp == 2.0 for m in got)

        assert wait_for(good_scan)
        assert bridge.counters.malformed["/scan"] >= 2
        assert got and all(isinstance(m, Scan) and m.header.stamp == 2.0 for m in got)
        # A publisher with the wrong type hash is never delivered (its key differs).
        wrong = key.rsplit("/", 1)[0] + "/RIHS01_" + "0" * 64
        before = dict(bridge.counters.received), dict(bridge.counters.malformed)
        robot.put(wrong, _scan(3.0), attachment=attachment(3, 0, GID))
        _put(robot, "/imu", "sensor_msgs/msg/Imu", _imu(3.1, 0.0), 1)  # a marker sent after it
        assert wait_for(lambda: bridge.counters.received.get("/imu", 0) == 1)
        assert [type(m) for m in bridge.poll()] == [Imu]
        assert bridge.counters.received.get("/scan") == before[0].get("/scan")
        assert bridge.counters.malformed == before[1]
    finally:
        bridge.close()


def test_a_failing_recorder_is_switched_off_and_the_bridge_goes_on(pair):
    """A tap that raises (a recorder on a full disk) must never take the control loop down:
    it is switched off, counted, and samples and commands keep flowing."""
    robot, onboard = pair
    calls = []

    def tap(topic, msgtype, t_ns, raw):
        calls.append(topic)
        if len(calls) > 2:
            raise OSError(28, "No space left on device")

    bridge = RmwZenohBridge(onboard, tap=tap)
    try:
        for _ in range(4):
            bridge.send(Twist(0.0, 0.0, 1.0))
            bridge.note('{"event": "x"}')
        assert bridge.counters.published == 4 and bridge.counters.tap_errors == 1
        assert bridge.tap is None and "No space left" in bridge.tap_error and len(calls) == 3
        got: list = []

        def odom_in() -> bool:
            _put(robot, "/odom", "nav_msgs/msg/Odometry", _odom(5.0, 1.0, 0.0), 1)
            got.extend(bridge.poll())
            return bool(got)

        assert wait_for(odom_in, timeout_s=10.0)
        assert isinstance(got[0], Odometry)
    finally:
        bridge.close()


def test_a_sample_without_a_header_stamp_gets_the_time_it_was_taken_in():
    """Live and in a replay alike: a zero stamp becomes the poll's time (the one the recording
    keeps), and it does not count in the stamp-lag estimate."""
    from ugv_stack.bridge.rmw_zenoh import RosCodec, ros_time

    codec = RosCodec()
    raw = codec.imu(Imu(Header(0.0, "imu_link"), 0.1))
    m = codec.decode("sensor_msgs/msg/Imu", raw, 123.456)
    assert m.header.stamp == 123.456
    for t in (1.7e9 + 0.1, 1765971234.567891, 42.0):  # a stamp that round-trips exactly
        q = ros_time(t)
        assert abs(q - t) < 1e-6
        back = codec.decode(
            "geometry_msgs/msg/TwistStamped",
            codec.twist(Twist(0, 0, q), "geometry_msgs/msg/TwistStamped"),
            0.0,
        )
        assert back.stamp == q


@pytest.mark.parametrize("msgtype", ["geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist"])
def test_commands_reach_a_ros_subscriber_with_consecutive_sequence_numbers(pair, msgtype):
    robot, onboard = pair
    samples = []
    sub = robot.declare_subscriber(topic_key(0, "/cmd_vel", msgtype), samples.append)
    bridge = RmwZenohBridge(onboard, cmd=TopicSpec("/cmd_vel", msgtype), clock=lambda: 50.0)
    try:
        assert wait_for(lambda: bridge.send(Twist(0.0, 0.0, 49.9)) or samples, timeout_s=10.0)
        for i in range(3):
            bridge.send(Twist(0.1 * i, -0.5, 50.0 + 0.1 * i))

        def decoded():  # (message, attachment) of the three commands (w = -0.5), in order
            out = []
            for s in list(samples):
                m = TS.deserialize_cdr(s.payload.to_bytes(), msgtype)
                tw = m.twist if msgtype.endswith("Stamped") else m
                if tw.angular.z == -0.5:
                    out.append((m, tw, parse_attachment(s.attachment.to_bytes())))
            return out

        assert wait_for(lambda: len(decoded()) >= 3)
        seqs = []
        for i, (m, tw, (seq, t_ns, gid)) in enumerate(decoded()):
            assert tw.linear.x == pytest.approx(0.1 * i)
            if msgtype.endswith("Stamped"):
                stamp = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                assert stamp == pytest.approx(50.0 + 0.1 * i) and m.header.frame_id
            assert t_ns == 50_000_000_000 and len(gid) == 16
            seqs.append(seq)
        assert seqs == list(range(seqs[0], seqs[0] + 3)) and seqs[0] >= 2
        with pytest.raises(ValueError, match="non-finite"):
            bridge.send(Twist(math.nan, 0.0, 50.0))
    finally:
        bridge.close()
        sub.undeclare()


def test_the_node_and_its_topics_show_in_the_ros_graph(pair):
    robot, onboard = pair
    bridge = RmwZenohBridge(onboard, node="sprayer", namespace="/farm/")
    try:
        keys: set[str] = set()

        def graph() -> bool:
            for r in robot.liveliness().get("@ros2_lv/0/**", timeout=1.0):
                if r.ok is not None:
                    keys.add(str(r.ok.key_expr))
            return len(keys) >= 5

        assert wait_for(graph, timeout_s=10.0)
        zid = str(onboard.zid())
        assert f"@ros2_lv/0/{zid}/0/0/NN/%/%farm/sprayer" in keys
        ours = sorted(k for k in keys if k.split("/")[2] == zid)
        assert sorted(k.split("/")[5] for k in ours) == ["MP", "MS", "MS", "MS", "NN"]
        # The namespace prefixes every topic, in the keys as in the tokens.
        scan = TopicSpec("/farm/scan", "sensor_msgs/msg/LaserScan", QOS_SENSOR_DATA)
        cmd = TopicSpec("/farm/cmd_vel", CMD_TOPIC.msgtype)
        assert entity_token(0, zid, 0, 1, "MS", "/farm", "sprayer", scan) in ours
        assert entity_token(0, zid, 0, 4, "MP", "/farm", "sprayer", cmd) in ours
        assert bridge.cmd_key == topic_key(0, "/farm/cmd_vel", CMD_TOPIC.msgtype)
        for bad in ("a*", "a#b", "a//b", "1robot"):
            with pytest.raises(ValueError, match="namespace"):
                RmwZenohBridge(onboard, namespace=bad)
    finally:
        bridge.close()


def test_the_codec_round_trips_robot_messages_through_cdr():
    from ugv_stack.bridge.rmw_zenoh import RosCodec
    from ugv_stack.messages import Header, Pose2D

    codec = RosCodec()
    ranges = np.linspace(0.2, 3.4, 412)
    ranges[[3, 7]] = np.inf, np.nan
    scan = Scan(Header(1.7e9 + 0.25, "base_scan"), -3.1, 3.1, 6.2 / 411, 0.16, 8.0, ranges)
    odom = Odometry(
        Header(1.7e9 + 0.3, "odom"), Pose2D(2.0, -1.0, 2.9), 0.21, -0.4, "base_footprint",
        np.diag([1e-4, 2e-4, 3e-4]), np.diag([5e-4, 0.0, 6e-4]),
    )  # fmt: skip
    imu = Imu(Header(1.7e9 + 0.31, "imu_link"), -0.4, 2e-5, 0.1, 0.0)
    for m in (scan, odom, imu):
        msgtype, raw = codec.encode(m)
        assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little endian
        back = codec.decode(msgtype, raw, 0.0)
        assert type(back) is type(m) and back.header.frame_id == m.header.frame_id
        assert back.header.stamp == pytest.approx(m.header.stamp, abs=1e-6)
    s2 = codec.decode("sensor_msgs/msg/LaserScan", codec.scan(scan), 0.0)
    assert np.allclose(s2.ranges, ranges.astype(np.float32), equal_nan=True)
    o2 = codec.decode("nav_msgs/msg/Odometry", codec.odometry(odom), 0.0)
    assert (o2.pose.x, o2.pose.y, o2.pose.yaw, o2.v, o2.w) == pytest.approx(
        (2.0, -1.0, 2.9, 0.21, -0.4)
    )
    assert np.allclose(o2.pose_covariance, odom.pose_covariance)
    i2 = codec.decode("sensor_msgs/msg/Imu", codec.imu(imu), 0.0)
    assert (i2.wz, i2.wz_variance) == pytest.approx((-0.4, 2e-5))
    with pytest.raises(TypeError):
        codec.encode(Twist(0.0, 0.0))


def test_random_bytes_on_the_robot_topics_never_raise_and_are_counted(pair):
    """Fuzz: whatever arrives on the exact keys (random bytes, truncated real samples, a bad
    attachment) is counted as malformed and never reaches the control loop."""
    robot, onboard = pair
    bridge = RmwZenohBridge(onboard)
    rng = np.random.default_rng(3)
    good = {"/scan": _scan(1.0), "/odom": _odom(1.0, 0.0, 0.0), "/imu": _imu(1.0, 0.0)}
    types = {
        "/scan": "sensor_msgs/msg/LaserScan",
        "/odom": "nav_msgs/msg/Odometry",
        "/imu": "sensor_msgs/msg/Imu",
    }
    try:
        key = topic_key(0, "/imu", types["/imu"])
        assert wait_for(  # discovery: until a marker sample gets through
            lambda: (
                robot.put(key, good["/imu"], attachment=attachment(1, 0, GID))
                or bridge.counters.received
            ),
            timeout_s=10.0,
        )
        bridge.poll()
        sent = 0
        for i in range(60):
            topic = ("/scan", "/odom", "/imu")[i % 3]
            k = topic_key(0, topic, types[topic])
            if i % 2:
                raw = rng.bytes(int(rng.integers(0, 200)))
            else:
                raw = good[topic][: int(rng.integers(0, len(good[topic]) - 1))]
            robot.put(k, raw, attachment=attachment(i + 2, 0, GID))
            sent += 1
        decoded: list = []

        def counted() -> bool:
            decoded.extend(bridge.poll())
            return sum(bridge.counters.malformed.values()) >= sent - 3

        assert wait_for(counted)
        # Anything that did decode is a proper message, and the runtime takes it without
        # raising and commands something finite; nothing raised into zenoh's threads.
        from ugv_stack.field import DEMO_FIELD, load_field
        from ugv_stack.policy.onnx_runner import OnnxPolicy
        from ugv_stack.runtime import Runtime

        rt = Runtime(OnnxPolicy(), load_field(DEMO_FIELD))
        for m in decoded:
            assert isinstance(m, (Scan, Odometry, Imu))
            rt.handle(m)
            assert rt.tick(m.header.stamp).cmd.is_finite()
    finally:
        bridge.close()
