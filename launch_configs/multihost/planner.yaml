# Two hosts, the planner's side: the NMPC alone, a client of the robot's router over TLS with
# mutual authentication (certificate `planner`: the only identity the router lets publish
# `cmd`). Start robot.yaml on the robot's host first; see it for the certificates.
#
#   mmpc launch launch_configs/multihost/planner.yaml
include: ../realtime.yaml
description: "two hosts, planner side (planner), mTLS + ACL"
security:
  certs_dir: ~/.config/mmpc/certs
router: {mode: external, endpoint: "tls/198.18.0.1:7447", ready_timeout_s: 30}
stop_on_event: [converged, gave_up]
nodes:
  logger: {enabled: false}     # on the robot's host
  estimator: {enabled: false}
  plant: {enabled: false}
  planner:
    after: []
    restart: on-failure        # a planner that dies comes back; the plant's watchdog covers the gap
    max_restarts: 3
