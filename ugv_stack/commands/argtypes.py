"""argparse ``type=`` checks for numbers: a bad value is argparse's one-line error naming the
flag (``argument --seed: must be an integer >= 0, got '-5'``), before any work starts."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

SEED_MAX = 2**32 - 1  # the largest seed numpy's legacy seeding and every torch seeding accept


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def finite(text: str) -> float:
    """Any finite number (no NaN, no inf)."""
    v = _float(text)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


def _require(v, ok: bool, rule: str, text: str):
    if not ok:
        raise argparse.ArgumentTypeError(f"must be {rule}, got {text!r}")
    return v


def positive(text: str) -> float:
    """A finite number > 0 (durations, rates, speeds, lengths)."""
    v = finite(text)
    return _require(v, v > 0, "> 0", text)


def nonneg(text: str) -> float:
    """A finite number >= 0."""
    v = finite(text)
    return _require(v, v >= 0, ">= 0", text)


def share(text: str) -> float:
    """A share (probability) from 0 to 1."""
    v = finite(text)
    return _require(v, 0.0 <= v <= 1.0, "a share from 0 to 1", text)


def nonneg_int(text: str) -> int:
    """An integer >= 0 (seeds, worker counts where 0 means inline)."""
    v = _int(text)
    return _require(v, v >= 0, "an integer >= 0", text)


def positive_int(text: str) -> int:
    """An integer >= 1 (counts)."""
    v = _int(text)
    return _require(v, v >= 1, "an integer >= 1", text)


def _between(parse: Callable[[str], float], lo, hi, what: str, name: str) -> Callable:
    """The type ``what`` from ``lo`` to ``hi`` (both included), read by ``parse``."""

    def check(text: str):
        v = parse(text)
        return _require(v, lo <= v <= hi, f"{what} from {lo} to {hi}", text)

    check.__name__ = name
    return check


def int_between(lo: int, hi: int) -> Callable[[str], int]:
    """The type ``an integer lo..hi`` (both included)."""
    return _between(_int, lo, hi, "an integer", f"int_{lo}_{hi}")


def float_between(lo: float, hi: float) -> Callable[[str], float]:
    """The type ``a number lo..hi`` (both included; finite)."""
    return _between(finite, lo, hi, "a number", f"float_{lo:g}_{hi:g}")


def seed(text: str) -> int:
    """A random seed: an integer from 0 to SEED_MAX (2**32 - 1)."""
    return int_between(0, SEED_MAX)(text)


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error (the usage block is what ``--help`` is for)."""

    def error(self, message: str):  # noqa: D401 - argparse's signature
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def add_scan_range_arg(p: argparse.ArgumentParser) -> None:
    """``--scan-range-m M``: how far the runtime uses the LiDAR (``RuntimeConfig.
    scan_max_range_m``; default 3.5 m, an LDS-01's range)."""
    p.add_argument(
        "--scan-range-m",
        type=float_between(0.5, 30),
        default=None,
        metavar="M",
        help="how far the runtime uses the LiDAR's returns [m] (default 3.5, an LDS-01's "
        "range; 8 for an LDS-02); a model that sees people farther needs at least its range",
    )


def hidden_sizes(text: str) -> tuple[int, ...]:
    """Comma-separated layer widths, each 1..4096: ``256,256``."""
    try:
        sizes = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers like 256,256, got {text!r}"
        ) from None
    return _require(
        sizes, bool(sizes) and all(1 <= n <= 4096 for n in sizes), "widths 1..4096", text
    )
