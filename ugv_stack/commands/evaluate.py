"""``ugv-stack eval --model model.onnx``: success and safety rates in the simulator."""

from __future__ import annotations

import argparse
import json

from ugv_stack.commands.argtypes import nonneg_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate an ONNX policy in the simulator",
        description="Deterministic evaluation (no exploration noise) on seeds disjoint from training.",
    )
    p.add_argument("--model", default=None, help="ONNX model (default: the shipped td3_farm.onnx)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--field", metavar="FILE", help="evaluate on one field map")
    src.add_argument(
        "--generated", action="store_true", help="generated fields (eval pool, default)"
    )
    p.add_argument("--mode", choices=["static", "dynamic"], default="dynamic")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument(
        "--shield",
        action="store_true",
        help="run the policy behind the onboard safety supervisor (default: the raw policy)",
    )
    p.add_argument(
        "--people-estimates",
        choices=["model", "tracker"],
        default="model",
        help="where the observation's people estimates come from: 'model' (the true walkers "
        "with tracker-like noise, the benchmark's) or 'tracker' (the onboard people tracker on "
        "the simulated scans, as on the robot)",
    )
    g = p.add_argument_group(
        "conflict gate",
        "an analysis tool: stop the policy when driving on is predicted to run into someone "
        "(sim/gate.py), to measure how far that reactive rule takes it",
    )
    g.add_argument("--gate-m", type=float, metavar="M", help="stop below this clearance [m]")
    g.add_argument("--gate-range-m", type=float, metavar="M", help="people seen within [m] (3.5)")
    g.add_argument("--gate-horizon-s", type=float, metavar="S", help="prediction horizon [s] (4)")
    g.add_argument(
        "--gate-walkways", action="store_true", help="also predict people along the walkways"
    )
    g.add_argument("--gate-outside-only", action="store_true", help="never stop inside a walkway")
    g.add_argument(
        "--gate-motions",
        action="store_true",
        help="take the clearest of a set of motions instead of stopping (distill --motions' rule)",
    )
    g.add_argument(
        "--gate-check-command",
        action="store_true",
        help="with --gate-motions: also act where the policy's own command, held, is not clear",
    )
    g.add_argument(
        "--gate-latest-contact",
        action="store_true",
        help="with --gate-check-command: where every motion is predicted to touch someone, "
        "take the one that touches latest (motions rank by first contact, then clearance)",
    )
    g.add_argument(
        "--gate-cap-m",
        type=float,
        metavar="M",
        help="with --gate-motions: motions clearer than this [m] count as equally clear, the "
        "one ending nearest the sub-goal wins (0.5)",
    )
    g.add_argument(
        "--gate-growth",
        type=float,
        metavar="MPS",
        help="with --gate-check-command: a clearance margin growing this fast [m/s] with the "
        "prediction time, for the people estimates' velocity error (0)",
    )
    p.add_argument(
        "--write-card",
        action="store_true",
        help="record the results in the model card (evaluation section)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)


def _run(a: argparse.Namespace) -> int:
    from ugv_stack.policy.evaluate import EvalSpec, evaluate, format_table
    from ugv_stack.policy.onnx_runner import DEFAULT_MODEL

    spec = EvalSpec(
        model=a.model or str(DEFAULT_MODEL),
        mode=a.mode,
        field=a.field,
        episodes=a.episodes,
        seed=a.seed,
        workers=a.workers,
        env_kwargs=_env_kwargs(a),
    )
    res = evaluate(spec, progress=not (a.no_progress or a.json))
    if a.write_card:
        import shlex
        import sys

        from ugv_stack.policy.card import read_card, write_card

        card = read_card(spec.model)
        how = "shield" if a.shield else "gate" if a.gate_m is not None else "raw"
        key = f"{spec.mode}/{how}/{spec.field or 'generated'}"
        if a.people_estimates != "model":  # the noise model's rows keep their old keys
            key += f"/{a.people_estimates}"
        res["command"] = "ugv-stack " + " ".join(shlex.quote(x) for x in sys.argv[1:])
        card.setdefault("evaluation", {})[key] = res
        write_card(spec.model, card)
    print(json.dumps(res) if a.json else format_table(res))
    return 0


def _env_kwargs(a: argparse.Namespace) -> dict | None:
    """The environment switches of ``--people-estimates``, ``--shield`` and ``--gate-*``."""
    kw = _policy_env_kwargs(a)
    if a.people_estimates != "model":
        kw = {**(kw or {}), "people_estimates": a.people_estimates}
    return kw


def _policy_env_kwargs(a: argparse.Namespace) -> dict | None:
    """The environment switches of ``--shield`` and the ``--gate-*`` options."""
    from ugv_stack.errors import UserError

    opts = {
        "range_m": a.gate_range_m,
        "horizon_s": a.gate_horizon_s,
        "growth_mps": a.gate_growth,
        "cap_m": a.gate_cap_m,
    }
    if a.gate_m is None:
        flags = {
            "range_m": "range-m",
            "horizon_s": "horizon-s",
            "growth_mps": "growth",
            "cap_m": "cap-m",
        }
        given = [f"--gate-{flags[k]}" for k, v in opts.items() if v is not None]
        given += [
            f
            for f, on in (
                ("--gate-walkways", a.gate_walkways),
                ("--gate-outside-only", a.gate_outside_only),
                ("--gate-motions", a.gate_motions),
                ("--gate-check-command", a.gate_check_command),
                ("--gate-latest-contact", a.gate_latest_contact),
            )
            if on
        ]
        if given:
            raise UserError(f"{', '.join(given)}: only with --gate-m (the gate's threshold)")
        return {"shield": True} if a.shield else None
    if a.shield:
        raise UserError("--gate-m: not with --shield (one thing in front of the policy at a time)")
    from sim.gate import GateConfig

    kw = {k: v for k, v in opts.items() if v is not None}
    try:
        gate = GateConfig(
            clear_m=a.gate_m,
            walkways=a.gate_walkways,
            outside_only=a.gate_outside_only,
            motions=a.gate_motions,
            check_command=a.gate_check_command,
            latest_contact=a.gate_latest_contact,
            **kw,
        )
    except ValueError as e:
        raise UserError(f"--gate: {e}") from None
    return {"gate": gate}
