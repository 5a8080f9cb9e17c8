# The paper's Table 1, scenario 4: end effector from [-2, 2, 1.42, 0, 0, 0] to [0, 0, 0.5, 0, pi, 0]
# ([x_m, y_m, z_m, a, b, c], R = Rz(a) Ry(b) Rx(c)). The initial configuration (base pose and q)
# and the reference come from launch_configs/scenarios/table1.yaml by the scenario id.
#   mmpc launch launch_configs/scenario_4.yaml          # the whole stack, until converged or 180 s
#   mmpc scenarios --only 4                             # the same, then the summary table and figures
include: common.yaml
description: "Table 1 scenario 4: [-2, 2, 1.42, 0, 0, 0] -> [0, 0, 0.5, 0, pi, 0]"
scenario: 4
# With the collision rows (common.yaml) the upper arm's covering sphere rides the chassis row on
# the final approach, a slow mode with the paper's terminal weight (2.5 mm short at 180 s in 3 and 5;
# 4 and 6 at 144 s): a terminal weight of 50 while the rows are on ends it (settled at 53-57 s).
# Without the rows (--set nodes.planner.params.nmpc.collision_avoidance=false) the paper's S_p = 2
# applies: the paper's OCP whole. nodes/nmpc/README.md, "The terminal weight with the collision rows".
nodes:
  planner: {params: {nmpc: {S_p_collision: 50.0}}}
