# @package _global_
# Everything at once (issue 21): the spiral with changing depth, through a breathing port, in the anatomy
# scene (its zones stand still in the base frame; the torso exempts the tool), over 10 s (dt = 0.01 s).
defaults:
  - override /scene: anatomy
  - override /trajectory: spiral
  - override /controller: baornn_plus

experiment_name: clinical_all
steps: 1000
dt: 0.01
scene:
  port_motion:
    kind: breathing
