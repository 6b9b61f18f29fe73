# The paper's BAORNN (eq. 17-24): one antenna pair, λ = sqrt(g), δ = λ. The defaults are its Figure 8
# run (the circle with Λ = 2.5), at K = 30, so a first run keeps the tool inside the incision; the Λ = 0
# run (Figure 6) is one override away: experiment=paper_circle_lambda0 (or controller.rcm_weight=0).
defaults:
  - controller_schema
name: baornn
rcm_weight: 2.5
iterations_per_step: 30
antenna_gain: 1.0
step_gain: 1.0
pairs: 1
adaptive_step: false
