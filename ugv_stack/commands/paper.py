"""``ugv-stack paper``: the paper's comparison experiments (grid world and 2-D plane).

``paper grid`` lives in :mod:`ugv_stack.commands.paper_grid`, ``paper plane`` in
:mod:`ugv_stack.commands.paper_plane`; each exposes ``register(subparsers)``.
"""

from __future__ import annotations

import argparse
import importlib

PARTS = ("ugv_stack.commands.paper_grid", "ugv_stack.commands.paper_plane")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "paper", help="the paper's comparison experiments: DQN family vs A*/Dijkstra, DDPG vs TD3"
    )
    psub = p.add_subparsers(dest="paper", metavar="EXPERIMENT")
    for name in PARTS:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:
                raise
            continue
        mod.register(psub)
    p.set_defaults(func=lambda a: p.print_help() or 2)
