"""The ``ugv-stack`` command line.

Each subcommand lives in its own module exposing ``register(subparsers)``; modules import their
heavy dependencies (pybullet, torch) inside the handler so ``--help`` and the onboard commands
stay light. A :class:`~ugv_stack.errors.UserError` prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ugv_stack import __version__
from ugv_stack.commands.argtypes import OneLineParser
from ugv_stack.errors import UserError

# Top-level commands: name -> module with register(subparsers).
COMMANDS = {
    "demo": "ugv_stack.commands.demo",
    "sim": "ugv_stack.commands.sim",
    "train": "ugv_stack.commands.train",
    "distill": "ugv_stack.commands.distill",
    "export": "ugv_stack.commands.export",
    "eval": "ugv_stack.commands.evaluate",
    "run": "ugv_stack.commands.onboard",
    "ground": "ugv_stack.commands.ground",
    "link": "ugv_stack.commands.onboard_link",
    "field": "ugv_stack.commands.field",
    "replay": "ugv_stack.commands.replay",
    "watchdog": "ugv_stack.commands.watchdog",
    "paper": "ugv_stack.commands.paper",
}
# ``ugv-stack bench NAME``: name -> module with register(subparsers).
BENCHES = {
    "sim": "ugv_stack.commands.bench_sim",
    "runtime": "ugv_stack.commands.bench_runtime",
    "link": "ugv_stack.commands.bench_link",
    "sil": "ugv_stack.commands.bench_sil",
    "sb3": "ugv_stack.commands.bench_sb3",
    "tracker": "ugv_stack.commands.bench_tracker",
}


def _load(modname: str):
    try:
        return importlib.import_module(modname)
    except ModuleNotFoundError as e:
        if e.name and e.name.startswith("ugv_stack.commands"):
            return None  # command not built yet
        raise


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="ugv-stack",
        description="Sim-to-real stack for an agricultural TurtleBot3: simulate, train, export, run.",
    )
    p.add_argument("--version", action="version", version=f"ugv-stack {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS.values():
        m = _load(mod)
        if m is not None:
            m.register(sub)
    bench = sub.add_parser("bench", help="benchmarks (figures for BENCHMARKS.md)")
    bsub = bench.add_subparsers(dest="bench", metavar="BENCH")
    for mod in BENCHES.values():
        m = _load(mod)
        if m is not None:
            m.register(bsub)
    bench.set_defaults(func=lambda a: bench.print_help() or 2)
    return p


# Packages of the optional extras (pyproject.toml), by import name; anything else is the core's.
EXTRA_OF = {
    "pybullet": "sim",
    "gymnasium": "sim",
    "matplotlib": "sim",
    "torch": "train",
    "onnx": "train",
    "tqdm": "train",
    "stable_baselines3": "sb3",
}


def missing_package_line(e: ModuleNotFoundError) -> str:
    """What to install for a package that an installation lacks (one line)."""
    top = (e.name or "").split(".")[0] or "?"
    extra = EXTRA_OF.get(top)
    where = (
        f"the '{extra}' extra: pip install 'ugv-stack[{extra}]'"
        if extra
        else "the core: pip install ugv-stack (or make install)"
    )
    return f"this command needs the Python package {top!r}, which is not installed; it is part of {where}"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        rc = func(args)
    except UserError as e:
        print(f"ugv-stack: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ugv-stack: interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as e:  # an installation without a package this command needs
        if (e.name or "").split(".")[0] in ("ugv_stack", "sim"):
            raise  # our own modules: a bug, not an installation problem
        print(f"ugv-stack: error: {missing_package_line(e)}", file=sys.stderr)
        return 1
    except OSError as e:  # a path the user named cannot be read or written (no traceback)
        where = f": {e.filename}" if e.filename else ""
        print(f"ugv-stack: error: {e.strerror or e}{where}", file=sys.stderr)
        return 1
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
