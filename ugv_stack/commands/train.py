"""``ugv-stack train``: TD3 or DDPG in the pybullet farm (needs the ``train`` extra)."""

from __future__ import annotations

import argparse

from ugv_stack.commands.argtypes import nonneg_int, positive, positive_int, share


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a TD3/DDPG navigation policy in the simulator",
        description="Train TD3 or DDPG in the pybullet farm. Writes OUT/metrics.csv, "
        "OUT/checkpoints/{algo}_{mode}_{episode}.pt, OUT/reward.png and OUT/outcomes.png.",
    )
    p.add_argument("--algo", choices=["td3", "ddpg"], default=None, help="default td3")
    p.add_argument("--mode", choices=["static", "dynamic"], default=None, help="default static")
    p.add_argument(
        "--preset", choices=["fast", "paper"], default="fast", help="hyperparameter preset"
    )
    p.add_argument(
        "--init", metavar="CHECKPOINT", help="start from these weights (transfer learning)"
    )
    p.add_argument("--resume", metavar="CHECKPOINT", help="continue this run")
    budget = p.add_argument_group("budget (at least one)")
    budget.add_argument("--episodes", type=int)
    budget.add_argument("--steps", type=int, help="environment steps")
    budget.add_argument("--minutes", type=positive, help="wall-clock minutes")
    p.add_argument("--seed", type=nonneg_int, default=0)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--field", metavar="FILE", help="train on one field map")
    src.add_argument("--generated", action="store_true", help="generated fields (default)")
    p.add_argument("--out", default="runs/train", help="output folder")
    p.add_argument("--checkpoint-every", type=positive_int, default=100, metavar="K")
    p.add_argument(
        "--reward",
        default=None,
        help="reward function by name (default: the preset's: progress for fast, paper for paper)",
    )
    p.add_argument("--max-path-m", type=positive, help="limit start-to-goal path length [m]")
    p.add_argument(
        "--walkway",
        action="store_true",
        help="walkway entries in the observation (layout version 3: inside a people's walkway, "
        "path length to the next walkway boundary); with --init, the new inputs start at zero",
    )
    p.add_argument(
        "--conflict",
        action="store_true",
        help="conflict entries in the observation (layout version 4: predicted clearance to the "
        "people when driving the path and when standing); with --init, the new inputs start at "
        "zero",
    )
    p.add_argument(
        "--conflict-range-m",
        type=positive,
        default=None,
        metavar="M",
        help="with --conflict: people are seen this far [m] (default 3.5, an LDS-01's range; up "
        "to 8, an LDS-02's; it also sets the people slots' range)",
    )
    p.add_argument(
        "--conflict-horizon-s",
        type=positive,
        default=None,
        metavar="S",
        help="with --conflict: prediction horizon of the conflict entries [s] (default 4)",
    )
    p.add_argument(
        "--conflict-walkways",
        action="store_true",
        help="with --conflict: also predict people along the map's walkways (layout version 5)",
    )
    p.add_argument(
        "--people",
        type=int,
        default=0,
        metavar="K",
        help="tracked-people slots in the observation (0: the paper's layout); with --init "
        "from a checkpoint without them, the new inputs start at zero weight",
    )
    p.add_argument(
        "--encounters",
        type=share,
        default=0.0,
        metavar="P",
        help="dynamic mode: in this share of episodes (0-1) people are placed so that one walks "
        "into the parked robot within 10 s, so the policy practises getting out of the way",
    )
    p.add_argument(
        "--encounter-route",
        action="store_true",
        help="with --encounters: the person walks into where the robot would be driving its "
        "route at 0.2 m/s (within 30 s), not into the parked robot",
    )
    p.add_argument(
        "--save-buffer", action="store_true", help="save the replay buffer with checkpoints"
    )
    p.add_argument(
        "--shield",
        action="store_true",
        help="train behind the onboard safety supervisor (as the robot runs)",
    )
    p.add_argument(
        "--workers", type=nonneg_int, default=1, help="simulator worker processes (0 = inline)"
    )
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a hyperparameter")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=_run)


def _run(a: argparse.Namespace) -> int:
    from ugv_stack.policy.train import main

    return main(a)
