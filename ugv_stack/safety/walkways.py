"""People's mapped walkways as a second prediction of where a tracked person will be.

A constant-velocity prediction is wrong where people turn: a worker walking the headland loop
turns at its corner, straight at a robot that the straight-line prediction said was safe. The
field map records where people walk (``FieldMap.people``: waypoints, closed loops or walked
there and back). A track that moves along one of those lines (within ``snap_m`` of a leg, speed
at least ``min_speed``, heading within ``acos(min_cos)`` of the leg's direction) is also predicted
to follow it, round its corners, at its current speed. The supervisor keeps the smaller gap of
the two predictions, so a walkway can only make it more careful.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ugv_stack.field import PersonPath
from ugv_stack.jit import kernel


class Walkways:
    """The walked polylines of ``paths``, with arc lengths, for :meth:`follow`."""

    def __init__(
        self,
        paths: Sequence[PersonPath],
        snap_m: float = 0.5,
        min_speed: float = 0.2,
        min_cos: float = 0.7,
    ) -> None:
        self.snap_m, self.min_speed, self.min_cos = snap_m, min_speed, min_cos
        a, d, lens, start, path, cums, still = [], [], [], [], [], [], []
        for p in paths:
            poly = p.polyline()
            seg = np.diff(poly, axis=0)
            n = np.hypot(seg[:, 0], seg[:, 1])
            keep = n > 1e-9
            if not keep.any():
                still.append(poly[0])  # someone standing at one spot: a walkway of one point
                continue
            seg, n = seg[keep], n[keep]
            cum = np.concatenate([[0.0], np.cumsum(n)])
            a.append(poly[:-1][keep])
            d.append(seg / n[:, None])
            lens.append(n)
            start.append(cum[:-1])
            path.append(np.full(len(n), len(cums)))
            cums.append(cum)
        # All legs of all walks, stacked: start points, unit directions, lengths, arc length at
        # the start of the leg along its walk, and which walk.
        self._a = np.vstack(a) if a else np.zeros((0, 2))
        self._d = np.vstack(d) if d else np.zeros((0, 2))
        self._len = np.concatenate(lens) if lens else np.zeros(0)
        self._s0 = np.concatenate(start) if start else np.zeros(0)
        self._path = np.concatenate(path).astype(np.intp) if path else np.zeros(0, np.intp)
        self._cums = cums
        self._still = np.array(still, dtype=np.float64).reshape(-1, 2)
        self._first = np.concatenate([[0], np.cumsum([len(c) - 1 for c in cums])]).astype(np.intp)
        # The walks' arc lengths end to end, for the compiled follow: walk k's are
        # _cum_flat[_cum_off[k]:_cum_off[k + 1]].
        self._cum_flat = np.concatenate(cums) if cums else np.zeros(0)
        self._cum_off = np.concatenate([[0], np.cumsum([len(c) for c in cums])]).astype(np.intp)
        if len(self._len):  # compile (or load) the kernel now, not in the control loop
            self.follow(self._a[0], self._d[0], np.zeros(2))

    def __len__(self) -> int:
        return len(self._cums)

    def distance(self, pts: np.ndarray) -> np.ndarray:
        """Distance [m] from each of ``pts`` (n, 2) to the nearest walkway line (inf: none)."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        best = np.full(len(pts), np.inf)
        if len(self._len):
            rel = pts[:, None, :] - self._a[None, :, :]  # (n, legs, 2)
            s = np.minimum(
                np.maximum(rel[..., 0] * self._d[:, 0] + rel[..., 1] * self._d[:, 1], 0.0),
                self._len,
            )
            ox = rel[..., 0] - s * self._d[:, 0]
            oy = rel[..., 1] - s * self._d[:, 1]
            best = np.sqrt(ox * ox + oy * oy).min(axis=1)
        if len(self._still):
            rel = pts[:, None, :] - self._still[None, :, :]
            best = np.minimum(best, np.hypot(rel[..., 0], rel[..., 1]).min(axis=1))
        return best

    def follow(self, p: np.ndarray, v: np.ndarray, dt: np.ndarray) -> np.ndarray | None:
        """Positions (K, 2) [m] after ``dt`` (K,) [s] of a person at ``p`` [m] moving at ``v``
        [m/s] who walks the nearest matching walkway; None when none matches."""
        if not len(self._len):
            return None
        ok, out = _follow_kernel(
            float(p[0]),
            float(p[1]),
            float(v[0]),
            float(v[1]),
            np.ascontiguousarray(dt, dtype=np.float64).reshape(-1),
            self._a,
            self._d,
            self._len,
            self._s0,
            self._path,
            self._cum_flat,
            self._cum_off,
            self._first,
            self.snap_m**2,
            self.min_speed,
            self.min_cos,
        )
        return out if ok else None


@kernel
def _follow_kernel(px, py, vx, vy, dt, a, d, lens, s0, path, cum_flat, cum_off, first, snap2,
                   min_speed, min_cos):  # fmt: skip
    """:meth:`Walkways.follow` in one pass over the legs: the nearest leg (first of equals)
    within ``sqrt(snap2)`` whose direction is within ``acos(min_cos)`` of the velocity, then
    the walk from there at the current speed, round its corners (closed walks wrap; walks there
    and back are stored out and back). Returns (matched, positions (K, 2))."""
    out = np.empty((dt.shape[0], 2))
    speed = math.hypot(vx, vy)
    if speed < min_speed:
        return False, out
    best, jb, sb = math.inf, -1, 0.0
    for j in range(lens.shape[0]):
        rx, ry = px - a[j, 0], py - a[j, 1]
        sj = min(max(rx * d[j, 0] + ry * d[j, 1], 0.0), lens[j])
        ox, oy = rx - sj * d[j, 0], ry - sj * d[j, 1]
        dd = ox * ox + oy * oy
        if dd <= snap2 and d[j, 0] * vx + d[j, 1] * vy >= min_cos * speed and dd < best:
            best, jb, sb = dd, j, sj
    if jb < 0:
        return False, out
    k = path[jb]
    c0, c1 = cum_off[k], cum_off[k + 1]  # this walk's arc lengths: cum_flat[c0:c1]
    total = cum_flat[c1 - 1]
    for i in range(dt.shape[0]):
        pos = (s0[jb] + sb + speed * dt[i]) % total
        lo, hi = c0, c1  # bisect right: the number of arc lengths <= pos
        while lo < hi:
            mid = (lo + hi) // 2
            if cum_flat[mid] <= pos:
                lo = mid + 1
            else:
                hi = mid
        leg = min(max(lo - c0 - 1, 0), c1 - c0 - 2) + first[k]
        out[i, 0] = a[leg, 0] + (pos - s0[leg]) * d[leg, 0]
        out[i, 1] = a[leg, 1] + (pos - s0[leg]) * d[leg, 1]
    return True, out
