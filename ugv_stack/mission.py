"""Goal bookkeeping shared by the robot sessions (simulated robot, ROS 2 robot): one goal at a time.

A session subclasses :class:`GoalSession` and provides ``runtime`` (a
:class:`~ugv_stack.runtime.Runtime`), ``now`` (the runtime's time [s]), ``goal_clock()`` (the
time [s] goal durations are measured in) and ``_finish(outcome)`` (record the goal's result and
clear it with :meth:`_clear_goal`). Every change of the runtime's goal is also passed to
:meth:`GoalSession._note` (a recording hook; nothing by default) with the time it used.
"""

from __future__ import annotations

from dataclasses import asdict

from ugv_stack.messages import Goal, GoalStatus


def goal_outcome(statuses: list[GoalStatus]) -> str | None:
    """The outcome of the current goal in one tick's status changes: ``sprayed``,
    ``failed:<reason>``, or None while it goes on."""
    for st in statuses:
        if st.state == "sprayed":
            return "sprayed"
        if st.state == "failed":
            return f"failed:{st.reason}"
    return None


class GoalSession:
    """``goal``, :meth:`set_goal` and :meth:`cancel` over a runtime; see the module docstring.
    A subclass calls :meth:`_init_goals` in its ``__init__``."""

    _goal: Goal | None = None
    _goal_t0: float = 0.0
    _goal_path: float = 0.0

    def _init_goals(self) -> None:
        self._goal, self._goal_t0, self._goal_path = None, 0.0, 0.0
        self.goal_points: list[tuple[float, float, str]] = []  # goals started (x, y, crop_id)

    @property
    def goal(self) -> Goal | None:
        return self._goal

    def ready(self) -> bool:
        """Whether a goal may start now (a robot whose state is not known yet: not)."""
        return True

    def not_ready_reason(self) -> str:
        """Why :meth:`ready` is False ("" when it is True)."""
        return ""

    def set_goal(self, goal: Goal) -> list[GoalStatus]:
        """Start ``goal``; returns the runtime's status changes (``active`` or ``failed``)."""
        self._goal, self._goal_t0, self._goal_path = goal, self.goal_clock(), 0.0
        self.goal_points.append((goal.x, goal.y, goal.crop_id))
        now = self.now
        self._note({"event": "goal", "now": now, "goal": asdict(goal)})
        statuses = self.runtime.set_goal(goal, now)
        if statuses and statuses[-1].state == "failed":
            self._finish(f"failed:{statuses[-1].reason}")
        return statuses

    def cancel(self) -> list[GoalStatus]:
        """Cancel the current goal (none: nothing happens)."""
        if self._goal is None:
            return []
        now = self.now
        self._note({"event": "cancel", "now": now, "goal_id": self._goal.goal_id})
        st = self.runtime.cancel(self._goal.goal_id, now)
        self._finish("cancelled")
        return st

    def _clear_goal(self) -> None:
        self._goal = None
        now = self.now
        self._note({"event": "goal", "now": now, "goal": None})
        self.runtime.set_goal(None, now)

    def _note(self, event: dict) -> None:
        """A change of the runtime's goal, for a recording (nothing here)."""
