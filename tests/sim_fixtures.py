"""Shared constructed field for the simulator tests (not a test module)."""

from ugv_stack.field import field_from_dict

# 6 m x 4 m: one crop row north-south at x = 4 m, a stone at (2, 3.2), a person walking
# x = 1 m between y = 0.6 and 3.4 m and back at 1 m/s.
ARENA = field_from_dict(
    {
        "name": "arena",
        "size": [6.0, 4.0],
        "crop_rows": [
            {"start": [4.0, 0.8], "end": [4.0, 3.2], "plant_spacing": 0.3, "plant_radius": 0.08}
        ],
        "stones": [{"center": [2.0, 3.2], "radius": 0.15}],
        "people": [{"waypoints": [[1.0, 0.6], [1.0, 3.4]], "speed": 1.0, "loop": False}],
    }
)
