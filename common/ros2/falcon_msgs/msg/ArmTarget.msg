# End-effector target in the arm base frame plus gripper opening: the arm policy's action
# (falcon_common::msg::ArmTarget).
uint8 SOURCE_POLICY=0
uint8 SOURCE_TELEOP=1
uint8 SOURCE_SAFETY_HOLD=2
uint64 seq
uint64 stamp_ns
# Who produced it: one of SOURCE_*.
uint8 source
geometry_msgs/Pose pose
# Gripper opening in metres between the fingers.
float32 gripper
