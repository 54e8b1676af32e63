# The operator's stream to one side, a heartbeat at the operator's loop rate (falcon_common::msg::OperatorInput).
# Differs between two runs of an operator program.
uint64 session
uint64 seq
uint64 stamp_ns
# The operator has taken the side over (true) or only watches it (false).
bool engaged
# Events since the last message, in order.
OperatorEvent[<=64] events
