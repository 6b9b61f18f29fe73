# @package _global_
# K = 30: at 1000 steps the paper's cell lags by ~4-5 mm of d_perp at K = 20 (borderline for the 5 mm
# incision), ~3 mm at K = 30; the paper does not state its K.
# Section 4.2, Figure 8: the circle reference with Λ = 2.5.
defaults:
  - override /trajectory: circle
  - override /controller: baornn

experiment_name: paper_circle_lambda2.5
steps: 1000
controller:
  rcm_weight: 2.5
  iterations_per_step: 30
