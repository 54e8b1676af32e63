# Proprioception of the legged base (falcon_common::msg::BaseState).
uint64 seq
uint64 stamp_ns
# Measured body-frame velocity [vx, vy, wz] (m/s, m/s, rad/s).
float32[3] velocity
# Body pitch in radians (positive nose down).
float32 pitch
# Body height above the floor in metres.
float32 height
# Gravity direction in the body frame (unit vector).
float32[3] projected_gravity
float32[3] angular_velocity
# Leg joints FL, FR, RL, RR (hip, thigh, calf each), radians and rad/s.
float32[12] joint_positions
float32[12] joint_velocities
