# @package _global_
# A recorded instrument motion replayed through the port: four needle-driving stitches at 30 Hz in mm with
# 0.02 mm of measurement noise (baornn_torch/data/recordings/needle_driving.csv, written by
# scripts/make_recording.py), resampled onto dt = 0.01 s by a cubic spline after a 5 Hz zero-phase
# low-pass; the run lasts the recording (steps from the file).
defaults:
  - override /trajectory: file
  - override /controller: baornn_plus

experiment_name: recorded_path
dt: 0.01
trajectory:
  path: baornn_torch/data/recordings/needle_driving.csv
  units: mm
  smooth: 5.0
