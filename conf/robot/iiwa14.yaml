defaults:
  - robot_schema
name: iiwa14
urdf: urdf/iiwa14.urdf
end_link: iiwa_link_ee
tool_axis: [0.0, 0.0, 1.0]
# a ready pose with the tool pointing down near the default incision
home: [0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0]
# each link as a capsule about its joint-to-joint segment, radius the largest sphere of that link in Drake's
# iiwa 14 sphere-collision model (manipulation/models/iiwa_description/urdf/iiwa14_spheres_collision.urdf:
# link 1 0.0796, 2 0.0796, 3 0.0680, 4 0.0664, 5 0.0664, 6 0.0634, 7 0.0529 m)
link_radii: [0.0796, 0.0796, 0.0680, 0.0664, 0.0664, 0.0634, 0.0529]
