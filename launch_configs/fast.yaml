# A faster control rate and a longer horizon than the paper's (issue 14): tau = 0.075 s (13.3 Hz,
# twice the paper's rate: its 0.15 s was chosen for a 61 ms IPOPT solve) and N = 20, a 1.5 s
# horizon (twice the paper's 0.75 s), in real time. Any Table 1 scenario with --set scenario=<id>:
#   mmpc scenarios launch_configs/fast.yaml --set scenario=3
#   mmpc launch launch_configs/fast.yaml --set scenario=5
# The planner must answer each state within tau of wall time: deadline misses show in
# solver_stats. Measured (README, Performance): tau 0.05 s with N = 30 missed 76 of 640
# deadlines on this loaded 2-core machine, tau 0.05 s with N = 20 missed 3; this file none.
include: scenario_1.yaml
description: "Table 1 scenario 1 (or --set scenario=<id>), real time, tau 0.075 s, N 20 (1.5 s)"
timing: realtime
nodes:
  planner:
    params:
      nmpc:
        tau_s: 0.075
        horizon: 20
        time_budget_s: 0.075          # a solve must end within its period
        rti_iteration_budget_s: 0.03  # no SQP iteration started that would end after 30 ms
  plant:
    params:
      tau_s: 0.075
