# Trajectory tracking (issue 17): a straight line through the workspace with a rotation along it,
# there and back, twice. From the circle's start (base at the origin, tool down at [0.7023, 0,
# 0.6632]) 1.2 m forward, 0.8 m left and 0.25 m up, the tool turning a quarter turn about the
# vertical on the way (Z-Y-X angles [pi/2, pi, 0] at the far end), 25 s a leg: 0.073 m/s and
# 0.079 rad/s in the middle of a leg, at rest at both ends (Catmull-Rom through collinear points:
# it stays on the line). The base drives most of the 1.46 m.
#   mmpc launch launch_configs/track_line.yaml
#   mmpc bench --track                                 # preview against no preview, both files
include: common.yaml
description: "tracking: a straight line of 1.46 m with a quarter turn, there and back, twice"
scenario:
  initial_base_pose: [0.0, 0.0, 0.0]
  initial_q: [0.0, 0.6, 0.0, 1.9, 0.0, 0.6415926535897931, 0.0]   # q6 = pi - 2.5: the tool straight down
  reference_pose_zyx: [0.7023, 0.0, 0.6632, 0.0, pi, 0.0]         # the line's end (its start)
nodes:
  planner:
    params:
      nmpc:
        # the control weight of eq. (13) a hundredth of the paper's R = I: R weighs the speeds themselves,
        # so with R = I the optimum trails a moving reference by ~0.1 m (the speeds it needs cost more
        # than the error; measured: README, "Trajectory tracking"). Q_p, Q_theta, S stay the paper's.
        R: 0.01
      tracking: {preview: true, start_s: 0.0}
      trajectory:
        interpolation: cubic
        repeat: 2                   # there and back twice: the errors are judged on the second pass
        waypoints:                  # A, a quarter, three quarters, B, and back (times in s)
        - {t_s: 0.0, p_world_m: [0.7023, 0.0000, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 7.5, p_world_m: [1.0023, 0.2000, 0.7257], zyx_rad: [pi/8, pi, 0.0]}
        - {t_s: 17.5, p_world_m: [1.6023, 0.6000, 0.8507], zyx_rad: [3*pi/8, pi, 0.0]}
        - {t_s: 25.0, p_world_m: [1.9023, 0.8000, 0.9132], zyx_rad: [pi/2, pi, 0.0]}
        - {t_s: 32.5, p_world_m: [1.6023, 0.6000, 0.8507], zyx_rad: [3*pi/8, pi, 0.0]}
        - {t_s: 42.5, p_world_m: [1.0023, 0.2000, 0.7257], zyx_rad: [pi/8, pi, 0.0]}
        - {t_s: 50.0, p_world_m: [0.7023, 0.0000, 0.6632], zyx_rad: [0.0, pi, 0.0]}
  plant:
    params:
      stop_after_s: 105.0           # the two passes (100 s) and 5 s at the end
