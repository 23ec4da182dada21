"""A dry-run worker for the goal queue when no robot runs: drives a point in straight lines.

It exercises the link end to end without the runtime: takes ``next_goal``, moves a point
toward it at ``speed`` [m/s] (no planning, no obstacles), marks it ``reached`` on arrival and
``sprayed`` after ``spray_s`` [s], and reports telemetry. ``step(now)`` is the whole core.
"""

from __future__ import annotations

import math

from ugv_stack.goals.queue import GoalQueue
from ugv_stack.messages import Pose2D


class DryRunWorker:
    def __init__(
        self,
        queue: GoalQueue,
        start: tuple[float, float] = (0.5, 0.5),
        speed: float = 0.5,
        spray_s: float = 1.0,
        tolerance: float = 0.05,
    ) -> None:
        self.queue = queue
        self.pose = Pose2D(float(start[0]), float(start[1]), 0.0)
        self.speed = speed
        self.spray_s = spray_s
        self.tolerance = tolerance
        self._last: float | None = None
        self._reached_at: dict[str, float] = {}
        self.moving = 0.0

    def step(self, now: float) -> None:
        """Advance to time ``now`` [s]."""
        dt = 0.0 if self._last is None else max(0.0, now - self._last)
        self._last = now
        self.moving = 0.0
        goal = self.queue.next_goal(now)
        if goal is None:
            return
        rec = self.queue.get(goal.goal_id)
        if rec is not None and rec.state == "reached":
            if now - self._reached_at.setdefault(goal.goal_id, now) >= self.spray_s:
                self.queue.set_state(goal.goal_id, "sprayed", "dry run", now)
            return
        dx, dy = goal.x - self.pose.x, goal.y - self.pose.y
        dist = math.hypot(dx, dy)
        step = min(dist, self.speed * dt)
        if dist > 1e-9:
            yaw = math.atan2(dy, dx)
            self.pose = Pose2D(self.pose.x + step * dx / dist, self.pose.y + step * dy / dist, yaw)
            self.moving = self.speed if step < dist else 0.0
        if dist - step <= self.tolerance:
            self.queue.set_state(goal.goal_id, "reached", "dry run", now)
            self._reached_at[goal.goal_id] = now

    def telemetry(self) -> dict:
        """Telemetry source for :class:`~ugv_stack.bridge.ground_link.OnboardLink`."""
        return {
            "pose": {"x": self.pose.x, "y": self.pose.y, "yaw": self.pose.yaw},
            "speed": self.moving,
            "safety": "dry_run",
        }
