"""A* on the field grid: the cached-graph search returns the reference A*'s path exactly
(same cost, same tie-breaking), keeps snap/extra-cost semantics, and stays collision-free."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ugv_stack.field import DEMO_FIELD, load_field
from ugv_stack.planning import (
    _MOVES,
    Grid,
    astar,
    astar_reference,
    build_grid,
    lookahead_point,
)


def _path_cost(grid: Grid, path_cells, prefer_clear_m=0.35, extra=None) -> float:
    clr = grid.clearance
    pen = np.where(clr < prefer_clear_m, (prefer_clear_m - clr) / prefer_clear_m * 2.0, 0.0)
    if extra is not None:
        pen = pen + np.maximum(extra, 0.0)
    d = 0.0
    for (a, b), (c, e) in zip(path_cells[:-1], path_cells[1:], strict=True):
        step = math.sqrt(2.0) if (c - a) and (e - b) else 1.0
        d += step * (1.0 + pen[c, e])
    return d


def _cells(grid: Grid, path: np.ndarray, start, goal):
    """Grid cells of a path's vertices (its first/last vertex may be the exact start/goal)."""
    return [grid.cell(x, y) for x, y in path]


def _assert_collision_free(grid: Grid, cells) -> None:
    for (a, b), (c, e) in zip(cells[:-1], cells[1:], strict=True):
        assert (c - a, e - b) in _MOVES
        assert grid.free[c, e]
        if (c - a) and (e - b):  # no corner cutting
            assert grid.free[c, b] and grid.free[a, e]


@pytest.mark.parametrize("seed", range(6))
def test_astar_matches_reference_on_random_grids(seed):
    rng = np.random.default_rng(seed)
    for trial in range(12):
        nx, ny = (int(v) for v in rng.integers(4, 45, 2))
        free = rng.random((nx, ny)) > rng.uniform(0.0, 0.45)
        grid = Grid(free, rng.uniform(0.0, 0.8, (nx, ny)), 0.1)
        extra = None
        if trial % 2:
            extra = rng.uniform(0.0, 3.0, (nx, ny)) * (rng.random((nx, ny)) < 0.3)
        for _ in range(6):
            a = tuple(rng.uniform(0, [nx * 0.1, ny * 0.1]))
            b = tuple(rng.uniform(0, [nx * 0.1, ny * 0.1]))
            for snap in (0.0, 0.3):
                ref = astar_reference(grid, a, b, snap_m=snap, extra_cost=extra)
                got = astar(grid, a, b, snap_m=snap, extra_cost=extra)
                if ref is None:
                    assert got is None
                    continue
                assert got is not None and np.array_equal(got, ref)
                cells = [grid.cell(*p) for p in got[1:-1]]
                if len(cells) > 1:
                    _assert_collision_free(grid, cells)


def test_astar_optimal_and_identical_on_the_demo_field_with_walkways():
    from ugv_stack.global_planner import walkway_mask

    fm = load_field(DEMO_FIELD)
    grid = build_grid(fm, inflation=0.2)
    extra = np.where(walkway_mask(fm, grid, 0.55), 3.0, 0.0)
    rng = np.random.default_rng(0)
    free = np.argwhere(grid.free)
    for k in range(15):
        a = tuple((free[rng.integers(len(free))] + 0.5) * grid.resolution)
        b = tuple((free[rng.integers(len(free))] + 0.5) * grid.resolution)
        if k % 4 == 0:
            b = tuple(rng.uniform(0, [fm.width, fm.height]))  # may need a snap
        ex = extra if k % 2 else None
        ref = astar_reference(grid, a, b, snap_m=0.3, extra_cost=ex)
        got = astar(grid, a, b, snap_m=0.3, extra_cost=ex)
        assert (ref is None) == (got is None)
        if ref is None:
            continue
        assert np.array_equal(got, ref)
        cells = _cells(grid, got, a, b)
        _assert_collision_free(grid, cells)
        assert _path_cost(grid, cells, extra=ex) == pytest.approx(
            _path_cost(grid, _cells(grid, ref, a, b), extra=ex), rel=1e-12
        )


