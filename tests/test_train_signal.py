"""Stopping a training run (SIGTERM, or Ctrl-C) leaves a usable checkpoint."""

import signal
import subprocess
import sys
import time

import torch


def test_sigterm_writes_a_checkpoint_and_exits_cleanly(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "ugv_stack.cli", "train", "--mode", "static", "--steps"]
    cmd += ["1000000", "--workers", "0", "--no-progress", "--out", str(out), "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / "config.json").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(2.0)  # some environment steps
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr[-2000:]
    ck = torch.load(out / "checkpoints" / "last.pt", weights_only=False)
    assert ck["algo"] == "td3" and ck["env_steps"] > 0
    assert '"checkpoint"' in stdout and "interrupted" in stderr
