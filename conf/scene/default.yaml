defaults:
  - scene_schema
name: default
rcm_point: [0.55, 0.0, 0.35]
tip_length: 0.30
incision_radius: 0.005
home: null
