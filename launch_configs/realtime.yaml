# Scenario 1 in real time: the plant paces physics to the wall clock and the planner must
# answer each state within tau (0.15 s) of wall time; deadline misses show in solver_stats.
#   mmpc launch launch_configs/realtime.yaml
include: scenario_1.yaml
description: "Table 1 scenario 1, real time"
timing: realtime
