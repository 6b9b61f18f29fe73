# BAORNN+ with its model robot (controller.model_robot): each control step, a virtual robot at the
# minimiser of the tool's local linear model (fitted from 2m virtual robots by central differences, no
# Jacobian) is offered to the if-gate, after the predictive robot, so the search lands on the path in one
# control step where the antennae alone need several. The clinical presets run it (their figures were
# measured with it); BAORNN+'s own preset (controller=baornn_plus) leaves it off, its figures predate it.
defaults:
  - baornn_plus
model_robot: true
