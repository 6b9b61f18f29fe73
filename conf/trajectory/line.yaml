defaults:
  - trajectory_schema
kind: line
start_offset: [-0.04, -0.03, -0.10]
end_offset: [0.04, 0.03, -0.10]
