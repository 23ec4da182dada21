"""How fast this machine is right now: a fixed reference workload timed next to a benchmark.

Timing figures on a shared virtual machine drift by several times between hours (the same
code and ticks gave 1.8 ms and 7.4 ms tick p99 three hours apart on one day here). A
benchmark that prints :func:`reference_ms` before and after its own work lets a reader tell a
slower program from a slower machine: divide two figures by their reference times to compare
them.
"""

from __future__ import annotations

import time

import numpy as np

_LOOP_N = 200_000  # pure-Python integer additions per reference run
_NUMPY_N = 2_000  # 5x5 matrix products per reference run (the EKF's size)


def _python_loop() -> float:
    t = time.perf_counter()
    s = 0
    for i in range(_LOOP_N):
        s += i
    return time.perf_counter() - t


def _numpy_small() -> float:
    a = np.eye(5) * 0.5
    b = np.ones((5, 5))
    t = time.perf_counter()
    for _ in range(_NUMPY_N):
        b = a @ b
    return time.perf_counter() - t


def reference_ms(repeats: int = 5) -> dict[str, float]:
    """Median wall time [ms] of the two reference workloads over ``repeats`` runs each:
    ``python_loop_ms`` (200,000 integer additions) and ``numpy_5x5_ms`` (2,000 5x5 products)."""
    loop = sorted(_python_loop() for _ in range(repeats))[repeats // 2]
    small = sorted(_numpy_small() for _ in range(repeats))[repeats // 2]
    return {"python_loop_ms": round(loop * 1e3, 2), "numpy_5x5_ms": round(small * 1e3, 2)}


def reference_line(ref: dict) -> str:
    """One line for a benchmark's table: ``ref`` = {"before": reference_ms(), "after": ...}."""
    b, f = ref["before"], ref["after"]
    return (
        f"  machine reference (commands/machine.py): python loop {b['python_loop_ms']} -> "
        f"{f['python_loop_ms']} ms, numpy 5x5 {b['numpy_5x5_ms']} -> {f['numpy_5x5_ms']} ms"
    )
