"""Run ``ugv-stack link serve`` as a child process on loopback (benchmarks, tests, demo).

:class:`OnboardProcess` starts it on ``tcp/127.0.0.1:<free port>``, waits for its ``ready``
line, and stops it with SIGTERM (clean) or SIGKILL (crash); it always reaps the child.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from ugv_stack.errors import UserError


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class OnboardProcess:
    """A ``link serve`` child; ``endpoint`` is where it listens."""

    def __init__(
        self,
        *,
        robot: str,
        db: str | Path,
        key: str | Path,
        field: str | Path | None = None,
        port: int | None = None,
        extra_args: tuple[str, ...] = (),
        log_path: str | Path | None = None,
    ) -> None:
        self.robot = robot
        self.db = Path(db)
        self.key = Path(key)
        self.field = field
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.extra_args = tuple(extra_args)
        self.log_path = Path(log_path) if log_path else self.db.with_suffix(".log")
        self.proc: subprocess.Popen | None = None
        self.lines: queue.Queue[str] = queue.Queue()
        self.ready: dict | None = None

    def argv(self) -> list[str]:
        a = [sys.executable, "-m", "ugv_stack.cli", "link", "serve", "--robot", self.robot]
        a += ["--db", str(self.db), "--key", str(self.key), "--listen", self.endpoint]
        if self.field is not None:
            a += ["--field", str(self.field)]
        return a + list(self.extra_args)

    def start(self, timeout_s: float = 15.0) -> OnboardProcess:
        log = open(self.log_path, "ab")  # noqa: SIM115 (kept open by the child)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            self.argv(), stdout=subprocess.PIPE, stderr=log, text=True, env=env
        )
        log.close()
        threading.Thread(target=self._pump, daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if msg.get("event") == "ready":
                self.ready = msg
                return self
        self.kill()
        err = self.log_path.read_text(errors="replace")[-500:] if self.log_path.exists() else ""
        raise UserError(f"link serve did not become ready on {self.endpoint}: {err.strip()}")

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.strip())

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM and wait (SIGKILL after ``timeout_s``); the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL (a crash or power cut, as far as the process knows) and reap."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)

    def output(self) -> list[str]:
        """Stdout lines received after ``ready``."""
        out = []
        while True:
            try:
                out.append(self.lines.get_nowait())
            except queue.Empty:
                return out

    def __enter__(self) -> OnboardProcess:
        return self.start() if self.proc is None else self

    def __exit__(self, *exc) -> None:
        self.stop()
