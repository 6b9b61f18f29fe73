# The constrained peer (issue 22): one QP per control step over Δθ, the tip and the RCM as weighted tasks,
# the incision (d⊥ ≤ 0.2 × the incision radius), every keep-out zone and the joint limits as hard
# vector-field inequalities (Marinho, Adorno, Harada & Mitsuishi, IEEE T-RO 2019), solved by DAQP.
defaults:
  - controller_schema
name: qp_vfi
iterations_per_step: 1
gain: 1.0
damping: 1.0e-6
rcm_task_weight: 1.0
incision_bound: null
incision_gain: 0.5
zone_gain: 0.5
joint_gain: 0.5
solver: daqp
solver_tolerance: 1.0e-9
