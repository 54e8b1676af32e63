# What a side reports a few times a second: who drives it, its safety state, its last command and what it
# knows of z_t (falcon_common::msg::SideStatus). A bounded sequence of at most one value is an optional field.
uint8 CONTROL_POLICY=0
uint8 CONTROL_OPERATOR=1
uint8 CONTROL_HANDING_BACK=2
uint8 CONTROL_TELEOP=3
uint8 SOURCE_POLICY=0
uint8 SOURCE_TELEOP=1
uint8 SOURCE_SAFETY_HOLD=2
uint64 seq
uint64 stamp_ns
# One of CONTROL_*.
uint8 control
# Safe-stop (true) or running.
bool holding
string[<=16] reasons
# The last command the driver sent: a_quad for the base; x, y, z, qx, qy, qz, qw, gripper for the arm.
float32[] command
# Who produced it (SOURCE_*), when known.
uint8[<=1] command_source
# Age of the newest z_t in milliseconds, when one was received.
float32[<=1] latent_age_ms
# The coordinator's most likely phase and its belief, from the newest z_t.
uint8[<=1] phase
float32[<=1] phase_belief
float32[<=1] progress
# Control switches between policy and operator since the program started.
uint64 switches
bool operator_alive
