"""The onboard runtime driving a ROS 2 robot over the rmw_zenoh wire format, end to end.

The robot is the pybullet TurtleBot3 behind rmw_zenoh topics (``sim.ros_robot``), in real time on
loopback; its odometry starts at (0, 0, 0) where it stands, as a booted robot's does. The
onboard side is :class:`RosSession` with :class:`RmwZenohBridge` in its own zenoh session.
"""

from __future__ import annotations

import math
import time

import pytest

from ugv_stack.bridge.link_process import free_port
from ugv_stack.bridge.rmw_zenoh import RmwZenohBridge
from ugv_stack.bridge.ros_robot import RosSession, map_from_odom
from ugv_stack.bridge.zenoh_session import make_config, open_session
from ugv_stack.field import DEMO_FIELD, load_field
from ugv_stack.messages import Goal, Pose2D
from ugv_stack.policy.onnx_runner import OnnxPolicy

START = Pose2D(1.1, 2.0, 0.0)  # the demo's start, in the lane between rows 1 and 3


def test_map_from_odom_puts_the_odometry_pose_at_the_start():
    """Through the runtime's own composition (``Runtime._to_map``), not a copy of it."""
    from ugv_stack.runtime import Runtime

    rt = Runtime(OnnxPolicy(), load_field(DEMO_FIELD))
    for odom in (Pose2D(0.0, 0.0, 0.0), Pose2D(0.7, -0.3, 1.2), Pose2D(-5.0, 2.0, -3.0)):
        rt.map_from_odom = map_from_odom(START, odom)
        p = rt._to_map(odom)
        assert (p.x, p.y) == pytest.approx((START.x, START.y))
        assert math.remainder(p.yaw - START.yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_a_goal_is_sprayed_on_a_ros_robot_reached_only_through_rmw_zenoh(tmp_path):
    """... and the session's recording replays tick for tick: the same commands again."""
    from sim.ros_robot import SimRosRobot
    from ugv_stack.bridge.replay import replay_bag, summary
    from ugv_stack.bridge.rosbag import BagRecorder
    from ugv_stack.policy.heuristic import HeadingPolicy

    fm = load_field(DEMO_FIELD)
    port = free_port()
    robot_session = open_session(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    onboard_session = open_session(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
    robot = SimRosRobot(robot_session, fm, start=START, mode="static").start()
    recorder = BagRecorder(tmp_path / "bag")
    bridge = RmwZenohBridge(onboard_session, tap=recorder)
    try:
        session = RosSession(fm, OnnxPolicy(), bridge, start=START)
        goal = Goal("g-ros-1", 2.1, 2.0, crop_id="R1-P3")
        deadline = time.monotonic() + 10.0
        while not session.anchored and time.monotonic() < deadline:  # discovery, first odom
            session.step()
            time.sleep(0.1)
        assert session.anchored, "no odometry arrived over rmw_zenoh"
        statuses = session.set_goal(goal)
        assert [s.state for s in statuses] == ["active"]
        outcome = None
        deadline = time.monotonic() + 30.0
        while outcome is None and time.monotonic() < deadline:
            t = time.monotonic()
            _, _, outcome = session.step()
            time.sleep(max(0.0, 0.1 - (time.monotonic() - t)))
        assert robot.error is None
        assert outcome == "sprayed"
        truth = robot.truth()["pose"]
        assert math.hypot(truth.x - goal.x, truth.y - goal.y) < 0.2  # where it really is
        assert truth.x > START.x + 0.8  # it drove there on the commands it was sent
        res = session.result()
        assert res.goals[0].outcome == "sprayed" and res.goals[0].path_m > 0.8
        c = bridge.counters
        assert c.received.get("/scan", 0) > 5 and c.received.get("/odom", 0) > 20
        assert c.received.get("/imu", 0) > 20 and not c.malformed and not c.lost
        assert robot.commands >= session.ticks - 5 and robot.bad_commands == 0
        lag = bridge.stamp_lag_s()  # same clock, loopback: transport delay only
        assert lag is not None and 0.0 <= lag < 0.05
        session.shutdown()
        ticks = session.ticks
    finally:
        bridge.close()
        robot.stop()
        onboard_session.close()
        robot_session.close()
        recorder.close()
    rep = replay_bag(tmp_path / "bag", fm, OnnxPolicy())
    out = summary(rep)
    assert rep.ticks == ticks and out["identical"], out
    assert ["g-ros-1", "sprayed", ""] in out["statuses"]
    moving = sum(abs(v) > 0.01 for _, v, _ in rep.recorded)
    assert moving > 20  # the replayed ticks include the drive, not only standstill
    other = summary(replay_bag(tmp_path / "bag", fm, HeadingPolicy()))  # another planner
    assert other["ticks"] == ticks and other["differing_ticks"] > 0 and other["finite"]


def _ground_send(link: int, key, x: float, y: float, crop: str) -> None:
    """``ugv-stack ground send`` of one goal to the service's link on port ``link``."""
    import subprocess
    import sys

    sent = subprocess.run(
        [sys.executable, "-m", "ugv_stack.cli", "ground", "send", "--robot", "ugv1",
         "--connect", f"tcp/127.0.0.1:{link}", "--key", str(key),
         "--x", str(x), "--y", str(y), "--crop-id", crop],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert sent.returncode == 0 and "accepted" in sent.stdout, sent.stdout + sent.stderr


def test_the_onboard_service_drives_a_ros_robot_with_goals_from_the_ground_station(tmp_path):
    """The commands a user runs: ``sim ros-robot`` (the robot, its router's port), ``run --ros``
    (the onboard service, ground link on another port), ``ground send`` and ``ground watch``."""
    import json
    import signal
    import subprocess
    import sys

    cli = [sys.executable, "-m", "ugv_stack.cli"]
    key = tmp_path / "ugv1.key"
    subprocess.run([*cli, "ground", "keygen", "--out", str(key)], check=True, timeout=30)
    ros, link = free_port(), free_port()
    robot = service = None
    try:
        # The service starts before the robot, and the goal arrives before the robot does: it
        # waits in the queue until odometry comes (it must not fail "no_odometry").
        service = subprocess.Popen(
            [*cli, "run", "--ros", "--ros-connect", f"tcp/127.0.0.1:{ros}",
             "--listen", f"tcp/127.0.0.1:{link}", "--db", str(tmp_path / "q.db"),
             "--key", str(key), "--out", str(tmp_path / "out"), "--record", str(tmp_path / "bag")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert json.loads(service.stdout.readline())["event"] == "ready"
        _ground_send(link, key, 2.1, 2.0, "R1-P3")
        time.sleep(1.0)  # a few ticks of the service with the goal queued and no robot
        robot = subprocess.Popen(
            [*cli, "sim", "ros-robot", "--listen", f"tcp/127.0.0.1:{ros}"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert json.loads(robot.stdout.readline())["event"] == "ready"
        deadline, state = time.monotonic() + 40.0, ""
        while time.monotonic() < deadline and "sprayed" not in state:
            time.sleep(1.0)
            state = subprocess.run(
                [*cli, "ground", "watch", "--robot", "ugv1", "--once",
                 "--connect", f"tcp/127.0.0.1:{link}"],
                capture_output=True, text=True, timeout=30,
            ).stdout  # fmt: skip
        assert "sprayed" in state, state
    finally:
        outs = []
        for p in (service, robot):  # the service first: its stop commands reach the robot
            if p is not None:
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
                outs.append(p.communicate(timeout=30))
    stopped = json.loads(outs[0][0].strip().splitlines()[-1])
    assert service.returncode == 0 and stopped["event"] == "stopped", outs[0][1][-2000:]
    err = outs[0][1]  # the robot reads /cmd_vel as TwistStamped: no graph warning
    assert "subscribed as" not in err and "no subscriber" not in err, err
    assert not stopped["ros"]["malformed"] and stopped["ros"]["received"]["/scan"] > 5
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["robot"] == "ros" and report["sprayed"] == 1
    final = json.loads(outs[1][0].strip().splitlines()[-1])  # where the robot really ended
    assert math.hypot(final["pose"]["x"] - 2.1, final["pose"]["y"] - 2.0) < 0.2
    assert final["commands"] >= stopped["ros"]["published"] - 3 and final["contacts"] == []
    assert final["last_command"] == [0.0, 0.0]  # the service's stop commands reached it
    # The recording: what crossed the wire, readable by the bag replay.
    from ugv_stack.bridge.rosbag import BagReader

    bag = BagReader(tmp_path / "bag", typestore="jazzy")
    assert set(bag.topics) == {"/scan", "/odom", "/imu", "/cmd_vel", "/ugv_stack/events"}
    import yaml  # each topic's QoS in the metadata, as rosbag2 records it (for ros2 bag play)

    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    qos = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]
        for t in meta["rosbag2_bagfile_information"]["topics_with_message_count"]
    }
    assert (qos["/scan"]["reliability"], qos["/scan"]["depth"]) == ("best_effort", 5)
    for topic in ("/odom", "/imu", "/cmd_vel", "/ugv_stack/events"):
        assert (qos[topic]["reliability"], qos[topic]["depth"]) == ("reliable", 10), topic
    n = {t: 0 for t in bag.topics}
    for m in bag.messages():
        n[m.topic] += 1
    events = bag._open(
        lambda r: [
            json.loads(r.deserialize(raw, c.msgtype).data)["event"]
            for c, _, raw in r.messages(
                connections=[c for c in r.connections if c.msgtype.startswith("std_msgs")]
            )
        ]
    )
    # The anchor, the goal and its clearing after the spray, the shutdown.
    assert sorted(events) == ["anchor", "goal", "goal", "session", "shutdown"]
    assert events[0] == "session" and events[-1] == "shutdown"
    n["/ugv_stack/events"] = len(events)
    assert n["/cmd_vel"] == stopped["ros"]["published"]
    assert n["/scan"] == stopped["ros"]["received"]["/scan"]
    assert stopped["ros"]["recorded"]["samples"] == sum(n.values())
    # ... and it replays through the runtime tick for tick (the HIL regression check).
    rep = subprocess.run(
        [*cli, "replay", str(tmp_path / "bag"), "--json", "--expect-identical",
         "--out", str(tmp_path / "replay")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert rep.returncode == 0, rep.stdout + rep.stderr
    summary = json.loads(rep.stdout)
    assert summary["identical"] and summary["ticks"] == stopped["ros"]["published"] - 3
    assert any(state == "sprayed" for _, state, _ in summary["statuses"])
    assert (tmp_path / "replay" / "replay.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "replay" / "replay.json").read_text())["identical"]


def test_a_recording_goes_to_a_new_folder_only(tmp_path):
    from ugv_stack.bridge.rosbag import BagRecorder
    from ugv_stack.errors import UserError

    (tmp_path / "old").mkdir()
    with pytest.raises(UserError, match="already exists"):
        BagRecorder(tmp_path / "old")
    with pytest.raises(UserError, match="storage"):
        BagRecorder(tmp_path / "new", storage="tape")


def test_the_recorder_writes_in_order_on_its_own_thread_and_reports_a_failed_write(tmp_path):
    from ugv_stack.bridge.rmw_zenoh import RosCodec
    from ugv_stack.bridge.rosbag import BagReader, BagRecorder
    from ugv_stack.messages import Header, Imu

    codec = RosCodec()
    rec = BagRecorder(tmp_path / "bag")
    for i in range(50):
        raw = codec.imu(Imu(Header(10.0 + i * 0.05, "imu_link"), 0.01 * i))
        rec("/imu", "sensor_msgs/msg/Imu", 1_000 + i, raw)
    rec.close()
    assert rec.written == 50 and rec.dropped == 0
    wz = [m.msg.wz for m in BagReader(tmp_path / "bag", typestore="jazzy").messages()]
    assert wz == pytest.approx([0.01 * i for i in range(50)])  # all of them, in call order
    # A write that fails (a full disk) makes the next call raise, with the reason.
    rec = BagRecorder(tmp_path / "bag2")

    def full(*_):
        raise OSError(28, "No space left on device")

    rec._writer.write = full
    raw = codec.imu(Imu(Header(1.0, "imu_link"), 0.0))
    rec("/imu", "sensor_msgs/msg/Imu", 1, raw)
    deadline = time.monotonic() + 5.0
    while not rec.error and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(OSError, match="No space left"):
        rec("/imu", "sensor_msgs/msg/Imu", 2, raw)
    rec.close()
    assert rec.written == 0


def test_a_recording_from_before_the_creep_phase_replays_without_it():
    from ugv_stack.bridge.replay import _config_from

    assert _config_from({"use_supervisor": True}).recovery_creep_mps == 0.0
    assert _config_from({"recovery_creep_mps": 0.08}).recovery_creep_mps == 0.08


def test_goals_wait_while_the_scans_do_not_match_the_map_at_the_given_start():
    """A wrong --start (0.4 m off, between two rows) anchors the map wrongly: the scan-to-map
    match never pairs enough returns, so the session is not ready and says why; at the right
    start it is ready within a few scans."""
    from sim.ros_robot import SimRosRobot

    fm = load_field(DEMO_FIELD)
    port = free_port()
    robot_session = open_session(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    onboard_session = open_session(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
    robot = SimRosRobot(robot_session, fm, start=START, mode="static").start()
    try:
        for given, expect_ready in ((Pose2D(1.1, 2.4, 0.0), False), (START, True)):
            bridge = RmwZenohBridge(onboard_session)
            session = RosSession(fm, OnnxPolicy(), bridge, start=given)
            deadline = time.monotonic() + 6.0
            while time.monotonic() < deadline and not session.ready():
                session.step()
                time.sleep(0.1)
            assert session.anchored
            assert session.ready() == expect_ready, session.not_ready_reason()
            if not expect_ready:
                assert "do not match the field map" in session.not_ready_reason()
            bridge.close()
    finally:
        robot.stop()
        onboard_session.close()
        robot_session.close()


def test_a_restarted_session_takes_the_saved_anchor_back_while_the_odometry_continues():
    """What ``run --start resume`` does: the anchor a session saved puts a new session's robot
    where it is (ready at once, the scans match); if the robot's odometry does not continue the
    saved one (turtlebot3_node restarted too), the anchor is refused and goals wait, saying why."""
    from dataclasses import replace

    from sim.ros_robot import SimRosRobot
    from ugv_stack.bridge.resume import SavedAnchor
    from ugv_stack.perception.localise import compose

    fm = load_field(DEMO_FIELD)
    port = free_port()
    robot_session = open_session(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    onboard_session = open_session(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
    robot = SimRosRobot(robot_session, fm, start=START, mode="static").start()

    def run(session, seconds=6.0):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not session.ready():
            session.step()
            time.sleep(0.1)

    try:
        bridge = RmwZenohBridge(onboard_session)
        first = RosSession(fm, OnnxPolicy(), bridge, start=START)
        run(first)
        assert first.ready(), first.not_ready_reason()
        gid, seq = bridge.publisher("nav_msgs/msg/Odometry")
        saved = SavedAnchor(
            first.runtime.map_from_odom, first.runtime.ekf.pose(), gid, seq, "ugv1", "", "f", 0.0
        )
        bridge.close()
        far = Pose2D(saved.odom.x + 0.6, saved.odom.y, saved.odom.yaw)
        for anchor, why in (
            (saved, ""),
            (replace(saved, odom_gid="00" * 16), "another publisher"),  # a restarted node
            (replace(saved, odom=far), "0.60 m from the saved"),
        ):
            bridge = RmwZenohBridge(onboard_session)
            again = RosSession(
                fm, OnnxPolicy(), bridge, start=compose(anchor.map_from_odom, anchor.odom),
                resume=anchor,
            )  # fmt: skip
            run(again, 3.0)
            assert again.ready() == (not why), again.not_ready_reason()
            if not why:  # the saved anchor, then the map match's small corrections
                now, mo = again.runtime.map_from_odom, saved.map_from_odom
                assert math.hypot(now.x - mo.x, now.y - mo.y) < 0.01
            else:  # refused for good, saying why
                assert not again.anchored and why in again.not_ready_reason()
                assert "did turtlebot3_node restart" in again.not_ready_reason()
            bridge.close()
    finally:
        robot.stop()
        onboard_session.close()
        robot_session.close()


def test_the_service_says_when_the_robot_reads_cmd_vel_as_another_type(tmp_path):
    """A robot brought up without ``enable_stamped_cmd_vel`` reads Twist: the service's
    TwistStamped commands would go to nobody, and it says so once the robot is up."""
    import subprocess
    import sys

    from link_support import interrupt, lines_of

    cli = [sys.executable, "-m", "ugv_stack.cli"]
    key = tmp_path / "ugv1.key"
    subprocess.run([*cli, "ground", "keygen", "--out", str(key)], check=True, timeout=30)
    ros, link = free_port(), free_port()
    robot = subprocess.Popen(
        [*cli, "sim", "ros-robot", "--listen", f"tcp/127.0.0.1:{ros}", "--cmd-type", "plain"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    service = None
    try:
        assert '"ready"' in robot.stdout.readline()
        service = subprocess.Popen(
            [*cli, "run", "--ros", "--ros-connect", f"tcp/127.0.0.1:{ros}",
             "--listen", f"tcp/127.0.0.1:{link}", "--db", str(tmp_path / "q.db"),
             "--key", str(key)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        lines = lines_of(service.stderr)
        deadline = time.monotonic() + 40.0
        while time.monotonic() < deadline and not any("--cmd-type" in x for x in lines):
            time.sleep(0.2)
        err = "".join(lines)
    finally:
        interrupt(service, robot)
    assert "/cmd_vel is subscribed as geometry_msgs::msg::dds_::Twist_" in err, err
    assert "use --cmd-type plain" in err


def test_a_killed_service_restarted_with_start_resume_finishes_the_goal(tmp_path):
    """The crash path on a ROS robot, with the commands a user runs: ``sim ros-robot``,
    ``watchdog``, ``run --ros`` driving a goal; the service is killed (SIGKILL) half-way, the
    watchdog stops the robot, and ``run --ros --start resume`` takes the saved anchor and the
    active goal back from the queue and sprays it."""
    import json
    import signal
    import subprocess
    import sys

    from link_support import interrupt, lines_of, wait_for

    cli = [sys.executable, "-m", "ugv_stack.cli"]
    key = tmp_path / "ugv1.key"
    subprocess.run([*cli, "ground", "keygen", "--out", str(key)], check=True, timeout=30)
    ros, link = free_port(), free_port()
    router = ["--ros-connect", f"tcp/127.0.0.1:{ros}"]
    run = [*cli, "run", "--ros", *router, "--listen", f"tcp/127.0.0.1:{link}",
           "--db", str(tmp_path / "q.db"), "--key", str(key)]  # fmt: skip

    def watch() -> str:
        return subprocess.run(
            [*cli, "ground", "watch", "--robot", "ugv1", "--once",
             "--connect", f"tcp/127.0.0.1:{link}"],
            capture_output=True, text=True, timeout=30,
        ).stdout  # fmt: skip

    robot = dog = first = again = None
    try:
        robot = subprocess.Popen(
            [*cli, "sim", "ros-robot", "--listen", f"tcp/127.0.0.1:{ros}"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert '"ready"' in robot.stdout.readline()
        dog = subprocess.Popen([*cli, "watchdog", *router], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)  # fmt: skip
        dog_lines = lines_of(dog.stdout)
        first = subprocess.Popen(run, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert json.loads(first.stdout.readline())["event"] == "ready"
        _ground_send(link, key, 2.7, 2.8, "R3-P5")
        assert wait_for(lambda: "active" in watch(), 20.0, 1.0)
        time.sleep(6.0)  # driving
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)
        assert wait_for(lambda d=dog_lines: any('"silence"' in x for x in d), 5.0), dog_lines
        again = subprocess.Popen([*run, "--start", "resume"], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)  # fmt: skip
        err = lines_of(again.stderr)
        out = lines_of(again.stdout)
        assert wait_for(lambda: any('"resume"' in x for x in out), 30.0), "".join(out + err)
        assert wait_for(lambda: "sprayed" in watch(), 60.0, 1.0), "".join(out + err)
    finally:
        interrupt(again, first, dog)
        if robot is not None and robot.poll() is None:
            robot.send_signal(signal.SIGINT)
        robot_out = robot.communicate(timeout=30)[0] if robot is not None else ""
    final = json.loads(robot_out.strip().splitlines()[-1])  # where the robot really ended
    assert math.hypot(final["pose"]["x"] - 2.7, final["pose"]["y"] - 2.8) < 0.2
    assert final["contacts"] == []
