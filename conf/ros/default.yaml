# ROS 2's names as ros2_control gives them: the joint state broadcaster's /joint_states and a
# forward_position_controller's commands (the schema's defaults, ros.* in the config reference).
defaults:
  - ros_schema
