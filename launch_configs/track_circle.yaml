# Trajectory tracking (issue 17): the end effector draws a horizontal circle of radius 0.3 m, tool
# down, twice, in 20 s a turn (0.094 m/s, above the base's top speed of 0.076 m/s). Its far side is
# 1.30 m ahead of the base's centre, beyond the arm's reach from where the base starts (1.16 m from
# J1): the base must drive to draw it. The robot starts at rest on the circle's first point (base
# at the origin, the arm bent forward: fk of initial_q is [0.7023, 0, 0.6632], tool down).
# The NMPC gets the preview, r(t_k + j tau) at stage j (nodes/planner/tracking.py);
# --set nodes.planner.params.tracking.preview=false gives it the moving point r(t_k) at every stage.
#   mmpc launch launch_configs/track_circle.yaml
#   mmpc report runs/<run>.mcap                        # the tracking errors, after the first pass
#   mmpc bench --track                                 # preview against no preview, both files
include: common.yaml
description: "tracking: a horizontal circle of 0.3 m, 20 s a turn, twice, tool down"
scenario:
  initial_base_pose: [0.0, 0.0, 0.0]
  initial_q: [0.0, 0.6, 0.0, 1.9, 0.0, 0.6415926535897931, 0.0]   # q6 = pi - 2.5: the tool straight down
  reference_pose_zyx: [0.7023, 0.0, 0.6632, 0.0, pi, 0.0]         # the circle's end (its start)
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
        interpolation: cubic        # Catmull-Rom through the 24 points (within 0.2 mm of the circle)
        repeat: 2                   # two turns: the errors are judged on the second
        waypoints:                  # every 15 deg, counter-clockwise seen from above, from the point nearest the base
        - {t_s: 0.0000, p_world_m: [0.7023, 0.0000, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 0.8333, p_world_m: [0.7125, -0.0776, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 1.6667, p_world_m: [0.7425, -0.1500, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 2.5000, p_world_m: [0.7902, -0.2121, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 3.3333, p_world_m: [0.8523, -0.2598, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 4.1667, p_world_m: [0.9247, -0.2898, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 5.0000, p_world_m: [1.0023, -0.3000, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 5.8333, p_world_m: [1.0799, -0.2898, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 6.6667, p_world_m: [1.1523, -0.2598, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 7.5000, p_world_m: [1.2144, -0.2121, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 8.3333, p_world_m: [1.2621, -0.1500, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 9.1667, p_world_m: [1.2921, -0.0776, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 10.0000, p_world_m: [1.3023, 0.0000, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 10.8333, p_world_m: [1.2921, 0.0776, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 11.6667, p_world_m: [1.2621, 0.1500, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 12.5000, p_world_m: [1.2144, 0.2121, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 13.3333, p_world_m: [1.1523, 0.2598, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 14.1667, p_world_m: [1.0799, 0.2898, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 15.0000, p_world_m: [1.0023, 0.3000, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 15.8333, p_world_m: [0.9247, 0.2898, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 16.6667, p_world_m: [0.8523, 0.2598, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 17.5000, p_world_m: [0.7902, 0.2121, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 18.3333, p_world_m: [0.7425, 0.1500, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 19.1667, p_world_m: [0.7125, 0.0776, 0.6632], zyx_rad: [0.0, pi, 0.0]}
        - {t_s: 20.0000, p_world_m: [0.7023, 0.0000, 0.6632], zyx_rad: [0.0, pi, 0.0]}
  plant:
    params:
      stop_after_s: 45.0            # the two turns (40 s) and 5 s at the end
