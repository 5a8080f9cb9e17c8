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
# The terminal weight is the paper's S_p = 2 here, not the 50 the NmpcConfig rule gives with the
# collision rows: that rule is for the `paper` variant, whose upper arm rides the chassis row (a slow
# mode: its scenarios 3 and 5 end 2.5 mm short at 180 s); on the pedestal the shoulder clears the
# chassis, 3-6 converge within 47 s with 2, and 50 costs det(J J^T) dips below eps at the plant
# (9 to 23 in 2, 4, 6, 8; none with 2): nodes/nmpc/README.md, "The rule".
nodes:
  planner: {params: {variant: pedestal, nmpc: {ee_box_upper_m: &ceiling [3.0, 3.0, 1.70], S_p: 2.0}}}
  estimator: {params: {variant: pedestal}}
  plant: {params: {variant: pedestal, ee_box_upper_m: *ceiling}}
