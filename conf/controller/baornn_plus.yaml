# BAORNN+: still derivative-free (no Jacobian anywhere). Each switch can be turned off on its own:
#   pairs: 64 antenna pairs per iteration, evaluated as one FK batch (1 = the paper)
#   adaptive_step: λ_k = s_k sqrt(g_k), s_k grown on success and shrunk on failure
#   predictive + lead_in_steps: a virtual robot that extrapolates the last step's joint motion,
#     started "in motion" by running the path's previous points before the recorded steps
#     (lead_in_profile ramp: accelerating smoothly from rest)
#   self_motion_filter: the prediction keeps only the task-relevant part of that motion; the arm's
#     self-motion (g's flat directions, from a curvature probe of g) is dropped, so search noise
#     along it is not carried on from step to step
#   zone_self_motion: with keep-out zones, that motion gains the self-motion (elbow swing, roll about
#     the tool) that keeps each near zone's clearance on a VFI-like approach law, looked ahead
#   model_robot: each control step, a virtual robot at the minimiser of the tool's local linear model
#     (fitted from 2m virtual robots by central differences, no Jacobian) is offered to the if-gate, so
#     the search lands on the path in one control step where the antennae alone need several
#   shaped_antennae: the antennae's random directions are shaped by that probed curvature (H^-1/2
#     on its curved directions), so g's narrow valleys look round to the beetle
#   limit_avoidance: among the steps within 30% of the best improvement of g, offer the gate the one
#     least deep in the joints' outer bands (beyond 85% of each half-range); far from limits, the best
defaults:
  - controller_schema
name: baornn_plus
rcm_weight: 2.5
iterations_per_step: 10
pairs: 64
adaptive_step: true
predictive: true
self_motion_filter: true
zone_self_motion: true
model_robot: true
shaped_antennae: true
lead_in_steps: 50
lead_in_profile: ramp
limit_avoidance: 0.3
limit_band: 0.85
