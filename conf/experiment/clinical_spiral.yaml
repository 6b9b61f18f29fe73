# @package _global_
# Depth that changes (issue 21): a helix about the port's axis, 3 turns of 2 cm radius from 6 to 12 cm
# below the port, over 10 s (dt = 0.01 s); κ, the port's place along the tool, falls along it.
defaults:
  - override /trajectory: spiral
  - override /controller: baornn_plus

experiment_name: clinical_spiral
steps: 1000
dt: 0.01
# a 1 s lead-in (100 steps), as the physics plant gives every run (plant.lead_in_s): the helix runs at
# 38 mm/s, twice the circle's speed, and with BAORNN+'s 0.5 s ramp clinical_all's kinematic row began 0.011 mm
# off the path, its maximum, decaying over 30 steps (a one-off on 2026-12-17 at commit b7313c1). The ramp
# reaches back about L/2 path steps, L/(2T) of the helix (5 % at T = 1000 steps): a short run (T = 60) with
# this lead-in would start near the port's height, with too little of the tool inside to settle, and needs
# a shorter one (controller.lead_in_steps=10)
controller:
  lead_in_steps: 100
