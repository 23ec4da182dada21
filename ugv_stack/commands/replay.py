"""``ugv-stack replay BAG``: a recorded ROS session (``run --ros --record``) through the runtime again.

Prints how many ticks the replayed runtime commanded differently from the recording (0 with the
same code, model and field: see :mod:`ugv_stack.bridge.replay`), the largest differences, and the
goals' outcomes; ``--model`` replays with another policy. Exits 1 when any tick differs and
``--expect-identical`` is given (for regression checks in CI).
"""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a recorded ROS session through the runtime, tick for tick",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("bag", help="rosbag2 folder written by `ugv-stack run --ros --record`")
    p.add_argument("--field", default=None, help="field map YAML (default: the demo field)")
    p.add_argument("--model", default=None, help="ONNX policy (default: the shipped one)")
    p.add_argument(
        "--cmd-topic", default=None, help="the command topic, when the bag holds several"
    )
    p.add_argument("--expect-identical", action="store_true", help="exit 1 if any tick differs")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_run)


def _run(a: argparse.Namespace) -> int:
    from ugv_stack.bridge.replay import replay_bag, summary
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

    field_path, model_path = a.field or DEMO_FIELD, a.model or DEFAULT_MODEL
    fm = load_field(field_path)
    res = replay_bag(
        a.bag,
        fm,
        OnnxPolicy(model_path),
        cmd_topic=a.cmd_topic,
        field_path=field_path,
        model_path=model_path,
    )
    out = summary(res)
    if a.json:
        print(json.dumps(out))
    else:
        print(
            f"{out['ticks']} ticks replayed: {out['differing_ticks']} commanded differently "
            f"(largest |dv| {out['max_dv_mps']:.3g} m/s, |dw| {out['max_dw_radps']:.3g} rad/s)"
            + (
                f"; {out['skipped_samples']} samples did not decode"
                if out["skipped_samples"]
                else ""
            )
        )
        for what in out["not_as_recorded"]:
            print(f"  note: the {what} is not the one the session recorded (different SHA-256)")
        for goal_id, state, reason in out["statuses"]:
            print(f"  {goal_id}: {state}{' (' + reason + ')' if reason else ''}")
    return 1 if a.expect_identical and not out["identical"] else 0
