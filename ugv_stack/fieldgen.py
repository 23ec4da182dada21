"""Seeded procedural fields: rows, spacing, orientation, alleys, stones and people paths.

``generate_field(seed)`` always returns the same field for the same seed and arguments. Fields
have headlands at both ends of the rows and, often, a cross alley cutting the rows; people walk
the headland loop and the alleys (never a crop lane: a robot that cannot reverse could not get
out of a 0.7 m lane ahead of a person who does not avoid it).
"""

from __future__ import annotations

import numpy as np

from ugv_stack.field import CropRow, FieldMap, PersonPath, Stone, field_from_dict


def generate_field(
    seed: int,
    *,
    size: tuple[float, float] | None = None,
    people: int | None = None,
    name: str | None = None,
) -> FieldMap:
    """A random but valid field for ``seed`` (sizes in metres, speeds in m/s)."""
    rng = np.random.default_rng(seed)
    w, h = (
        size if size is not None else (float(rng.uniform(8.0, 12.0)), float(rng.uniform(6.0, 10.0)))
    )
    w, h = round(w, 2), round(h, 2)
    along_x = bool(rng.random() < 0.5)
    # Work in (u, v): u along the rows, v across them; map back at the end.
    L, W = (w, h) if along_x else (h, w)
    headland = float(rng.uniform(1.4, 2.0))
    margin_v = float(rng.uniform(1.4, 1.8))
    spacing_row = float(rng.uniform(0.75, 1.05))
    plant_spacing = float(rng.uniform(0.25, 0.40))
    plant_radius = float(rng.uniform(0.06, 0.10))
    height = float(rng.uniform(0.3, 0.8))
    n_rows = int(np.floor((W - 2 * margin_v) / spacing_row)) + 1
    v0 = (W - (n_rows - 1) * spacing_row) / 2
    u_start, u_end = headland, L - headland
    alley = None
    if rng.random() < 0.7 and u_end - u_start > 4.0:
        c = float(rng.uniform(u_start + 1.5, u_end - 1.5))
        alley = (c - 0.55, c + 0.55)
    rows: list[CropRow] = []

    def xy(u: float, v: float) -> tuple[float, float]:
        return (round(u, 3), round(v, 3)) if along_x else (round(v, 3), round(u, 3))

    for i in range(n_rows):
        v = v0 + i * spacing_row
        gap = rng.random() < 0.15  # a missing stretch of plants
        spans = [(u_start, u_end)] if alley is None else [(u_start, alley[0]), (alley[1], u_end)]
        for a, b in spans:
            if gap and b - a > 2.5:
                g = float(rng.uniform(a + 0.8, b - 1.6))
                parts = [(a, g), (g + 0.8, b)]
            else:
                parts = [(a, b)]
            for pa, pb in parts:
                if pb - pa >= plant_spacing:
                    rows.append(CropRow(xy(pa, v), xy(pb, v), plant_spacing, plant_radius, height))
    # Stones in the headlands and margins, clear of the headland walking loop.
    stones: list[Stone] = []
    for _ in range(int(rng.integers(2, 7))):
        for _try in range(50):
            u = float(rng.uniform(0.3, L - 0.3))
            v = float(rng.uniform(0.3, W - 0.3))
            in_rows = (
                u_start - 0.35 < u < u_end + 0.35
                and v0 - 0.45 < v < v0 + (n_rows - 1) * spacing_row + 0.45
            )
            near_loop = (
                min(abs(u - 0.6), abs(u - (L - 0.6)), abs(v - 0.6), abs(v - (W - 0.6))) < 0.5
            )
            near_alley = alley is not None and abs(u - (alley[0] + alley[1]) / 2) < 0.5
            if not in_rows and not near_loop and not near_alley:
                stones.append(Stone(xy(u, v), round(float(rng.uniform(0.08, 0.2)), 3)))
                break
    n_people = int(rng.integers(1, 3)) if people is None else people
    paths: list[PersonPath] = []
    loop = [xy(0.6, 0.6), xy(L - 0.6, 0.6), xy(L - 0.6, W - 0.6), xy(0.6, W - 0.6)]
    for k in range(n_people):
        speed = round(float(rng.uniform(0.4, 1.2)), 2)
        if alley is not None and (k == 1 or rng.random() < 0.3):
            c = (alley[0] + alley[1]) / 2
            paths.append(PersonPath((xy(c, 0.6), xy(c, W - 0.6)), speed, loop=False))
        else:
            wps = loop if rng.random() < 0.5 else loop[::-1]
            shift = int(rng.integers(0, 4))
            paths.append(PersonPath(tuple(wps[shift:] + wps[:shift]), speed, loop=True))
    fm = FieldMap(name or f"generated-{seed}", (w, h), rows, stones, paths)
    return field_from_dict(fm.to_dict())  # run the validator on what we made
