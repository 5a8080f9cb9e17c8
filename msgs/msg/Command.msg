# The planner's command for one control period: the base twist u = (u1, u2, u3) and the seven
# WAM joint speeds, applied by the plant as a zero-order hold until the next command.
# Published on `cmd` by the planner, once a period tau (realtime) or once per state snapshot
# (lockstep).

# Which fallback produced this command (the NMPC core's failure handling).
uint8 FALLBACK_NONE=0     # the command is the first control of a successful solve
uint8 FALLBACK_SHIFTED=1  # the solve failed or overran: first control of the shifted previous solution
uint8 FALLBACK_ZERO=2     # no usable solution: all speeds zero (the robot holds still)

# stamp: when the command was computed (simulation time in lockstep, wall-anchored time in
# realtime). frame_id: "base_link" (the frame of base_twist).
std_msgs/Header header

# Stamp of the joint-state measurement (RobotState.header.stamp) this command answers.
# In lockstep the plant applies a command only if state_stamp equals the stamp it published.
builtin_interfaces/Time state_stamp

# Base twist in base_link, eq. (1): [u1 forward m/s, u2 left m/s, u3 yaw rate rad/s].
float64[3] base_twist

# WAM joint speeds qdot_1..qdot_7, rad/s, in joint order wam_j1..wam_j7 (the URDF's names; joint_states lists
# them in this order, then the four wheels).
float64[7] joint_velocities

# One of FALLBACK_* above.
uint8 fallback
