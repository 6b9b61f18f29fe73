defaults:
  - trajectory_schema
# a helix about the port's axis (axis_a × axis_b, out of the body) with the insertion depth changing:
# 3 turns of 2 cm radius from 6 to 12 cm below the port
kind: spiral
radius: 0.02
turns: 3.0
depth_start: 0.06
depth_end: 0.12
axis_a: [1.0, 0.0, 0.0]
axis_b: [0.0, 1.0, 0.0]
