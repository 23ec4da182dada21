"""Run ``ugv-stack`` in a subprocess and press Ctrl-C once it is working (shared by the paper
command tests)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

# SIGINT raises KeyboardInterrupt in the child even where the test runner ignores it (a
# background shell starts its jobs with SIGINT ignored, and children inherit that).
CHILD = (
    "import signal, sys\n"
    "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
    "from ugv_stack.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)


def interrupt_when(
    argv: list[str],
    ready: Callable[[str], bool],
    cwd: str | Path,
    whole_group: bool = True,
    start_limit_s: float = 120.0,
    stop_limit_s: float = 60.0,
) -> tuple[int | None, str, float]:
    """Start ``ugv-stack ARGV`` in its own session, wait until ``ready(stderr so far)`` is
    True, send SIGINT (to the whole process group, as a terminal's Ctrl-C, or to the main
    process only) and wait for the exit. Returns (exit code, stderr, seconds from the SIGINT to
    the exit); the exit code is None if it was still running ``stop_limit_s`` after the SIGINT
    (then it is killed)."""
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, *argv],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    chunks: list[bytes] = []

    def read() -> None:
        while True:
            b = p.stderr.read1(4096)
            if not b:
                return
            chunks.append(b)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()

    def err() -> str:
        return b"".join(chunks).decode(errors="replace")

    try:
        deadline = time.monotonic() + start_limit_s
        while not ready(err()):
            if p.poll() is not None:
                raise AssertionError(f"exited with {p.returncode} before it was ready:\n{err()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"not ready after {start_limit_s} s:\n{err()}")
            time.sleep(0.05)
        t0 = time.monotonic()
        if whole_group:
            os.killpg(p.pid, signal.SIGINT)
        else:
            os.kill(p.pid, signal.SIGINT)
        try:
            rc: int | None = p.wait(stop_limit_s)
        except subprocess.TimeoutExpired:
            rc = None
        elapsed = time.monotonic() - t0
    finally:  # the child, and any worker it left behind, in the group this test made
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()
    reader.join(timeout=5)
    return rc, err(), elapsed
