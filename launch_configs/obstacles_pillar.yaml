# A pillar in the base's path: from Table 1 scenario 3's start (base at [-0.13, 2] facing +x,
# the tool level at [0, 2, 1.42]) to a goal 2 m further along +x, tool forward. A pillar on the
# straight line between them, from the floor to above the arm: the base must go round it.
#   mmpc scenarios launch_configs/obstacles_pillar.yaml
include: common.yaml
description: "obstacles: round a pillar, from [0, 2, 1.42, 0, 0, 0] to [2.0, 2.0, 0.9, 0, pi/2, 0]"
scenario:
  start_from: 3
  reference_pose_zyx: [2.0, 2.0, 0.9, 0.0, pi/2, 0.0]
obstacles:
  - {name: pillar, kind: cylinder, center_world_m: [0.9, 2.0, 1.0], size_m: [0.15, 2.0]}   # radius, height
