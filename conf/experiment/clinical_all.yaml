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
# a 1 s lead-in (100 steps), as the physics plant gives every run (plant.lead_in_s): the helix runs at
# 38 mm/s, twice the circle's speed, and with BAORNN+'s 0.5 s ramp clinical_all's kinematic row began 0.011 mm
# off the path, its maximum, decaying over 30 steps (a one-off on 2026-12-17 at commit b7313c1). The ramp
# reaches back about L/2 path steps, L/(2T) of the helix (5 % at T = 1000 steps): a short run (T = 60) with
# this lead-in would start near the port's height, with too little of the tool inside to settle, and needs
# a shorter one (controller.lead_in_steps=10)
controller:
  lead_in_steps: 100
