defaults:
  - robot_schema
name: iiwa14
urdf: urdf/iiwa14.urdf
end_link: iiwa_link_ee
tool_axis: [0.0, 0.0, 1.0]
# a ready pose with the tool pointing down near the default incision
home: [0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0]
