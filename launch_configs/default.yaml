# The default run: the paper's Table 1 scenario 1 in lockstep (what `make demo` runs).
#   mmpc launch launch_configs/default.yaml
#   mmpc launch launch_configs/default.yaml --set timing=realtime --set seed=7
include: scenario_1.yaml
