"""Sub-goals the policy can steer straight at: line of sight on the planning grid."""

from __future__ import annotations

import numpy as np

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
