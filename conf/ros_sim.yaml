# baornn-ros-sim: the project's plant (MuJoCo by default, plant=kinematic for the ideal arm) as a ROS 2
# robot: it publishes /joint_states every dt and follows /forward_position_controller/commands.
#   baornn-ros-sim                          # the iiwa at its home pose
#   baornn-ros-sim sim.start=path_start     # the tool already through the port at the path's start
#   baornn-ros-sim 'plant.faults=[{kind: torque_drop, at: 3.0, joint: 2, fraction: 0.05}]'
defaults:
  - ros_node_schema
  - robot: iiwa14
  - scene: default
  - trajectory: circle
  - controller: baornn_plus
  - plant: mujoco
  - ros: default
  - _self_

trials: 1
seed: 0
dtype: float64
device: cpu
dt: 0.01
logging:
  tensorboard: false
  figures: false
  progress: false

hydra:
  run:
    dir: outputs/ros_sim/${now:%Y-%m-%d}/${now:%H-%M-%S}
  job:
    name: baornn-ros-sim
    chdir: false
