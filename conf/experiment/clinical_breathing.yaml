# @package _global_
# A port that breathes (issue 21): the default circle through a trocar that rises and falls 5 mm each
# side at 15 breaths a minute (0.25 Hz) along the body's normal, over 10 s (dt = 0.01 s: 2.5 breaths).
# The path moves with the tissue (scene.path_frame=body); scene.port_motion.amplitude=0.008 etc. on top.
defaults:
  - override /trajectory: circle
  - override /controller: baornn_plus

experiment_name: clinical_breathing
steps: 1000
dt: 0.01
scene:
  port_motion:
    kind: breathing
