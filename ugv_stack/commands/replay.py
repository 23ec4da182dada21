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
    p.add_argument(
        "--out", default=None, help="write OUT/replay.json and OUT/replay.png (needs matplotlib)"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_run)


def plot(res, path) -> None:
    """Recorded and replayed commands against time: v above, w below; ticks that differ
    marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rec = np.asarray(res.recorded, dtype=float).reshape(-1, 3)
    rep = np.asarray(res.replayed, dtype=float).reshape(-1, 3)
    t = rec[:, 0] - (rec[0, 0] if len(rec) else 0.0)
    diff = (np.abs(rec[:, 1] - rep[:, 1]) > 1e-9) | (np.abs(rec[:, 2] - rep[:, 2]) > 1e-9)
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, k, name in ((axes[0], 1, "v [m/s]"), (axes[1], 2, "w [rad/s]")):
        ax.plot(t, rec[:, k], lw=1.2, label="recorded")
        ax.plot(t, rep[:, k], lw=1.0, ls="--", label="replayed")
        if diff.any():
            ax.plot(t[diff], rep[diff, k], "r.", ms=3, label="differs")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[1].set_xlabel("time since the first tick [s]")
    axes[0].set_title(f"{res.ticks} ticks, {res.differing_ticks} commanded differently")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _run(a: argparse.Namespace) -> int:
    from pathlib import Path

    from ugv_stack.bridge.replay import replay_bag, summary
    from ugv_stack.errors import UserError
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

    if a.out:
        try:
            import matplotlib  # noqa: F401 - only checked here, used by plot()
        except ModuleNotFoundError:
            raise UserError(
                "--out: the picture needs matplotlib (pip install matplotlib)"
            ) from None
        Path(a.out).mkdir(parents=True, exist_ok=True)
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
    if a.out:
        d = Path(a.out)
        (d / "replay.json").write_text(json.dumps(out, indent=1) + "\n")
        plot(res, d / "replay.png")
        out["files"] = [str(d / "replay.json"), str(d / "replay.png")]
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
        if a.out:
            print("wrote " + " and ".join(out["files"]))
    return 1 if a.expect_identical and not out["identical"] else 0
