# Proprioception of the arm, from its driver or the simulator (falcon_common::msg::ArmState).
uint64 seq
# Publisher's clock (the simulator's in a simulated run), nanoseconds.
uint64 stamp_ns
# End-effector pose in the arm base frame.
geometry_msgs/Pose ee_pose
# Joint angles, radians, joint 1 (base yaw) to joint 6.
float32[6] joint_positions
# Gripper opening in metres between the fingers.
float32 gripper
