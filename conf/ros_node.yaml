# baornn-ros: BAORNN+ as a ROS 2 controller node over Cyclone DDS (a ROS 2 on Fast DDS finds it too), on the baornn app's groups.
#   baornn-ros-sim &                        # the project's MuJoCo plant as a ROS 2 robot (conf/ros_sim.yaml)
#   baornn-ros                              # the default circle, commanded over loopback DDS
#   baornn-ros ros=lbr_fri plant=kinematic plant.feedback=compensate    # a KUKA iiwa on lbr_fri_ros2_stack
# plant: the node's model of the arm (mujoco: its servo, whose law the commands invert; kinematic: none)
defaults:
  - ros_node_schema
  - robot: iiwa14
  - scene: default
  - trajectory: circle
  - controller: baornn_plus
  - plant: mujoco
  - ros: default
  - experiment: null
  - _self_

trials: 1
seed: 0
dtype: float64
device: cpu
dt: 0.01
# real time: BAORNN+ at its 1 kHz budget (16 pairs, 5 iterations), the fused FK, the whole tick compiled
# (built before the arm is commanded, and stored: the next start of the configuration loads it;
# baornn-ros ros.build_only=true builds it ahead of time)
controller:
  pairs: 16
  iterations_per_step: 5
kinematics:
  backend: fused
  compile_tick: true
  # compiled ahead of time and stored as a package: the next start loads it in milliseconds, tracing nothing
  tick_package: true
  # stored across reboots (the system's temporary folder may be emptied): the next start loads the tick
  compile_cache: ~/.cache/baornn_torch/inductor
logging:
  figures: false
  progress: false
  scalar_every: 100  # TensorBoard's windows: one write a second at 10 ms, not one each tick

hydra:
  run:
    dir: outputs/ros/${now:%Y-%m-%d}/${now:%H-%M-%S}
  job:
    name: baornn-ros
    chdir: false
