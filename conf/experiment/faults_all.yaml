# @package _global_
# Faults in the loop (issue 23): the default circle on the MuJoCo plant, closed loop, dt = 0.01 s, with
# one of each fault, each more than a second after the one before ends (a fault is judged over its span
# and the second after it): a 30 N bump on link 4, a stale encoder, an encoder spike, five lost
# commands, a torque drop that never binds, and joint 3's brake engaging for the rest of the run.
# metrics.json's `faults` reports each (detected, latency, d⊥, recovery); see plant.faults.
defaults:
  - override /trajectory: circle
  - override /controller: baornn_plus
  - override /plant: mujoco

experiment_name: faults_all
steps: 1000
dt: 0.01
plant:
  faults:
    - {kind: push, at: 1.0, duration: 0.2, link: iiwa_link_4, force: [0.0, 30.0, 0.0]}
    - {kind: encoder_stale, at: 2.5, duration: 0.05}
    - {kind: encoder_spike, at: 3.6, joint: 2, value: 0.01}
    - {kind: command_loss, at: 4.7, duration: 0.05}
    - {kind: torque_drop, at: 6.0, duration: 0.5, joint: 2, fraction: 0.5}
    - {kind: joint_lock, at: 8.0, joint: 3}
