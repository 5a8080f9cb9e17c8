# Included by launch_configs/scenario_3.yaml to scenario_6.yaml (after common.yaml): the terminal
# weight of Table 1's goals whose final approach, with the collision rows on (common.yaml), has
# the upper arm's covering sphere riding the chassis row. With the paper's S_p = 2 that is a slow
# mode (3 and 5 ended 2.5 mm short at 180 s; 4 and 6 settled at 144 s); S_p = 50 while the rows are
# on ends it (settled at 53-57 s, 0 contacts). Without the rows (--set
# nodes.planner.params.nmpc.collision_avoidance=false) the paper's S_p = 2 applies: the paper's OCP
# whole. Not in common.yaml: elsewhere 50 brings brief det(J J^T) dips below eps at the plant
# (nodes/nmpc/README.md, "The terminal weight with the collision rows").
nodes:
  planner: {params: {nmpc: {S_p_collision: 50.0}}}
