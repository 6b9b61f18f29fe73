# Extended-Jacobian RCM controller (Aghakhani et al., ICRA 2013): tip and RCM errors, damped least squares.
defaults:
  - controller_schema
name: rcm_jacobian
iterations_per_step: 1
gain: 1.0
damping: 1.0e-6
