# Joint position targets for the arm: output of IK and the 100 Hz interpolator
# (falcon_common::msg::ArmJointCommand).
uint64 seq
uint64 stamp_ns
float32[6] positions
float32 gripper
