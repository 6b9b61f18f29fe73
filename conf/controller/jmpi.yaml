# Jacobian pseudo-inverse tip tracker (refs. 36-38 of the paper): no RCM constraint.
defaults:
  - controller_schema
name: jmpi
iterations_per_step: 1
gain: 1.0
damping: 1.0e-6
