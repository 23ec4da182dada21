"""Machine-readable reject reasons (protocol v1) and the exception that carries one."""

from __future__ import annotations

from ugv_stack.errors import UserError

# Envelope and transport.
NOT_JSON = "not_json"  # not UTF-8 JSON (or NaN/Infinity, or nested too deep)
TOO_LARGE = "too_large"  # payload over MAX_PAYLOAD_BYTES
UNKNOWN_SCHEMA = "unknown_schema"  # envelope "v" or goal "schema" not understood
UNSIGNED = "unsigned"  # no "sig"
BAD_SIGNATURE = "bad_signature"  # HMAC mismatch (forged, tampered or wrong key)
STALE = "stale"  # timestamp beyond the allowed clock skew
REPLAYED = "replayed"  # nonce already seen within the skew window
WRONG_ROBOT = "wrong_robot"  # signed for another robot
WRONG_KIND = "wrong_kind"  # e.g. a cancel envelope sent to the submit key
# Goal content.
MISSING_FIELD = "missing_field"
WRONG_TYPE = "wrong_type"
BAD_VALUE = "bad_value"  # right type, unusable value (not a UUID, NaN, out of range)
NO_DATUM = "no_datum"  # lat/lon given but the field map has no datum
OUTSIDE_FIELD = "outside_field"  # outside the fence or closer to it than the clearance
IN_CLEARANCE = "in_clearance"  # inside a plant's or stone's clearance
EXPIRED = "expired"  # expires_at already passed
CONFLICT = "conflict"  # same goal_id, different content
TOO_MANY = "too_many"  # more goals in one message than MAX_GOALS_PER_MESSAGE
# Cancel.
UNKNOWN_GOAL = "unknown_goal"
ALREADY_FINAL = "already_final"  # the goal already reached a terminal state
# The robot side failed (a bug, a full disk): the goal was NOT stored.
INTERNAL = "internal"

ALL_REASONS = (
    NOT_JSON,
    TOO_LARGE,
    UNKNOWN_SCHEMA,
    UNSIGNED,
    BAD_SIGNATURE,
    STALE,
    REPLAYED,
    WRONG_ROBOT,
    WRONG_KIND,
    MISSING_FIELD,
    WRONG_TYPE,
    BAD_VALUE,
    NO_DATUM,
    OUTSIDE_FIELD,
    IN_CLEARANCE,
    EXPIRED,
    CONFLICT,
    TOO_MANY,
    UNKNOWN_GOAL,
    ALREADY_FINAL,
    INTERNAL,
)


class Reject(UserError):
    """A message or goal refused with ``reason`` (one of :data:`ALL_REASONS`) and ``detail``."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail
