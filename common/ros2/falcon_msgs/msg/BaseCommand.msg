# a_quad = [vx, vy, wz, pitch, height]: the base policy's action, the locomotion controller's command
# (falcon_common::msg::BaseCommand).
uint8 SOURCE_POLICY=0
uint8 SOURCE_TELEOP=1
uint8 SOURCE_SAFETY_HOLD=2
uint64 seq
uint64 stamp_ns
# Who produced it: one of SOURCE_*.
uint8 source
float32 vx
float32 vy
float32 wz
float32 pitch
float32 height
