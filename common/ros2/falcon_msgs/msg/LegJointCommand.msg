# Joint position targets and PD gains for the legs: output of the low-level locomotion controller
# (falcon_common::msg::LegJointCommand).
uint64 seq
uint64 stamp_ns
float32[12] positions
float32 kp
float32 kd
