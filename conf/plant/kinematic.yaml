# The ideal plant: the arm is where the controller commanded it (commanded = measured).
defaults:
  - plant_schema
name: kinematic
