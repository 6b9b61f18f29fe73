# The port on the surface disc (plan.surface) minimising a joint-space cost of the whole path (each joint's
# limit barrier plus the joint motion), by L-BFGS through the controller's implicit gradient, beside the
# best of a dense grid of the same disc (plan.gradient.grid ports) under the same cost.
defaults:
  - plan_task_schema
mode: port_gradient
