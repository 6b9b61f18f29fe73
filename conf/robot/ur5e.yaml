defaults:
  - robot_schema
name: ur5e
urdf: urdf/ur5e.urdf
end_link: flange
tool_axis: [0.0, 0.0, 1.0]
home: [0.0, -1.2, 1.6, -1.9, -1.57, 0.0]
# each link as a capsule about its joint-to-joint segment, radius the largest collision capsule of that link in
# MuJoCo Menagerie's UR5e (universal_robots_ur5e/ur5e.xml: shoulder 0.06, upper arm 0.06, forearm 0.055,
# wrists 0.04 m)
link_radii: [0.06, 0.06, 0.055, 0.04, 0.04, 0.04]
