# What the NMPC solve of one control period did. Published on `solver_stats` by the planner,
# one message per command, with the same header.stamp and state_stamp as that Command.

# stamp: when the command was computed (as Command.header.stamp). frame_id: "" (unused).
std_msgs/Header header

# Stamp of the state snapshot the solve started from (as Command.state_stamp).
builtin_interfaces/Time state_stamp

# Solver backend name, e.g. "ipopt", "fatrop", "rti".
string backend

# Solve status (mmpc.nmpc.backends.Status): 0 SOLVED = a usable solution, the command is the
# solver's (IPOPT: converged; real-time iteration: every QP solved, the iterations stopped by
# the step tolerance, the iteration limit or the iteration budget); 1 NOT_CONVERGED,
# 2 TIME_BUDGET, 3 SOLVER_FAILED, 4 NON_FINITE, 5 OUTSIDE_U, 6 BAD_INPUT, 7 EXCEPTION,
# 8 SINGULAR_STEP: no usable solution, the command came from a fallback (field fallback);
# -1: no solve (the planner gave up on the goal and holds the robot at rest).
int32 status
# The status's name in lower case, then the backend's words: "solved: iteration budget (4
# iterations)", "time_budget: ...", "held: ...".
string status_text

# Iterations of the solve (IPOPT/fatrop iterations; SQP steps for a real-time iteration).
int32 iterations

# Wall-clock duration of the solve, s.
float64 solve_time_s

# Optimal cost of eq. (13) at the returned solution, dimensionless; -1 when the solve gave no
# solution (a fallback command: every float on the wire is finite, receivers drop NaN).
float64 cost

# |p_world_ee - p_ref| at the state the solve started from, m.
float64 position_error_m

# E^theta = 3 - tr(R R_r^T) at the state the solve started from, eq. (16); dimensionless,
# in [0, 4].
float64 orientation_error

# Which fallback the published command came from: a Command.FALLBACK_* value.
uint8 fallback

# Solves that overran their time budget since the planner started (cumulative count).
uint32 deadline_misses

# True once position and orientation errors have stayed below the planner's convergence
# thresholds for its configured hold time.
bool converged
