"""Compiled kernels for the onboard loop's per-scan inner loops (numba).

numpy costs a few microseconds per call on arrays of a few hundred elements, and the loop's
per-scan and per-command geometry was hundreds of such calls per tick (the map match alone
about 0.3 ms a scan on the 2-core development machine). Written as one loop each and compiled
by numba, a kernel takes a few to a few tens of microseconds; the tick's p50 fell by a third
(BENCHMARKS.md). Each kernel is tested against the numpy form it replaced.

:func:`kernel` compiles in IEEE arithmetic (no ``fastmath``), releases the GIL and caches the
machine code on disk (next to the module, or numba's user-wide cache where that is
not writable), so a process compiles a kernel once per installation and later ones load it in
well under a second. Callers warm their kernels up in their constructors, so no compilation
happens inside the control loop.
"""

from __future__ import annotations

from numba import njit


def kernel(fn):
    """``numba.njit`` with the project's settings (cached, no fastmath, GIL released)."""
    return njit(cache=True, nogil=True, fastmath=False)(fn)
