defaults:
  - robot_schema
name: ur5e
urdf: urdf/ur5e.urdf
end_link: flange
tool_axis: [0.0, 0.0, 1.0]
home: [0.0, -1.2, 1.6, -1.9, -1.57, 0.0]
