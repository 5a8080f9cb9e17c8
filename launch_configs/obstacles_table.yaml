# A table between the start and the goal: the tool must reach over it, from Table 1 scenario 1's
# start (base at x = 1.87 m facing +x, the tool level at [2, 0, 1.42]) to a point above the
# table's middle, tool down. Driving straight at the goal puts the chassis into the table's
# edge (x = 2.6 m); the base must stop short of it and the arm reach over its top (0.72 m).
#   mmpc scenarios launch_configs/obstacles_table.yaml
#   mmpc launch launch_configs/obstacles_table.yaml --check       # validates the obstacles too
include: common.yaml
description: "obstacles: reach over a table, from [2, 0, 1.42, 0, 0, 0] to [2.85, 0, 0.95, 0, pi, 0]"
scenario:
  start_from: 1                                # Table 1's stored start (base pose and q)
  reference_pose_zyx: [2.85, 0.0, 0.95, 0.0, pi, 0.0]
obstacles:                                     # world frame (mmpc.model.obstacles)
  - {name: table, kind: box, center_world_m: [2.85, 0.0, 0.36], size_m: [0.5, 1.4, 0.72]}
