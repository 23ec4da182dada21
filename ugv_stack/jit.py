"""Compiled kernels for the onboard loop's per-scan inner loops (numba).

numpy costs a few microseconds per call on arrays of a few hundred elements, and the loop's
map match and static-obstacle mask were about 100 such calls each (0.4 ms and 0.2 ms per scan
on the 2-core development machine). Written as one loop each and compiled by numba they take
10-20 us. :func:`kernel` compiles in IEEE arithmetic (no ``fastmath``), releases the GIL and
caches the machine code on disk (next to the module, or numba's user-wide cache where that is
not writable), so a process compiles a kernel once per installation and later ones load it in
well under a second. Callers warm their kernels up in their constructors, so no compilation
happens inside the control loop.
"""

from __future__ import annotations

from numba import njit


def kernel(fn):
    """``numba.njit`` with the project's settings (cached, no fastmath, GIL released)."""
    return njit(cache=True, nogil=True, fastmath=False)(fn)
