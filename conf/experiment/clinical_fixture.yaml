# @package _global_
# A virtual fixture (issue 21): the default circle passes a vessel, a 1 cm sphere inside the body 5 cm
# below the port, near the tool's line to the circle's point at a quarter turn (its shadow on the circle's
# plane, 2.2 cm across for the tool's 4 mm and a 2 mm margin, is crossed along a chord: 79 of 1000 steps). Inside the body the tool's line
# is fixed by the port and the tip, so no controller can follow the path there and keep the tool out of the
# vessel: the tool must keep out (the penalty's weight makes the zone near-hard), give way on tracking while
# the path is in the vessel's shadow (metrics' fixture_steps), and rejoin the path after. The zone is marked
# fixture: the pre-flight check warns and runs.
defaults:
  - override /trajectory: circle
  - override /controller: baornn_plus_model_robot  # BAORNN+ with its model robot

experiment_name: clinical_fixture
steps: 1000
dt: 0.01
scene:
  keep_out_weight: 10000.0
  keep_out:
    - {kind: sphere, name: vessel, center: [0.55, 0.023, 0.30], radius: 0.005, margin: 0.002, fixture: true}
# the physics plant keeps its default feedback, compensate: the servo law's inverse (plant.feedback=invert,
# the other clinical presets') does not hold where the rejoin after the shadow asks for more torque than a
# joint has (the scenario rows give both: docs/scenarios.md)
