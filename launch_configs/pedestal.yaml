# The real robot's geometry: variant `pedestal` (the Waterloo robot's mount, J1 0.745 m above the
# ground; its own Table 1 starts, launch_configs/scenarios/table1_pedestal.yaml), Table 1's
# scenario 5 by default, collision avoidance on (common.yaml). Another scenario:
#   mmpc scenarios launch_configs/pedestal.yaml --set scenario=3
include: common.yaml
description: "Table 1 scenario 5 on the pedestal variant (the real robot's mount)"
scenario: 5
nodes:
  planner: {params: {variant: pedestal}}
  estimator: {params: {variant: pedestal}}
  plant: {params: {variant: pedestal}}
