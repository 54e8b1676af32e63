# One operator event for a side's teleop mapping (falcon_common::msg::OperatorEvent).
uint8 KEY=0
uint8 AXIS=1
uint8 SET=2
uint8 AXIS_LEFT_X=0
uint8 AXIS_LEFT_Y=1
uint8 AXIS_RIGHT_X=2
uint8 AXIS_RIGHT_Y=3
uint8 AXIS_DPAD_X=4
uint8 AXIS_DPAD_Y=5
uint8 kind
# KEY: the key's Unicode code point
uint32 key
# AXIS: one of AXIS_*
uint8 axis
# SET: the channel's name
string name
# AXIS and SET: the value
float32 value
