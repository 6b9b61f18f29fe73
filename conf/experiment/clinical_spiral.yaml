# @package _global_
# Depth that changes (issue 21): a helix about the port's axis, 3 turns of 2 cm radius from 6 to 12 cm
# below the port, over 10 s (dt = 0.01 s); κ, the port's place along the tool, falls along it.
defaults:
  - override /trajectory: spiral
  - override /controller: baornn_plus

experiment_name: clinical_spiral
steps: 1000
dt: 0.01
