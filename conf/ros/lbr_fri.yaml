# KUKA LBR iiwa through lbr_fri_ros2_stack (FRI): its joints are lbr_A1 ... lbr_A7, its topics live in the
# robot's namespace (/lbr by default), and its position controller is a forward_position_controller.
defaults:
  - ros_schema
joint_names: [lbr_A1, lbr_A2, lbr_A3, lbr_A4, lbr_A5, lbr_A6, lbr_A7]
state_topic: /lbr/joint_states
command_topic: /lbr/forward_position_controller/commands
frame_id: lbr_link_0
