# baornn-plan: reachability through an incision, and port placement, over the run's robot and scene.
#   baornn-plan                       # plan=reach: which of 75 targets around the default port are reachable
#   baornn-plan plan=port             # plan=port: which of 64 ports on a disc reaches the most of them
defaults:
  - plan_schema
  - robot: iiwa14
  - scene: default
  - plan: reach
  - _self_

dtype: float64
device: cpu

hydra:
  run:
    dir: outputs/plan/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/plan/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: baornn-plan  # the log file's name: baornn-plan.log
    chdir: false
