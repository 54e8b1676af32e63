# Simulated time, published on `clock` in lockstep mode, like ROS /clock (falcon_common::msg::ClockTick).
uint64 sim_time_ns
uint64 step