def test_walkway_cost_changes_the_path_and_cache_follows_grid_content():
    nx, ny = 30, 20
    grid = Grid(np.ones((nx, ny), bool), np.ones((nx, ny)), 0.1)
    plain = astar(grid, (0.25, 1.05), (2.75, 1.05))
    assert np.allclose(plain[:, 1], 1.05)  # straight across
    extra = np.zeros((nx, ny))
    extra[10:20, 8:13] = 5.0  # an expensive band across the straight line
    detour = astar(grid, (0.25, 1.05), (2.75, 1.05), extra_cost=extra)
    assert np.array_equal(
        detour, astar_reference(grid, (0.25, 1.05), (2.75, 1.05), extra_cost=extra)
    )
    assert np.abs(detour[:, 1] - 1.05).max() > 0.2  # goes around the band
    grid.free[15, :] = False  # a wall, edited in place: the cached graph must not be reused
    grid.free[15, 0] = True
    walled = astar(grid, (0.25, 1.05), (2.75, 1.05))
    assert np.array_equal(walled, astar_reference(grid, (0.25, 1.05), (2.75, 1.05)))
    assert any(grid.cell(x, y) == (15, 0) for x, y in walled)
    grid.free[15, 0] = False
    assert astar(grid, (0.25, 1.05), (2.75, 1.05)) is None  # unreachable


def test_cached_search_repeats_the_reference_on_a_long_demo_query():
    # The search's cost is measured by the benchmarks (bench runtime, bench sim), not here:
    # this checks that the cached graph, built by the first query, answers later ones exactly.
    fm = load_field(DEMO_FIELD)
    grid = build_grid(fm, inflation=0.2)
    ref = astar_reference(grid, (0.8, 0.8), (9.0, 7.0))
    first = astar(grid, (0.8, 0.8), (9.0, 7.0))  # builds and caches the graph
    assert ref is not None and np.array_equal(first, ref)
    for _ in range(3):
        assert np.array_equal(astar(grid, (0.8, 0.8), (9.0, 7.0)), ref)
    assert np.array_equal(
        astar(grid, (9.0, 7.0), (0.8, 0.8)), astar_reference(grid, (9.0, 7.0), (0.8, 0.8))
    )


def test_lookahead_point_matches_the_segment_walk():
    def reference(path, position, lookahead, progress=0):
        p = np.asarray(position, dtype=np.float64)
        window = path[progress : progress + 40]
        k = progress + int(np.argmin(np.linalg.norm(window - p, axis=1)))
        remaining, cur = lookahead, path[k]
        for m in range(k, len(path) - 1):
            seg = path[m + 1] - path[m]
            seg_len = float(np.linalg.norm(seg))
            if seg_len >= remaining:
                return path[m] + seg * (remaining / max(seg_len, 1e-12)), k
            remaining -= seg_len
            cur = path[m + 1]
        return cur.copy(), k

    rng = np.random.default_rng(1)
    for _ in range(400):
        n = int(rng.integers(1, 70))
        path = np.cumsum(rng.normal(0, 0.1, (n, 2)), axis=0)
        pos, la, prog = tuple(rng.normal(0, 1, 2)), float(rng.uniform(0, 4)), int(rng.integers(n))
        (a, ka), (b, kb) = lookahead_point(path, pos, la, prog), reference(path, pos, la, prog)
        assert ka == kb and np.allclose(a, b, rtol=0, atol=1e-12)


def test_global_planner_is_walkway_aware_astar_that_ends_at_the_goal():
    """GlobalPlanner = A* on the 0.20 m grid with the walkway cost, plus the goal itself as the
    last vertex when the grid path stops short of it; a field without people has no walkway."""
    from dataclasses import replace

    from ugv_stack.global_planner import GlobalPlanner, PlanConfig, walkway_mask

    fm = load_field(DEMO_FIELD)
    cfg = PlanConfig()
    planner = GlobalPlanner(fm, cfg)
    grid = build_grid(fm, inflation=cfg.inflation_m)
    shared = build_grid(fm).inflated(cfg.inflation_m)  # another grid's clearance, reused
    assert np.array_equal(shared.free, grid.free) and np.array_equal(
        shared.clearance, grid.clearance
    )
    assert np.array_equal(GlobalPlanner(fm, cfg, grid=build_grid(fm)).grid.free, grid.free)
    extra = np.where(walkway_mask(fm, grid, cfg.walkway_half_width_m), cfg.walkway_cost, 0.0)
    a, b = (1.0, 0.6), (2.73, 2.8)  # a headland start, a spray point between two rows
    ref = astar(grid, a, b, snap_m=cfg.snap_m, extra_cost=extra)
    got = planner.plan(a, b)
    assert np.array_equal(got[: len(ref)], ref)
    assert np.hypot(*(got[-1] - np.asarray(b))) <= cfg.goal_tolerance_m
    assert len(got) in (len(ref), len(ref) + 1)
    assert planner.in_walkway(*a) and not planner.in_walkway(*b)
    bare = GlobalPlanner(replace(fm, people=[]), cfg)
    assert not bare.walkway.any()
    assert planner.plan(a, (-5.0, -5.0)) is None  # outside the field: no path
