# @package _global_
# Anatomy with thickness (issue 21): the default circle in scene=anatomy (the patient's torso, a second
# instrument's shaft beside the wrist, an endoscope holder above the elbow), the links as capsules
# (robot.link_radii) and the tool 8 mm across (scene.tool_radius), over 10 s (dt = 0.01 s).
defaults:
  - override /scene: anatomy
  - override /trajectory: circle
  - override /controller: baornn_plus

experiment_name: clinical_anatomy
steps: 1000
dt: 0.01
