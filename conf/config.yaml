# baornn_torch: the default experiment (the paper's circle with Λ = 2.5, Figure 8, on the project's default scene).
defaults:
  - config_schema
  - robot: iiwa14
  - scene: default
  - trajectory: circle
  - controller: baornn
  - plant: kinematic
  - experiment: null
  - _self_

# steps: 1000 control steps, the schema's default (a recorded path, trajectory=file, takes its own from the file)
trials: 1
seed: 0
dtype: float64
device: cpu

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: baornn  # the log file's name: baornn.log
    chdir: false
