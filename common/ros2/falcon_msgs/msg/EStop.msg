# Emergency stop, engaged or released (falcon_common::msg::EStop).
uint64 stamp_ns
bool engaged
string source
string reason
