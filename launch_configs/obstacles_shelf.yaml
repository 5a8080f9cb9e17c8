# A shelf the tool must reach into: from Table 1 scenario 5's start (base at [-2.13, 0] facing
# +x, the tool level at [-2, 0, 1.42]) to a point between a cabinet's top (0.85 m) and a board
# above it (1.05 m), 28 cm in, tool forward, with a back panel behind. Going straight at it from
# 1.42 m, the wrist dips into the cabinet's front edge on its way down into the opening.
#   mmpc scenarios launch_configs/obstacles_shelf.yaml
include: common.yaml
description: "obstacles: into a shelf, from [-2, 0, 1.42, 0, 0, 0] to [-0.62, 0, 0.95, 0, pi/2, 0]"
scenario:
  start_from: 5
  reference_pose_zyx: [-0.62, 0.0, 0.95, 0.0, pi/2, 0.0]
obstacles:
  - {name: cabinet, kind: box, center_world_m: [-0.65, 0.0, 0.425], size_m: [0.5, 1.0, 0.85]}
  - {name: board, kind: box, center_world_m: [-0.65, 0.0, 1.075], size_m: [0.5, 1.0, 0.05]}
  - {name: back, kind: box, center_world_m: [-0.375, 0.0, 0.95], size_m: [0.05, 1.0, 0.4]}
