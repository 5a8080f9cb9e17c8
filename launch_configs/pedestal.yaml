# The real robot's geometry: variant `pedestal` (the Waterloo robot's mount, J1 0.745 m above the
# ground; its own Table 1 starts, launch_configs/scenarios/table1_pedestal.yaml), Table 1's
# scenario 5 by default, collision avoidance on (common.yaml). Another scenario:
#   mmpc scenarios launch_configs/pedestal.yaml --set scenario=3
include: common.yaml
description: "Table 1 scenario 5 on the pedestal variant (the real robot's mount)"
scenario: 5
# The end-effector box's ceiling is the paper's 1.43 m for its geometry (J1 0.509 m up, the arm
# straight up 1.42 m); on this mount the stored starts hold the tool at 1.656 m, so the ceiling
# is raised to the arm's reach above it, 1.70 m, for the planner and the plant alike.
nodes:
  planner: {params: {variant: pedestal, nmpc: {ee_box_upper_m: &ceiling [3.0, 3.0, 1.70]}}}
  estimator: {params: {variant: pedestal}}
  plant: {params: {variant: pedestal, ee_box_upper_m: *ceiling}}
