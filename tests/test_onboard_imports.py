"""The robot installs only what it runs: onboard modules must not import torch or pybullet."""

import subprocess
import sys

ONBOARD = [
    "ugv_stack.cli",
    "ugv_stack.messages",
    "ugv_stack.field",
    "ugv_stack.planning",
    "ugv_stack.perception.scan",
    "ugv_stack.perception.ekf",
    "ugv_stack.perception.tracker",
    "ugv_stack.policy.observation",
    "ugv_stack.policy.onnx_runner",
    "ugv_stack.policy.card",
    "ugv_stack.policy.heuristic",
    "ugv_stack.safety.supervisor",
    "ugv_stack.runtime",
    "ugv_stack.goals.queue",
    "ugv_stack.goals.intake",
    "ugv_stack.goals.signing",
    "ugv_stack.bridge.ground_link",
    "ugv_stack.bridge.rosbag",
    "ugv_stack.bridge.rmw_zenoh",
    "ugv_stack.bridge.ros_robot",
    "ugv_stack.bridge.replay",
    "ugv_stack.bridge.cmd_watchdog",
    "ugv_stack.commands.replay",
    "ugv_stack.commands.onboard",
    "ugv_stack.commands.onboard_link",
    "ugv_stack.commands.ground",
    "ugv_stack.commands.watchdog",
]


def test_onboard_modules_do_not_import_torch_or_pybullet():
    code = (
        "import importlib, importlib.util, sys\n"
        f"mods = {ONBOARD!r}\n"
        "for m in mods: importlib.import_module(m)\n"
        "bad = [m for m in ('torch', 'pybullet', 'gymnasium', 'sim') if m in sys.modules]\n"
        "print(sum(m in sys.modules for m in mods), bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert int(out.stdout.split()[0]) == len(ONBOARD)  # every onboard module did import
