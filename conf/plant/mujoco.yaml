# @package _global_
# Physics in the loop: MuJoCo model of the arm (the robot URDF's inertials) and a 0.2 kg tool, under a
# joint position servo modelled on KUKA's FRI position mode (inverse dynamics + PID, as the public Drake
# iiwa simulation does), 1 ms physics, commanded every dt and interpolated; iiwa 14 R820 torque limits.
dt: 0.01
plant:
  name: mujoco
  timestep: 0.001
  tool_mass: 0.2
  payload_error: 0.0
  kp: [2000.0, 1500.0, 1500.0, 1500.0, 1500.0, 500.0, 500.0]
  torque_limit: [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0]
  sensor_noise: 0.0
  latency_cycles: 0
  feedback: invert  # the servo law's inverse leads its lag; compensate, rebase, none (see plant.feedback)
  compensation_tau: null  # 15 ms behind the project's servo, 0.1 s behind a model's position servo
  compensation_window_s: null  # 0.2 s behind the project's servo, none behind a model's position servo
  servo: auto  # the model's position actuators where every joint has one; project: the project's servo (see plant.servo)
  joint_map: null  # the model's joint for each robot joint, where the names differ
  hold_s: 1.0
  lead_in_s: 1.0
  compensation_max_offset: 0.1
  command_margin: 0.01
  contacts: false
  faults: []  # events to inject: push, encoder_stale, encoder_spike, command_loss, joint_lock, torque_drop (see plant.faults)
  monitor:  # each reading against the servo model's prediction (see plant.monitor)
    enabled: true
    sigmas: 6.0
    floor: 1.0e-6
