"""Field maps as the simulator uses them: bad files fail with one clear line; people keep to the
lanes; walkers move exactly as PersonPath.position; spray points and starts are clear."""

import subprocess
import sys

import numpy as np
import pytest

from sim.goals import SPRAY_CLEARANCE_M, START_CLEARANCE_M, sample_task, spray_point
from sim.people import Walkers
from ugv_stack.errors import FieldMapError, TaskError
from ugv_stack.field import DEMO_FIELD, load_field
from ugv_stack.fieldgen import generate_field
from ugv_stack.planning import build_grid

BAD = [
    ("size: [10.0]\n", "size"),
    ("size: [10, 8]\ncrop_rows:\n  - {start: [1, 1], end: [12, 1]}\n", "crop_rows[0].end"),
    ("size: [10, 8]\nstones:\n  - {center: [1, 1], radius: -0.1}\n", "stones[0].radius"),
    ("size: [10, 8]\npeople:\n  - {waypoints: [[1, 1], [2, .nan]]}\n", "people[0].waypoints[1][1]"),
    (
        "size: [10, 8]\ncrop_rows:\n  - {start: [1, 2], end: [5, 2]}\n"
        "people:\n  - {waypoints: [[0.5, 2], [6, 2]]}\n",
        "people[0].waypoints",
    ),
    ("size: [10, 8\n", "not valid YAML"),
]


@pytest.mark.parametrize("text,needle", BAD)
def test_bad_field_files_name_the_key(tmp_path, text, needle):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(FieldMapError) as e:
        load_field(p)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg and str(p) in msg


def test_cli_reports_a_bad_field_in_one_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("size: [10, 8]\nstones:\n  - {center: [11, 1]}\n")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "ugv_stack.cli",
            "sim",
            "episode",
            "--field",
            str(p),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    lines = [ln for ln in out.stderr.splitlines() if "pybullet build time" not in ln]
    assert len(lines) == 1 and "stones[0].center" in lines[0] and "Traceback" not in out.stderr


def test_walkers_match_person_path_position():
    fm = load_field(DEMO_FIELD)
    phases = [0.7, 3.1]
    w = Walkers(fm.people, phases)
    for t in np.linspace(0.0, 60.0, 37):
        ref = np.array([p.position(t, ph) for p, ph in zip(fm.people, phases, strict=True)])
        np.testing.assert_allclose(w.positions(t), ref, atol=1e-9)
    v = w.velocities(1.0)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), [p.speed for p in fm.people])


def test_people_never_enter_a_crop_row_in_generated_fields():
    rng = np.random.default_rng(0)
    for seed in range(12):
        fm = generate_field(seed)
        if not fm.people or not len(fm.plants):
            continue
        lengths = Walkers(fm.people).lengths
        w = Walkers(fm.people, rng.uniform(0, 1, len(fm.people)) * lengths, [1.3] * len(fm.people))
        for t in np.linspace(0.0, 120.0, 241):
            for (x, y), r in zip(w.positions(t), w.radii, strict=True):
                gap = np.hypot(fm.plants[:, 0] - x, fm.plants[:, 1] - y) - fm.plant_radii - r
                assert gap.min() >= 0.0, (seed, t, x, y)


def test_tasks_have_clear_spray_points_and_starts():
    rng = np.random.default_rng(1)
    for fm in (load_field(DEMO_FIELD), generate_field(3)):
        grid = build_grid(fm)
        for _ in range(15):
            task = sample_task(fm, grid, rng)
            g = task.goal
            assert fm.clearance(*g) >= SPRAY_CLEARANCE_M - 1e-9  # plants, stones, fence
            assert fm.clearance(task.start.x, task.start.y) >= START_CLEARANCE_M
            # the spray point is beside its plant, on the perpendicular to the row line
            p = fm.plants[task.plant_index]
            row = fm.crop_rows[int(fm.plant_rows[task.plant_index])]
            u = np.subtract(row.end, row.start)
            u = u / np.linalg.norm(u)
            assert abs(float(np.dot(np.subtract(g, p), u))) < 1e-6
            assert np.hypot(*np.subtract(g, p)) < 0.7
            assert np.allclose(task.path[0], (task.start.x, task.start.y))
            assert np.allclose(task.path[-1], g)
    with pytest.raises(TaskError, match="no plants"):
        fm = generate_field(3)
        fm.crop_rows.clear()
        fm.__post_init__()
        sample_task(fm, build_grid(fm), rng)


def test_spray_points_keep_clear_of_stones_so_the_runtime_accepts_them():
    # SIL episode 145 of seed 0: plant 51's spray point lay 0.15 m from a stone, inside the
    # runtime's goal clearance (footprint 0.105 + 0.05 m), so the goal failed "in_clearance".
    from ugv_stack.safety.supervisor import SafetySupervisor

    sup = SafetySupervisor()
    need = sup.footprint.bounding_radius + sup.config.plant_clearance
    fm = generate_field(1_000_416_831)
    grid = build_grid(fm)
    centres, radii = fm.static_circles()
    points = [spray_point(fm, grid, k, side) for k in range(len(fm.plants)) for side in (1, -1)]
    points = [p for p in points if p is not None]
    assert len(points) > len(fm.plants)
    for x, y in points:
        d = np.hypot(centres[:, 0] - x, centres[:, 1] - y) - radii
        assert d.min() >= max(SPRAY_CLEARANCE_M, need) - 1e-9, (x, y)


def test_max_path_limits_the_task_length():
    fm = load_field(DEMO_FIELD)
    grid, rng = build_grid(fm), np.random.default_rng(2)
    lengths = [sample_task(fm, grid, rng, max_path_m=2.0).path_length_m for _ in range(10)]
    assert max(lengths) <= 2.0
