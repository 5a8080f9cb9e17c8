# A faster control rate and a longer horizon than the paper's (issue 14): tau = 0.05 s (20 Hz,
# the paper's 0.15 s was chosen for a 61 ms IPOPT solve) and N = 30, a 1.5 s horizon (the
# paper's is 0.75 s), in real time. Any Table 1 scenario with --set scenario=<id>:
#   mmpc scenarios launch_configs/fast.yaml --set scenario=3
#   mmpc launch launch_configs/fast.yaml --set scenario=5
# The planner must answer each state within tau of wall time: deadline misses show in
# solver_stats (README, Performance, has the measured misses and settling times).
include: scenario_1.yaml
description: "Table 1 scenario 1 (or --set scenario=<id>), real time, tau 0.05 s, N 30 (1.5 s)"
timing: realtime
nodes:
  planner:
    params:
      nmpc:
        tau_s: 0.05
        horizon: 30
        time_budget_s: 0.05           # a solve must end within its period
        rti_iteration_budget_s: 0.03  # no SQP iteration started that would end after 30 ms
  plant:
    params:
      tau_s: 0.05
