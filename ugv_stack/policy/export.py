"""Export a checkpoint's actor to ONNX with action scaling inside the graph, and its card.

The graph: input ``obs`` (batch, layout.size) float32 -> output ``cmd`` (batch, 2) = (v [m/s],
w [rad/s]). A parity check (torch vs onnxruntime, max |diff| <= 1e-5 over 1,000 random
observations) runs at every export; the export fails if it does not hold.
"""

from __future__ import annotations

import datetime as dt
import warnings
from pathlib import Path

import numpy as np
import torch

from ugv_stack.errors import UserError
from ugv_stack.policy.card import write_card
from ugv_stack.policy.nets import Actor, ScaledActor, checkpoint_layer_norm
from ugv_stack.policy.observation import ObservationLayout
from ugv_stack.policy.onnx_runner import OnnxPolicy
from ugv_stack.policy.train import load_checkpoint

PARITY_TOL = 1e-5


def actor_from_checkpoint(ck: dict) -> tuple[ScaledActor, ObservationLayout]:
    layout = ObservationLayout(**ck.get("layout", {})) if ck.get("layout") else ObservationLayout()
    hidden = tuple(ck["config"]["hidden"])
    actor = Actor(ck["n_obs"], 2, hidden, checkpoint_layer_norm(ck))
    actor.load_state_dict(ck["agent"]["actor"])
    model = ScaledActor(actor, layout.v_max, layout.w_max).eval()
    return model, layout


def random_observations(layout: ObservationLayout, n: int, seed: int = 0) -> np.ndarray:
    """Observations spread over the whole valid box (sectors and distance in [0, 1], rest in [-1, 1])."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(n, layout.size)).astype(np.float32)
    x[:, : layout.n_sectors + 1] = np.abs(x[:, : layout.n_sectors + 1])
    return x


def parity(model: ScaledActor, onnx_path: Path, layout: ObservationLayout, n: int = 1000) -> float:
    obs = random_observations(layout, n)
    with torch.no_grad():
        ref = model(torch.from_numpy(obs)).numpy()
    got = OnnxPolicy(onnx_path, expected_layout=None).batch(obs)
    return float(np.abs(ref - got).max())


def export(checkpoint: str | Path, out: str | Path, evaluation: dict | None = None) -> dict:
    """Write ``out`` (ONNX) and its card; returns the card."""
    ck = load_checkpoint(checkpoint)
    try:
        model, layout = actor_from_checkpoint(ck)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:  # torn or foreign contents
        what = f"missing {e}" if isinstance(e, KeyError) else str(e).splitlines()[0][:120]
        raise UserError(f"{checkpoint}: not a complete ugv-stack checkpoint ({what})") from None
    out = Path(out)
    if out.suffix != ".onnx":
        raise UserError(f"--out: expected a .onnx path, got {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, layout.size)
    with (
        warnings.catch_warnings()
    ):  # the TorchScript exporter is deprecated but needs no onnxscript
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            model,
            (dummy,),
            str(out),
            input_names=["obs"],
            output_names=["cmd"],
            dynamic_axes={"obs": {0: "batch"}, "cmd": {0: "batch"}},
            opset_version=17,
            dynamo=False,
        )
    spec = ck.get("spec", {})
    card = {
        "name": out.stem,
        "algo": ck["algo"],
        "observation": layout.to_dict(),
        "action": {
            "output": "cmd = (v, w)",
            "v_range_mps": [0.0, layout.v_max],
            "w_range_radps": [-layout.w_max, layout.w_max],
        },
        "inputs": {"obs": ["batch", layout.size]},
        "training": {
            "command": spec.get("command", ""),
            "mode": ck.get("mode"),
            "seed": spec.get("seed"),
            "preset": spec.get("preset"),
            "init": spec.get("init"),
            "episodes": ck.get("episode"),
            "env_steps": ck.get("env_steps"),
            "wall_s": round(float(ck.get("wall_s", 0.0)), 1),
            "hyperparameters": ck.get("config"),
            "git_commit": ck.get("git_commit"),
            "trailing_100_success": ck.get("success_rate_100"),
            "lineage_wall_s": round(float(ck.get("lineage_wall_s", ck.get("wall_s", 0.0))), 1),
        },
        "checkpoint": Path(checkpoint).name,
        "exported_at": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "evaluation": evaluation or {},
    }
    write_card(out, card)
    err = parity(model, out, layout)
    card["parity_max_abs_diff"] = err
    write_card(out, card)
    if err > PARITY_TOL:
        raise UserError(
            f"export parity failed: max |torch - onnxruntime| = {err:.2e} > {PARITY_TOL}"
        )
    return card
