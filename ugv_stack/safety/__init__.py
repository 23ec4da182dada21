"""Safety layer: a fail-closed supervisor between the policy and the wheels (not certified)."""

from ugv_stack.safety.supervisor import SafetyConfig, SafetyInputs, SafetySupervisor
from ugv_stack.safety.types import Action, ActionType, Decision, Event, Rule

__all__ = [
    "Action",
    "ActionType",
    "Decision",
    "Event",
    "Rule",
    "SafetyConfig",
    "SafetyInputs",
    "SafetySupervisor",
]
