"""Sub-goals the policy can steer straight at: line of sight on the planning grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ugv_stack.field import field_from_dict
from ugv_stack.planning import astar, build_grid, line_clear, lookahead_point, visible_carrot

# 6 m x 4 m; a row of plants along y = 2 m from x = 1 to 3.4 m: a robot south of it going to a
# point north of its east end must go round the end, not cut across the last plant.
ROW = field_from_dict(
    {
        "name": "row",
        "size": [6.0, 4.0],
        "crop_rows": [
            {"start": [1.0, 2.0], "end": [3.4, 2.0], "plant_spacing": 0.3, "plant_radius": 0.08}
        ],
    }
)
GRID = build_grid(ROW, inflation=0.2)
CLEAR = 0.16


def test_line_clear_sees_plants_and_ignores_its_first_decimetre():
    assert line_clear(GRID, (2.0, 1.0), (2.0, 1.6), CLEAR)
    assert not line_clear(GRID, (2.0, 1.0), (2.0, 3.0), CLEAR)  # through the row
    # Starting right next to a plant (closer than CLEAR) does not by itself block the line.
    assert line_clear(GRID, (2.0, 1.8), (2.0, 1.2), CLEAR)


def test_a_carrot_behind_the_row_end_is_pulled_back_to_a_visible_path_vertex():
    start, goal = (3.2, 1.55), (3.2, 2.5)
    path = astar(GRID, start, goal, snap_m=0.3)
    assert path is not None
    carrot, k = lookahead_point(path, start, 1.0, 0)
    assert not line_clear(GRID, start, carrot, CLEAR)  # the plain lookahead cuts the corner
    got = visible_carrot(path, start, carrot, k, GRID, CLEAR)
    assert line_clear(GRID, start, got, CLEAR)
    assert any(np.allclose(got, v) for v in path)  # a vertex of the path
    assert np.hypot(*(got - np.asarray(start))) > 0.2  # and still ahead of the robot


def test_a_visible_carrot_is_kept():
    path = astar(GRID, (4.5, 1.0), (4.5, 3.0), snap_m=0.3)
    carrot, k = lookahead_point(path, (4.5, 1.0), 1.0, 0)
    assert np.array_equal(visible_carrot(path, (4.5, 1.0), carrot, k, GRID, CLEAR), carrot)


def _python_line_clear(grid, a, b, min_clearance, skip_m=0.1, step_m=0.05):
    """line_clear as plain Python (its form before the compiled kernel)."""
    ax, ay = float(a[0]), float(a[1])
    dx, dy = float(b[0]) - ax, float(b[1]) - ay
    length = math.hypot(dx, dy)
    if length <= skip_m:
        return True
    nx, ny = grid.clearance.shape
    n = int(math.ceil((length - skip_m) / step_m))
    for k in range(n + 1):
        f = min(skip_m + k * step_m, length) / length
        i = min(max(int((ax + dx * f) * (1.0 / grid.resolution)), 0), nx - 1)
        j = min(max(int((ay + dy * f) * (1.0 / grid.resolution)), 0), ny - 1)
        if grid.clearance[i, j] < min_clearance:
            return False
    return True


def _numpy_lookahead(path, position, lookahead, progress=0):
    """lookahead_point with numpy (its form before the compiled kernel)."""
    d = path[progress : progress + 40] - np.asarray(position)
    k = progress + int(np.argmin(d[:, 0] ** 2 + d[:, 1] ** 2))
    remaining = lookahead
    for m in range(k, len(path) - 1):
        seg = path[m + 1] - path[m]
        seg_len = math.sqrt(seg[0] * seg[0] + seg[1] * seg[1])
        if seg_len >= remaining:
            return path[m] + seg * (remaining / max(seg_len, 1e-12)), k
        remaining -= seg_len
    return path[-1].copy(), k


def test_compiled_line_clear_and_lookahead_equal_their_python_forms():
    rng = np.random.default_rng(9)
    blocked = 0
    for _ in range(300):
        a = rng.uniform(-0.5, 6.5, 2)
        b = a + rng.uniform(-1.5, 1.5, 2)
        want = _python_line_clear(GRID, a, b, CLEAR)
        assert line_clear(GRID, a, b, CLEAR) == want
        blocked += not want
    assert 30 < blocked < 270
    with pytest.raises(ValueError, match="finite"):
        line_clear(GRID, (np.nan, 1.0), (2.0, 2.0), CLEAR)
    for bad in ({"step_m": np.nan}, {"step_m": 0.0}, {"skip_m": np.inf}):
        with pytest.raises(ValueError, match="step_m"):  # a NaN setting would read as clear
            line_clear(GRID, (2.0, 1.0), (2.0, 3.0), CLEAR, **bad)
    with pytest.raises(ValueError, match="min_clearance"):
        line_clear(GRID, (2.0, 1.0), (2.0, 3.0), np.nan)
    for _ in range(100):
        path = np.cumsum(rng.uniform(-0.1, 0.15, (int(rng.integers(1, 120)), 2)), axis=0)
        pos, la = rng.uniform(-1, 3, 2), float(rng.uniform(0.0, 2.0))
        prog = int(rng.integers(0, len(path)))
        got, want = lookahead_point(path, pos, la, prog), _numpy_lookahead(path, pos, la, prog)
        assert got[1] == want[1]
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="progress"):
        lookahead_point(np.zeros((3, 2)), (0.0, 0.0), 1.0, 3)
