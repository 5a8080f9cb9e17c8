# Two robots on one network: mm0 runs Table 1's scenario 3, mm1 scenario 5, each with its own
# plant, estimator and planner (keys mmpc/mm0/... and mmpc/mm1/...: a node's `robot`), one
# logger recording both (its `robots`: topics /mm0/<name> and /mm1/<name> in the file). The run
# ends once each robot's planner has said `converged` or `gave_up` (stop_on_event, per robot).
#   mmpc launch launch_configs/two_robots.yaml
#   mmpc goal --robot mm1 0.5 0.3 0.9 0 pi/2 0        # a goal to one robot, by name
#   mmpc report runs/two_robots.mcap                  # one row a robot
# The settings the planners and the plants share are written once, as anchors, as in common.yaml.
description: "two robots: mm0 on Table 1 scenario 3, mm1 on scenario 5"
robot: mm0
timing: lockstep
seed: 1
stop_on_event: [converged, gave_up]
duration_s: 1800
router: {mode: start, endpoint: tcp/127.0.0.1:7447}
shutdown: {sigint_timeout_s: 10, sigterm_timeout_s: 3}
nodes:
  logger:
    params:
      out: runs/two_robots.mcap
      robots: [mm0, mm1]
  planner0:
    node: planner
    robot: mm0
    scenario: 3
    after: [logger]
    restart: on-failure           # as common.yaml (README, "Faults")
    max_restarts: 3
    params: &planner
      nmpc:
        tau_s: &tau_s 0.15
        horizon: 5
        ee_box_lower_m: &ee_box_lower_m [-3.0, -3.0, 0.4]
        ee_box_upper_m: &ee_box_upper_m [3.0, 3.0, 1.43]
        eps_manipulability: &eps_manipulability 1.0e-6
        # the paper's OCP: with the arm kept off the chassis, scenarios 3 and 5 of the paper's
        # geometry need more than 180 s (README, "The robot's body"); this file shows two
        # robots, not collision avoidance (the plants still count the contacts)
        collision_avoidance: false
      convergence: {position_threshold_m: 0.5e-3, orientation_threshold: 2.5e-6, hold_s: 1.0}
  estimator0:
    node: estimator
    robot: mm0
    scenario: 3
    after: [logger]
    restart: on-failure
    max_restarts: 3
    params: &estimator
      noise: &sensor_noise        # as common.yaml: motion-capture-grade fixes (see there)
        fix_position_std_m: 1.0e-3
        fix_yaw_std_rad: 8.7e-4
        wheel_speed_rel_std: 0.01
        slip_position_std_m_sqrt_s: 1.0e-5
        slip_yaw_std_rad_sqrt_s: 1.0e-5
  plant0:
    node: plant
    robot: mm0
    scenario: 3
    after: [logger, planner0, estimator0]
    params: &plant
      tau_s: *tau_s
      ee_box_lower_m: *ee_box_lower_m
      ee_box_upper_m: *ee_box_upper_m
      manipulability_min: *eps_manipulability
      noise: *sensor_noise
      stop_after_s: 180.0
  planner1: {node: planner, robot: mm1, scenario: 5, after: [logger], restart: on-failure, max_restarts: 3,
             params: *planner}
  estimator1: {node: estimator, robot: mm1, scenario: 5, after: [logger], restart: on-failure, max_restarts: 3,
               params: *estimator}
  plant1: {node: plant, robot: mm1, scenario: 5, after: [logger, planner1, estimator1], params: *plant}
