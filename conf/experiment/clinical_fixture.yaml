# @package _global_
# A virtual fixture (issue 21): the default circle passes a vessel, a 1 cm sphere inside the body 5 cm
# below the port, near the tool's line to the circle's point at a quarter turn (its shadow on the circle's
# plane, 2.2 cm across for the tool's 4 mm and a 2 mm margin, is crossed along a chord: 79 of 1000 steps). Inside the body the tool's line
# is fixed by the port and the tip, so no controller can follow the path there and keep the tool out of the
# vessel: the tool must keep out (the penalty's weight holds it at the zone's margin), give way on tracking while
# the path is in the vessel's shadow (metrics' fixture_steps), and rejoin the path after. The zone is marked
# fixture: the pre-flight check warns and runs.
defaults:
  - override /trajectory: circle
  - override /controller: baornn_plus

experiment_name: clinical_fixture
steps: 1000
dt: 0.01
scene:
  # 1e3 per m²: the tool rides the 2 mm margin 9 µm deep at most (kinematic). At 1e4 the wall was so stiff that
  # the motion along it jittered (joint second differences of 7.8e-3 rad against 3.1e-3 at 1e3) and on the
  # physics plant the rejoin after the shadow rang, 0.51 mm with compensate, 0.56 with the inverse at 100 %
  # of a torque limit (one-off and bench rows of 2026-12-17: docs/scenarios.md)
  keep_out_weight: 1000.0
  keep_out:
    - {kind: sphere, name: vessel, center: [0.55, 0.023, 0.30], radius: 0.005, margin: 0.002, fixture: true}
