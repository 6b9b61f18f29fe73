defaults:
  - robot_schema
# the iiwa 14 as an MJCF with its own position actuators (urdf/mjcf/, written by scripts/make_mjcf_models.py
# from urdf/iiwa14.urdf in the MuJoCo Menagerie's layout): one file for the kinematics and, with plant=mujoco,
# the plant, driven through its actuators (plant.servo=auto)
name: iiwa14_mjcf
mjcf: urdf/mjcf/iiwa14_position.xml
end_link: attachment_site
tool_axis: [0.0, 0.0, 1.0]
# an MJCF has no velocity limits: the URDF's (the iiwa 14 R820's)
velocity_limit: [1.48353, 1.48353, 1.74533, 1.30900, 2.26893, 2.35619, 2.35619]
home: [0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0]
link_radii: [0.0796, 0.0796, 0.0680, 0.0664, 0.0664, 0.0634, 0.0529]
