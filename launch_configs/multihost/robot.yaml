# Two hosts, the robot's side: the router, the plant, the estimator and the logger, over TLS
# with mutual authentication; the router enforces the access-control list (only the planner's
# certificate may publish `cmd`, only the plant's the measurements: mmpc.runtime.security).
# The planner runs on the second host (planner.yaml). Scenario 1 in real time.
#
#   mmpc certs ~/.config/mmpc/certs --router-address 198.18.0.1     # once; copy the planner's
#                                                                    # files to the other host
#   mmpc launch launch_configs/multihost/robot.yaml                  # on the robot's host
#   mmpc launch launch_configs/multihost/planner.yaml                # on the planner's host
#
# Another address: --set router.endpoint=tls/<ip>:7447 (the router certificate must name it).
include: ../realtime.yaml
description: "two hosts, robot side (router, plant, estimator, logger), mTLS + ACL"
security:
  certs_dir: ~/.config/mmpc/certs
router: {mode: start, endpoint: "tls/198.18.0.1:7447"}
nodes:
  planner: {enabled: false}  # on the other host
  plant:
    after: [logger, estimator]
