# The parts every launch file of launch_configs/ shares (each scenario_N.yaml includes this file
# and adds its scenario). Keys: see `mmpc launch --help` and nodes/runtime/launch_file.py.
#
# Settings the planner and the plant must agree on are written ONCE, here, as YAML anchors on
# the NMPC's settings (&tau_s, &ee_box_lower_m, &ee_box_upper_m, &eps_manipulability) and
# the estimator's sensor noise (&sensor_noise), referenced (*name) in the plant's parameters:
# the plant's constraint monitor checks the box and the singularity threshold the NMPC
# imposes, it steps the control period the NMPC assumes, and it draws the noise the filter
# expects. To change one, change it here. A file that overrides one of them on top of this
# must override both sides (`mmpc scenarios` refuses a graph whose planner and plant disagree,
# and tests/test_scenarios_launch.py checks every shipped file).
robot: mm0
timing: lockstep            # realtime | lockstep (lockstep: one state, one command; deterministic)
seed: 1                     # sensor noise (plant); same seed + lockstep -> the same streams
stop_on_event: [converged, gave_up]  # the goal reached, or the planner gave up on it (nodes/planner/
                            # README.md: progress supervision); at its time limit (stop_after_s) the
                            # plant ends by itself (exit 0, event `finished`), which ends the run
duration_s: 1800            # wall-clock safety net; the simulated-time limit is plant.stop_after_s
router: {mode: start, endpoint: tcp/127.0.0.1:7447}
shutdown: {sigint_timeout_s: 10, sigterm_timeout_s: 3}
nodes:
  logger:                   # first, so that the file holds the run from its first sample
    params:
      out: runs             # one file a run: runs/run_<YYYYmmdd-HHMMSS>.mcap
  planner:                  # builds its solver before it declares itself up
    after: [logger]
    restart: on-failure     # a planner that dies comes back; the plant's watchdog stops the robot meanwhile
    max_restarts: 3         # (README, "Faults"; tests/test_faults_process.py runs this file)
    params:
      nmpc:                 # the paper's Section 4 (mmpc.nmpc.config.NmpcConfig for every key)
        tau_s: &tau_s 0.15
        horizon: 5
        ee_box_lower_m: &ee_box_lower_m [-3.0, -3.0, 0.4]
        ee_box_upper_m: &ee_box_upper_m [3.0, 3.0, 1.43]
        eps_manipulability: &eps_manipulability 1.0e-6
        # the arm kept off the chassis, the floor, itself and the obstacles (issue 13); false is
        # the paper's OCP, which reaches all eight Table 1 goals by passing the arm through the
        # chassis (the plant counts the contacts): README, "The robot's body"
        collision_avoidance: true
      convergence:          # the goal is reached when both errors stay below these for hold_s
        # on the planner's feedback (the estimator's pose), half the paper's 1 mm and a quarter
        # of its E^theta 1e-5 (half the angle): the plant's true error, which the table and the
        # tests judge against the paper's thresholds, differs from it by the estimator's error
        position_threshold_m: 0.5e-3
        orientation_threshold: 2.5e-6     # E^theta = 3 - tr(R R_r^T), eq. (17)
        hold_s: 1.0
  estimator:
    after: [logger]
    restart: on-failure     # the same; meanwhile the planner sends nothing (its state ages past 2 tau)
    max_restarts: 3
    restart_backoff_s: 1.0
    params:
      # The sensors (the plant draws its noise with these numbers, the filter weighs with them:
      # mmpc.estimator.params.SensorNoise). Table 1's thresholds (1 mm, E^theta 1e-5) are below
      # what the nodes' default localisation can resolve: with 1 cm fixes at 10 Hz the base pose
      # is known to 1 cm / sqrt(N) after N fixes at best (0.7 mm per axis after 20 s), and with
      # the default slip model (1 mm after 1 s) the filter stays at about 1.7 mm. So the
      # scenarios use a motion-capture-grade localisation, 1 mm and 0.05 deg, and a slip model
      # of 0.01 mm after 1 s (the plant simulates no slip). To run with other sensors, change
      # them here (or set the same keys under nodes.estimator.params.noise and
      # nodes.plant.params.noise: `mmpc scenarios` refuses a graph where the two differ).
      noise: &sensor_noise
        fix_position_std_m: 1.0e-3
        fix_yaw_std_rad: 8.7e-4           # 0.05 deg
        wheel_speed_rel_std: 0.01
        slip_position_std_m_sqrt_s: 1.0e-5
        slip_yaw_std_rad_sqrt_s: 1.0e-5
  plant:                    # last: in lockstep it waits for the estimator and the planner anyway
    after: [logger, planner, estimator]
    params:
      tau_s: *tau_s
      ee_box_lower_m: *ee_box_lower_m
      ee_box_upper_m: *ee_box_upper_m
      manipulability_min: *eps_manipulability
      noise: *sensor_noise
      stop_after_s: 180.0   # simulated time limit of a run (the issue's 180 s)
  viewer:                   # the live view in Foxglove (ws://127.0.0.1:8765): --set nodes.viewer.enabled=true
    enabled: false
    params: {host: 127.0.0.1, port: 8765}
