# The estimator's consistent snapshot of the robot for the planner: the estimated base pose,
# the measured arm joints and the end-effector pose computed from both. Published on
# `robot_state` by the estimator, once per joint-state measurement.

# stamp: the stamp of the JointState measurement this snapshot comes from (the planner
# copies it into Command.state_stamp). frame_id: "odom" (= the inertial frame `world`).
std_msgs/Header header

# Estimated planar base pose of base_link in odom: [x m, y m, yaw rad].
float64[3] base_pose

# Covariance of base_pose, row-major 3x3, units m^2, m rad, rad^2.
float64[9] base_covariance

# WAM joint angles q_1..q_7, rad, in joint order wam_j1..wam_j7 (the URDF's names; joint_states lists
# them in this order, then the four wheels).
float64[7] q

# WAM joint speeds qdot_1..qdot_7, rad/s (measured), same order.
float64[7] qdot

# End-effector (ee_link) position in odom, m.
float64[3] p_world_ee

# End-effector orientation R = R_world_ee as the paper's 9-vector theta = f(R), eq. (4):
# the three columns of R stacked, [R00 R10 R20 R01 R11 R21 R02 R12 R22]; dimensionless.
float64[9] theta_world_ee
