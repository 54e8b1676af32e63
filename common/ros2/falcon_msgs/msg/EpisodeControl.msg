# Episode control between the evaluator/simulator and every program (falcon_common::msg::EpisodeControl).
# `kind` says which of the fields below carry a value; the others are zero or empty.
uint8 RESET=0
uint8 START=1
uint8 STOP=2
uint8 RESULT=3
uint8 HANDOVER=4
uint8 CONTROL_POLICY=0
uint8 CONTROL_OPERATOR=1
uint8 CONTROL_HANDING_BACK=2
uint8 CONTROL_TELEOP=3
uint8 kind
# RESET, START, STOP, RESULT
uint64 episode_id
# RESET
string task_id
uint64 seed
string region
# STOP, RESULT, HANDOVER
string reason
# RESULT
bool success
StageResult[] stages
float32 duration_s
# HANDOVER: the side ("arm" or "base"), who drives it now (CONTROL_*), when
string side
uint8 to
uint64 stamp_ns
