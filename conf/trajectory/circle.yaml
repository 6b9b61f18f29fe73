defaults:
  - trajectory_schema
kind: circle
center_offset: [0.0, 0.0, -0.10]
radius: 0.03
axis_a: [1.0, 0.0, 0.0]
axis_b: [0.0, 1.0, 0.0]
