# One port (scene.rcm_point, scene.tip_length), many targets: plan.targets=[[x,y,z],...] or the grid.
defaults:
  - plan_task_schema
mode: reach
