# The paper's BAORNN (eq. 17-24): one antenna pair, λ = sqrt(g), δ = λ.
defaults:
  - controller_schema
name: baornn
rcm_weight: 0.0
iterations_per_step: 20
antenna_gain: 1.0
step_gain: 1.0
pairs: 1
adaptive_step: false
