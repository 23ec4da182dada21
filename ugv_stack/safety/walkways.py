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
        self._legs = []  # per path: (start points (n,2), unit dirs (n,2), lengths (n,), cum (n+1,))
        for p in paths:
            poly = p.polyline()
            seg = np.diff(poly, axis=0)
            lens = np.hypot(seg[:, 0], seg[:, 1])
            keep = lens > 1e-9
            if not keep.any():
                continue
            a, seg, lens = poly[:-1][keep], seg[keep], lens[keep]
            self._legs.append(
                (a, seg / lens[:, None], lens, np.concatenate([[0.0], np.cumsum(lens)]))
            )

    def __len__(self) -> int:
        return len(self._legs)

    def distance(self, pts: np.ndarray) -> np.ndarray:
        """Distance [m] from each of ``pts`` (n, 2) to the nearest walkway line (inf: none)."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        best = np.full(len(pts), np.inf)
        for a, d, lens, _cum in self._legs:
            rel = pts[:, None, :] - a[None, :, :]  # (n, legs, 2)
            s = np.clip(np.einsum("nlk,lk->nl", rel, d), 0.0, lens[None, :])
            off = rel - s[..., None] * d[None, :, :]
            best = np.minimum(best, np.hypot(off[..., 0], off[..., 1]).min(axis=1))
        return best

    def follow(self, p: np.ndarray, v: np.ndarray, dt: np.ndarray) -> np.ndarray | None:
        """Positions (K, 2) [m] after ``dt`` (K,) [s] of a person at ``p`` [m] moving at ``v``
        [m/s] who walks the nearest matching walkway; None when none matches."""
        speed = float(np.hypot(v[0], v[1]))
        if speed < self.min_speed or not self._legs:
            return None
        u = np.asarray(v, dtype=np.float64) / speed
        best = None
        for k, (a, d, lens, _cum) in enumerate(self._legs):
            rel = p - a
            s = np.clip(np.einsum("ij,ij->i", rel, d), 0.0, lens)
            foot = a + s[:, None] * d
            dist = np.hypot(foot[:, 0] - p[0], foot[:, 1] - p[1])
            ok = (dist <= self.snap_m) & (d @ u >= self.min_cos)
            if not ok.any():
                continue
            j = int(np.argmin(np.where(ok, dist, np.inf)))
            if best is None or dist[j] < best[0]:
                best = (float(dist[j]), k, j, float(s[j]))
        if best is None:
            return None
        _, k, j, s0 = best
        a, d, lens, cum = self._legs[k]
        total = cum[-1]
        s = (cum[j] + s0 + speed * np.asarray(dt, dtype=np.float64)) % total
        i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(lens) - 1)
        return a[i] + (s - cum[i])[:, None] * d[i]
