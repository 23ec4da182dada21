"""Exceptions with messages meant for people.

A :class:`UserError` is a mistake in input (a file, a flag, a message); the CLI prints its
message on one line and exits with status 2, without a traceback.
"""


class UserError(ValueError):
    """Bad user input: the message names the problem in one line."""


class FieldMapError(UserError):
    """A field map file is malformed; the message names the key and the problem."""


class ModelError(UserError):
    """An ONNX model or its card is missing, corrupt or does not match the runtime."""


class TaskError(UserError):
    """No task can be placed on a field map (no plants to spray, or none reachable)."""
