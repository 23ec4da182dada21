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
        vx, vy = float(v[0]), float(v[1])
        speed = math.hypot(vx, vy)
        if speed < self.min_speed or not len(self._len):
            return None
        rx, ry = float(p[0]) - self._a[:, 0], float(p[1]) - self._a[:, 1]
        s = np.minimum(np.maximum(rx * self._d[:, 0] + ry * self._d[:, 1], 0.0), self._len)
        ox, oy = rx - s * self._d[:, 0], ry - s * self._d[:, 1]
        dist = np.where(
            (ox * ox + oy * oy <= self.snap_m**2)
            & ((self._d[:, 0] * vx + self._d[:, 1] * vy) >= self.min_cos * speed),
            ox * ox + oy * oy,
            np.inf,
        )
        j = int(np.argmin(dist))
        if not math.isfinite(float(dist[j])):
            return None
        k = int(self._path[j])
        cum = self._cums[k]
        first = int(self._first[k])
        pos = (float(self._s0[j]) + float(s[j]) + speed * np.asarray(dt, dtype=np.float64)) % cum[
            -1
        ]
        i = (
            np.minimum(np.maximum(np.searchsorted(cum, pos, side="right") - 1, 0), len(cum) - 2)
            + first
        )
        return self._a[i] + (pos - self._s0[i])[:, None] * self._d[i]
