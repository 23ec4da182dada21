"""The /cmd_vel watchdog: its pure decision, then real zenoh on 127.0.0.1 with a publisher
process that is killed (SIGKILL) while the simulated robot drives on its last command."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from link_support import interrupt, lines_of, wait_for

from ugv_stack.bridge.cmd_watchdog import CmdWatchdog, WatchdogCore
from ugv_stack.bridge.link_process import free_port
from ugv_stack.bridge.rmw_zenoh import (
    CMD_TOPIC,
    GID_LEN,
    RosCodec,
    attachment,
    topic_key,
)
from ugv_stack.bridge.zenoh_session import make_config, open_session
from ugv_stack.messages import Twist


# -- the decision -------------------------------------------------------------------------
def _zeros(core: WatchdogCore, t0: float, t1: float, dt: float = 0.05) -> list[float]:
    out, t = [], t0
    while t <= t1 + 1e-9:
        if core.tick(round(t, 6)):
            out.append(round(t, 6))
        t += dt
    return out


def test_quiet_while_commands_come_then_zeros_every_period_for_the_hold():
    core = WatchdogCore(0.0, timeout_s=0.5, period_s=0.1, hold_s=1.0)
    for k in range(10):  # a command every 0.1 s up to t = 0.9
        core.command(0.1 * k, 0.2, 0.0)
        assert not core.tick(0.1 * k + 0.05)
    zeros = _zeros(core, 1.0, 4.0)
    assert zeros[0] == pytest.approx(1.45)  # first tick more than 0.5 s after the last one
    assert all(b - a == pytest.approx(0.1) for a, b in zip(zeros, zeros[1:], strict=False))
    assert zeros[-1] < 1.45 + 1.0  # then silent: the base holds zero
    kinds = [e.kind for e in core.events]
    assert kinds == ["silence", "held"]
    assert core.events[0].detail["last_command"] == (0.2, 0.0)
    assert core.events[0].detail["silent_s"] == pytest.approx(0.55)


def test_a_command_ends_the_stop_and_the_next_silence_stops_again():
    core = WatchdogCore(0.0, timeout_s=0.5, period_s=0.1, hold_s=2.0)
    assert _zeros(core, 0.0, 0.5) == []  # the start counts as a command
    assert _zeros(core, 0.55, 0.7)  # nothing came: zeros (the base may have been moving)
    core.command(0.8, 0.1, 0.3)
    assert _zeros(core, 0.85, 1.3) == []
    assert _zeros(core, 1.35, 1.5)
    assert [e.kind for e in core.events] == ["silence", "resumed", "silence"]


def test_nan_commands_keep_the_zeros_going_even_after_the_hold():
    core = WatchdogCore(0.0, timeout_s=0.5, period_s=0.1, hold_s=1.0)
    core.command(0.0, 0.2, 0.0)
    for k in range(1, 30):  # then NaN commands every 0.1 s for 2.9 s: silence, zeros throughout
        core.bad_command(0.1 * k)
    assert _zeros(core, 0.05, 2.9)  # (ticks after the NaNs in time order would be the same)
    core2 = WatchdogCore(0.0, timeout_s=0.5, period_s=0.1, hold_s=1.0)
    zeros = []
    for k in range(1, 60):  # interleaved: a NaN command every 0.1 s, ticks every 0.05 s
        t = round(0.05 * k, 6)
        if k % 2 == 0:
            core2.bad_command(t)
        if core2.tick(t):
            zeros.append(t)
    assert zeros[0] == pytest.approx(0.55) and zeros[-1] >= 2.9  # never "held" while NaNs come
    assert "held" not in [e.kind for e in core2.events]
    core2.tick(2.95 + 1.0)  # a second after the last NaN: held
    assert core2.events[-1].kind == "held"
    core2.bad_command(4.5)  # and a NaN after that stops the base again
    assert [e.kind for e in core2.events[-1:]] == ["bad_command"] and core2.tick(4.55)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_durations_must_be_positive_and_finite(bad):
    for name in ("timeout_s", "period_s", "hold_s"):
        with pytest.raises(ValueError, match=name):
            WatchdogCore(0.0, **{name: bad})
    with pytest.raises(ValueError, match="two periods"):
        WatchdogCore(0.0, timeout_s=0.15, period_s=0.1)


# -- over zenoh -------------------------------------------------------------------------------
def test_over_zenoh_it_ignores_watchdog_zeros_and_an_unattached_command_and_counters_nan():
    port = free_port()
    base = open_session(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    dog_s = open_session(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
    key = topic_key(0, "/cmd_vel", CMD_TOPIC.msgtype)
    got: list[tuple[float, float]] = []
    codec = RosCodec()
    sub = base.declare_subscriber(
        key, lambda s: got.append(codec.decode(CMD_TOPIC.msgtype, s.payload.to_bytes(), 0.0))
    )
    pub = base.declare_publisher(key)
    events = []
    dog = CmdWatchdog(dog_s, timeout_s=0.6, hold_s=0.5, on_event=events.append)
    other = CmdWatchdog(base, timeout_s=5.0, hold_s=0.5)  # a second watchdog, not stepped here
    try:
        time.sleep(0.3)  # the sessions meet (within the timeout, which counts from the start)
        gid = bytes(GID_LEN)
        for seq in range(1, 9):  # a publisher at 10 Hz for 0.8 s
            pub.put(
                codec.twist(Twist(0.2, 0.0, time.time()), CMD_TOPIC.msgtype),
                attachment=attachment(seq, time.time_ns(), gid),
            )
            dog.step()
            time.sleep(0.1)
        assert dog.counters.zeros == 0
        assert wait_for(lambda: dog.counters.commands == 8, 2.0)
        other._send_zero()  # another watchdog's zero is not a command either
        # A NaN command and one without an attachment do not count: zeros follow.
        pub.put(
            codec.twist(Twist(math.nan, 0.0, time.time()), CMD_TOPIC.msgtype),
            attachment=attachment(9, time.time_ns(), gid),
        )
        pub.put(codec.twist(Twist(0.2, 0.0, time.time()), CMD_TOPIC.msgtype))
        t_end = time.monotonic() + 1.8
        while time.monotonic() < t_end:
            dog.step()
            time.sleep(0.05)
        assert wait_for(lambda: dog.counters.malformed == 1 and dog.counters.bad_commands == 1, 2)
        assert dog.counters.commands == 8  # watchdogs' zeros are not commands
        assert dog.counters.stops == 1 and 3 <= dog.counters.zeros <= 7  # 0.5 s of 10 Hz zeros
        zeros = [(c.v, c.w) for c in got if c.v == 0.0]
        assert len(zeros) == dog.counters.zeros + 1 and set(zeros) == {(0.0, 0.0)}
        assert [e.kind for e in events] == ["silence", "held"]
    finally:
        dog.close()
        other.close()
        sub.undeclare()
        pub.undeclare()
        dog_s.close()
        base.close()


_DRIVER = textwrap.dedent(
    """
    import sys, time
    from ugv_stack.bridge.rmw_zenoh import RmwZenohBridge
    from ugv_stack.bridge.zenoh_session import make_config, open_session
    from ugv_stack.messages import Twist
    s = open_session(make_config(mode="client", connect=[sys.argv[1]], listen=[]))
    bridge = RmwZenohBridge(s)
    print("driving", flush=True)
    while True:  # forward at 0.15 m/s, every 0.1 s, until killed
        bridge.send(Twist(0.15, 0.0, time.time()))
        time.sleep(0.1)
    """
)


def test_a_killed_command_source_leaves_the_robot_driving_unless_the_watchdog_runs():
    """``sim ros-robot``'s base keeps its last /cmd_vel, as a real one does. A process drives
    it forward and is killed with SIGKILL (no stop follows): without the watchdog the robot
    drives on; with ``ugv-stack watchdog`` running it stops within the timeout."""
    from sim.ros_robot import SimRosRobot
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.messages import Pose2D

    fm = load_field(DEMO_FIELD)
    cli = [sys.executable, "-m", "ugv_stack.cli"]
    results, dog_out = {}, ""
    for with_dog in (False, True):
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        session = open_session(make_config(listen=[endpoint]))
        # Between the fence and the first row, facing east, nothing ahead for metres.
        robot = SimRosRobot(session, fm, start=Pose2D(1.0, 1.0, 0.0)).start()
        driver = dog = None
        try:
            if with_dog:
                dog = subprocess.Popen(
                    [*cli, "watchdog", "--ros-connect", endpoint, "--timeout", "0.5"],
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                )  # fmt: skip
                assert json.loads(dog.stdout.readline())["event"] == "ready"
                dog_lines = lines_of(dog.stdout)
            driver = subprocess.Popen(
                [sys.executable, "-c", _DRIVER, endpoint],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            )  # fmt: skip
            assert driver.stdout.readline().strip() == "driving"
            assert wait_for(lambda r=robot: r.commands >= 10, 10.0), driver.stderr.read()
            driver.send_signal(signal.SIGKILL)
            driver.wait(timeout=10)
            t_kill = time.monotonic()
            x_kill = robot.truth()["pose"].x
            time.sleep(3.0)  # the timeout, then the 2 s hold
            if with_dog:  # its "held" line before SIGINT, however slow the machine
                assert wait_for(lambda d=dog_lines: any('"held"' in x for x in d), 10.0), dog_lines
            results[with_dog] = (robot.last_command, robot.truth()["pose"].x - x_kill)
            assert robot.error is None and robot.truth()["contacts"] == []
            assert time.monotonic() - t_kill < 4.0
        finally:
            interrupt(driver, dog)
            if dog is not None:
                assert wait_for(lambda d=dog_lines: d and '"stopped"' in d[-1], 10.0)
                dog_out = "".join(dog_lines)
            robot.stop()
            session.close()
    (last_off, moved_off), (last_on, moved_on) = results[False], results[True]
    assert last_off == (0.15, 0.0) and moved_off > 0.25  # drove on, about 2 s x 0.15 m/s
    assert last_on == (0.0, 0.0) and moved_on < 0.15  # stopped: 0.5 s timeout + braking
    lines = [json.loads(line) for line in dog_out.strip().splitlines()]
    # On a loaded machine the driver may start more than 0.5 s after the watchdog: a start-up
    # silence (zeros before any command, perhaps held, then "resumed") comes before the kill's.
    assert [e["event"] for e in lines[-3:]] == ["silence", "held", "stopped"], dog_out
    early = [e["event"] for e in lines[:-3]]
    assert early in ([], ["silence", "resumed"], ["silence", "held", "resumed"]), dog_out
    kill = lines[-3]
    assert kill["last_command"] == [0.15, 0.0] and kill["silent_s"] < 1.0, dog_out
    assert lines[-1]["zeros"] >= 15  # 2 s of zeros at 10 Hz
    print(  # the figures docs/ros.md quotes (pytest -s shows them)
        f"\nafter the kill: {moved_off:.3f} m driven on without the watchdog, {moved_on:.3f} m "
        f"with it; silence acted on {kill['silent_s']:.3f} s after the last command"
    )


def test_a_closed_stdout_does_not_stop_the_zeros():
    """``ugv-stack watchdog | head -1``: the reader goes away; the watchdog goes on."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    base = open_session(make_config(listen=[endpoint]))
    key = topic_key(0, "/cmd_vel", CMD_TOPIC.msgtype)
    got = []
    sub = base.declare_subscriber(key, lambda s: got.append(s))
    dog = subprocess.Popen(
        [sys.executable, "-m", "ugv_stack.cli", "watchdog", "--ros-connect", endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert json.loads(dog.stdout.readline())["event"] == "ready"
        dog.stdout.close()  # the "silence" line will hit a closed pipe
        assert wait_for(lambda: len(got) >= 10, 5.0)  # no commands ever: zeros at 10 Hz
        assert dog.poll() is None  # still running
    finally:
        dog.send_signal(signal.SIGINT)
        _, err = dog.communicate(timeout=20)
        sub.undeclare()
        base.close()
    assert dog.returncode == 0, err


def test_the_ros_graph_says_whether_the_base_reads_the_commands_and_as_what():
    """``sim ros-robot`` announces itself as a TurtleBot3 does (turtlebot3_node subscribes to
    /cmd_vel); a publisher of the wrong type, or a topic nobody reads, is named."""
    from sim.ros_robot import SimRosRobot
    from ugv_stack.bridge.rmw_zenoh import CMD_TYPES, cmd_subscription_problem, graph_entities
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.messages import Pose2D

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    robot_s = open_session(make_config(listen=[endpoint]))
    me = open_session(make_config(connect=[endpoint]))
    stamped, plain = CMD_TYPES["stamped"], CMD_TYPES["plain"]
    try:
        problem = cmd_subscription_problem(me, 0, "/cmd_vel", stamped, timeout=0.5)
        assert problem.startswith("no subscriber of /cmd_vel in ROS domain 0")
        robot = SimRosRobot(robot_s, load_field(DEMO_FIELD), start=Pose2D(1.0, 1.0, 0.0),
                            cmd_type=plain)  # fmt: skip
        dog = CmdWatchdog(me, cmd_type=stamped)  # a watchdog's subscription is not a base
        try:
            time.sleep(0.3)
            subs = graph_entities(me, 0, "MS", "/cmd_vel")
            assert ("turtlebot3_node", "", "geometry_msgs::msg::dds_::Twist_") in subs
            assert {n for n, _, _ in graph_entities(me, 0, "MP", "/scan")} == {"ld08_driver"}
            problem = cmd_subscription_problem(me, 0, "/cmd_vel", stamped)
            assert "subscribed as geometry_msgs::msg::dds_::Twist_ by turtlebot3_node" in problem
            assert problem.endswith("use --cmd-type plain")
            assert cmd_subscription_problem(me, 0, "/cmd_vel", plain) == ""
            assert cmd_subscription_problem(me, 3, "/cmd_vel", plain).startswith("no subscriber")
        finally:
            dog.close()
            robot.stop()
    finally:
        me.close()
        robot_s.close()


def test_the_watchdog_warns_when_the_base_reads_another_command_type():
    from sim.ros_robot import SimRosRobot
    from ugv_stack.bridge.rmw_zenoh import CMD_TYPES
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.messages import Pose2D

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = open_session(make_config(listen=[endpoint]))
    robot = SimRosRobot(session, load_field(DEMO_FIELD), start=Pose2D(1.0, 1.0, 0.0),
                        cmd_type=CMD_TYPES["plain"])  # fmt: skip
    try:
        out = subprocess.run(
            [sys.executable, "-m", "ugv_stack.cli", "watchdog", "--ros-connect", endpoint,
             "--duration", "6"],
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
    finally:
        robot.stop()
        session.close()
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.strip().splitlines()]
    warning = [e for e in lines if e["event"] == "warning"]
    assert len(warning) == 1 and warning[0]["reason"].endswith("use --cmd-type plain"), lines
    assert "warning:" in out.stderr and "--cmd-type plain" in out.stderr
    assert lines[-1]["event"] == "stopped"


def test_the_reporter_never_holds_up_the_exit_when_nobody_reads(monkeypatch):
    """A reader that stays connected but stops reading: the lines pile up; close() returns."""
    import threading

    from ugv_stack.commands.watchdog import _Reporter

    release = threading.Event()

    class Stuck:
        def write(self, text):
            release.wait()  # a full pipe
            return len(text)

        def flush(self):
            pass

    monkeypatch.setattr(sys, "stdout", Stuck())
    rep = _Reporter()
    for k in range(1500):  # more than its queue holds: the rest are dropped, never waited for
        rep("silence", k=k)
    t0 = time.monotonic()
    rep.close(timeout=0.5)
    assert time.monotonic() - t0 < 2.0
    release.set()  # the writer drains into the stuck stdout and ends, before it is restored
    rep._t.join(5.0)
    assert not rep._t.is_alive()
