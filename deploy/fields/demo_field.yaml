# Demo field: 10 m x 8 m, fenced; origin at the south-west fence corner, x east, y north.
# Seven crop rows east-west with a 1 m cross alley at x = 5 m, 1.5 m headlands at both ends.
name: demo-field
size: [10.0, 8.0]
datum: {lat: 19.1234, lon: 72.8361}
crop_rows:
  - {start: [1.5, 1.6], end: [4.5, 1.6], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [5.5, 1.6], end: [8.5, 1.6], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [1.5, 2.4], end: [4.5, 2.4], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [5.5, 2.4], end: [8.5, 2.4], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [1.5, 3.2], end: [4.5, 3.2], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [5.5, 3.2], end: [8.5, 3.2], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [1.5, 4.0], end: [4.5, 4.0], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [5.5, 4.0], end: [8.5, 4.0], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [1.5, 4.8], end: [4.5, 4.8], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [5.5, 4.8], end: [8.5, 4.8], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [1.5, 5.6], end: [4.5, 5.6], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [5.5, 5.6], end: [8.5, 5.6], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [1.5, 6.4], end: [4.5, 6.4], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
  - {start: [5.5, 6.4], end: [8.5, 6.4], plant_spacing: 0.30, plant_radius: 0.08, height: 0.5}
stones:
  - {center: [0.6, 4.0], radius: 0.15}
  - {center: [9.3, 2.8], radius: 0.12}
  - {center: [2.8, 7.3], radius: 0.18}
people:
  # A worker walking the headland loop, and one crossing the rows through the alley.
  - {waypoints: [[0.6, 0.6], [9.4, 0.6], [9.4, 7.4], [0.6, 7.4]], speed: 0.8, loop: true}
  - {waypoints: [[5.0, 0.6], [5.0, 7.4]], speed: 0.6, loop: false}
