# @package _global_
# A recorded tip path: trajectory.path=<file> (.csv, .txt, .npy, .npz), resampled onto the run's clock.
# A recording runs in seconds: dt is 0.01 s unless given, and steps come from the file's duration.
defaults:
  - /trajectory/trajectory_schema@trajectory
dt: 0.01
steps: null
trajectory:
  kind: file
  path: null
  columns: null
  time_column: null
  rate: null
  units: m
  frame: port
  rotation: null
  offset: [0.0, 0.0, 0.0]
  smooth: null
