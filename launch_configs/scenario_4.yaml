# The paper's Table 1, scenario 4: end effector from [-2, 2, 1.42, 0, 0, 0] to [0, 0, 0.5, 0, pi, 0]
# ([x_m, y_m, z_m, a, b, c], R = Rz(a) Ry(b) Rx(c)). The initial configuration (base pose and q)
# and the reference come from launch_configs/scenarios/table1.yaml by the scenario id.
#   mmpc launch launch_configs/scenario_4.yaml          # the whole stack, until converged or 180 s
#   mmpc scenarios --only 4                             # the same, then the summary table and figures
include: common.yaml
description: "Table 1 scenario 4: [-2, 2, 1.42, 0, 0, 0] -> [0, 0, 0.5, 0, pi, 0]"
scenario: 4
