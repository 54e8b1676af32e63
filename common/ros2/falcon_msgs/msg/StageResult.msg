# Outcome of one task stage, as judged by its success predicate (falcon_common::msg::StageResult).
string stage
bool success
# Seconds from episode start when the stage finished (or failed).
float32 at_s
