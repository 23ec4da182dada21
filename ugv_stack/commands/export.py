"""``ugv-stack export CHECKPOINT --out model.onnx``."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="export a checkpoint's policy to ONNX with its model card",
        description="Export the actor to ONNX (obs -> (v m/s, w rad/s)), write MODEL.card.json, "
        "and check torch/onnxruntime parity (max |diff| <= 1e-5 over 1,000 observations).",
    )
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True, help="path of the .onnx file")
    p.add_argument("--json", action="store_true", help="print the card as JSON")
    p.set_defaults(func=_run)


def _run(a: argparse.Namespace) -> int:
    from ugv_stack.policy.export import export

    card = export(a.checkpoint, a.out)
    if a.json:
        print(json.dumps(card))
    else:
        print(f"wrote {a.out} (parity max |diff| {card['parity_max_abs_diff']:.1e})")
    return 0
