# koopman_nav ROS 2 parameters: one file, one top-level key per node, each with ros__parameters
# (the nav2 layout). Nested groups become dotted parameter names (prediction.rank, ...).
# Units are given in the comments; the defaults are those of the code, and a test keeps the two
# equal. How the defaults were chosen, with the measured figures: README, "Prediction benchmark".
koopman_mpc:
  ros__parameters:
    goal: [20.0, 0.0, 2.0]          # [m] initial goal in map; /goal_pose moves it
    stale_input_s: 0.5              # [s] odometry or tracks older than this give a zero command
    plan_on_tracks: true            # plan as soon as new tracks arrive (the Ts timer: a watchdog)
    max_coordinate_m: 10000.0       # [m] an odometry position or goal beyond this on an axis is ignored
    max_speed_m_s: 50.0             # [m/s] faster odometry is implausible and ignored
    # The per-period pipeline (koopman_nav.pipeline.PipelineConfig).
    pipeline:
      predictor: koopman            # 'koopman', 'gp', 'constant_velocity' or 'static'
      feed: smoothed                # 'smoothed' (the tracks' SG history) or 'raw'
      uncertainty_margin: 0.5       # [-] x the predictor's calibrated radius per step, kept on top
    # Koopman obstacle predictor, one per tracked obstacle (koopman_nav.prediction.KoopmanConfig).
    # The preset fills these; every value given here overrides it, so to fly the paper's literal
    # pipeline set preset: paper and remove the keys marked [preset].
    prediction:
      preset: default               # 'default' (measured best) or 'paper'
      ts: 0.2                       # [s] sampling period of the obstacle tracks (Ts)
      koopman_period_s: 1.0         # [s] T_kappa, spacing of the history vectors (rounded to samples)
      history_vectors: 25           # [-] O, history vectors in the buffer (paper: 5..25) [preset]
      delay_lags: [0, 5, 10, 15, 20, 25, 30]  # [samples] delay embedding lags [preset]
      lifting: p                    # 'p', 'pv' or 'pva' lifting function [preset]
      constant_observable: true     # append the observable 1 [preset]
      snapshots: all                # 'all' (pairs at Ts), 'kappa' (paper) or 'strided' [preset]
      stride_samples: 0             # [samples] pair spacing of 'strided'; 0 = T_kappa / Ts
      max_eigen_phase_rad: 2.356194490192345  # [rad] 0.75 pi, alias guard [preset]
      max_growth_per_s: 1.1         # [1/s] largest growth factor of the fitted dynamics [preset]
      rank: 5                       # [-] truncation rank of the pseudo-inverse; 0 = full [preset]
      rcond: 1.0e-06                # [-] relative singular-value cut-off
      rollout: lifted               # 'lifted' (paper) or 'shift' [preset]
      savgol_window: 11             # [samples] Savitzky-Golay window; 0 = off [preset]
      savgol_polyorder: 3           # [-] Savitzky-Golay polynomial order [preset]
      select_lag_spacings: []       # [samples] lag spacings validated online [preset]
      select_savgol_windows: []     # [samples] smoothing windows validated [preset]
      select_ranks: []              # [-] truncation ranks validated; 0 = none [preset]
      select_constant_velocity: false  # validate constant velocity too, use it if better [preset]
      warmup_lags: [0, 3, 6]        # [samples] lags while the history is short [preset]
      warmup_ranks: [3, 5]          # [-] warm-up truncation ranks, first tried first [preset]
      warmup_min_samples: 12        # [samples] fewest for the warm-up fit; 0 = lags' own [preset]
      warmup_refit_every_sample: true  # refit each new sample during the warm-up
      min_fit_samples: 0            # [samples] fewest for a fit; 0 = from lags and lift
      validation_steps: 15          # [samples] horizon of the online validation
      validation_origins: 3         # [-] validation origins
      validation_min_samples: 27    # [samples] fewest before a validation origin to score it
      selection_period_s: 5.0       # [s] how often the online selection is repeated
      selection_margin: 0.05        # [-] relative gain another candidate needs to be chosen
      max_speed_m_s: 15.0           # [m/s] top speed of an obstacle; faster rollouts fall back
      fallback_window: 6            # [samples] line fit of the constant-velocity fallback
      max_gap_s: 1.0                # [s] a longer gap in a track restarts its history
      # Online mixture of the Koopman prediction with baseline experts, weighted per horizon
      # step by their forgotten squared errors (docs/prediction.md). Empty lists: Koopman alone.
      mixture_cv_windows: [6, 10]   # [samples] constant-velocity experts (line-fit windows) [preset]
      mixture_position_windows: [1, 3]  # [samples] constant-position experts (mean of w) [preset]
      mixture_damping_s: [1.0, 2.0, 4.0]  # [s] damped-velocity experts' time constants [preset]
      mixture_steps: 15             # [samples] horizon scored and weighted
      mixture_forgetting: 0.97      # [-] per-sample forgetting of the experts' squared errors
      mixture_sharpness: 5.0        # [-] eta of exp(-eta (mse / best mse - 1))
      mixture_floor_m: 0.001        # [m] error floor added in quadrature (rounding ties)
      mixture_replay_samples: 50    # [samples] single-shot forecast(): samples replayed
      # Calibrated radius per predicted step: conformal quantile of the newest residuals.
      coverage: 0.9                 # [-] target probability of the truth within the radius
      conformal_window: 50          # [-] newest residuals kept per step
      conformal_min_residuals: 10   # [-] fewest residuals for a step's own quantile
      radius_prior_speed_m_s: 2.0   # [m/s] radius growth before any residual (new track)
      noise_savgol_window: 7        # [samples] SG fit whose residual estimates the noise; 0 = off
      conformal_adaptation: 0.01    # [-] gamma of the adaptive quantile level; 0 = fixed level
      radius_noise_factor: 4.5      # [-] times the noise variance taken out of squared quantiles
    # Convex MPC planner (koopman_nav.mpc.MpcConfig); per-axis values are (x, y, z) in ENU.
    # How the weights and solver settings were chosen: python -m koopman_nav.bench.mpc.
    mpc:
      horizon_steps: 15             # [steps] H, prediction horizon (3 s at Ts)
      ts: 0.2                       # [s] sampling period Ts of the planner and the predictions
      backend: daqp                 # 'daqp' (active set, condensed QP), 'osqp' (ADMM) or 'cvxpy'
      max_obstacles: 10             # [-] M_max, obstacles one QP holds; the nearest are kept
      velocity_gain_per_s: [1.8, 1.8, 4.0]  # [1/s] K_vel of the vehicle's velocity loop (PX4)
      max_velocity_m_s: [2.0, 2.0, 1.0]     # [m/s] v_max, bounds velocities and commands
      max_acceleration_m_s2: [3.0, 3.0, 3.0]  # [m/s^2] a_max on K_vel (u - v) (PX4-like)
      position_weight: [1.0, 1.0, 1.0]      # [1/m^2] diagonal of Q
      terminal_weight: 5.0          # [-] weight of the last stage relative to the others
      input_rate_weight: [0.5, 0.5, 0.5]    # [s^2/m^2] diagonal of R on u_mu - u_{mu-1}
      uav_radius_m: 0.3             # [m] R, sphere enclosing the UAV
      safety_margin_m: 0.3          # [m] delta_i, default extra margin per obstacle
      altitude_floor: true          # soft floor on the UAV centre's z (exact L1 penalty)
      min_altitude_m: 0.5           # [m] z_min in map: UAV radius 0.3 + 0.2 (ground at z = 0)
      polytope: dodecahedron        # 'dodecahedron' (paper) or 'tangent'
      slack_weight: 1000.0          # [1/m] exact L1 penalty on obstacle-constraint violation
      slack_quadratic_weight: 5.0   # [1/m^2] added quadratic slack penalty (speeds up OSQP)
      slack_unit_m: 0.1             # [m] unit of the OSQP slack variables (conditioning only)
      max_reference_distance_m: 10.0  # [m] goal clipped to this distance from the UAV
      osqp_rho: 1.0                 # [-] OSQP initial ADMM step size
      eps_abs: 3.0e-04              # [-] OSQP absolute tolerance
      eps_rel: 3.0e-04              # [-] OSQP relative tolerance
      max_primal_residual_m: 8.0e-04  # [m] larger OSQP primal residual: continue at refine_eps
      refine_eps: 1.0e-04           # [-] OSQP tolerances of that continuation
      max_iter: 4000                # [-] OSQP iteration budget; beyond it the plan falls back
      time_limit_s: 1.0             # [s] OSQP wall-clock watchdog, far above its solves
      polishing: true               # OSQP solution polishing
      warm_start: true              # start from the previous solution shifted by one step
      cvxpy_solver: CLARABEL        # solver of the cvxpy backend: CLARABEL, OSQP or SCS
      command_latency_s: 0.05       # [s] command to velocity loop (the simulator UAV's), <= ts
      actuator_time_constant_s: 0.05  # [s] the vehicle's acceleration lag (the simulator UAV's)
      daqp_max_iter: 1000           # [-] DAQP iteration budget; beyond it the plan falls back
      daqp_primal_tol: 1.0e-06      # [m, m/s^2] DAQP's largest accepted constraint violation
simulator:
  ros__parameters:
    # base_link -> lidar (koopman_nav.extrinsics.SensorMount); the same in every node
    lidar_mount:
      translation_m: [0.0, 0.0, 0.0]  # [m] sensor origin in base_link (x forward, y left, z up)
      rpy_deg: [0.0, 0.0, 0.0]        # [deg] roll, pitch, yaw of the sensor on base_link
    # The simulated world (koopman_nav.nodes.simulator_node; core in koopman_nav.sim).
    # scenario YAML; '' = config/scenarios/paper_three_movers.yaml in share/koopman_nav
    # (in this checkout's config/ when the package is not installed)
    scenario: ''
    seed: -1                        # [-] seed of every random stream; -1 = the scenario's seed
    real_time_factor: 1.0           # [-] simulated seconds per wall-clock second (free-running)
    lockstep: false                 # advance one control period (ts) only once its command came
    lockstep_timeout_s: 1.0         # [s] wall time a lockstep period waits before stepping anyway
    wait_for_graph: true            # the world starts once perception, tracker and MPC listen
    start_timeout_s: 30.0           # [s] wall time the world waits for them at most
    settle_s: 2.0                   # [s] and this long after they are up (DDS endpoint matching)
    stale_command_s: 0.5            # [s] a command older than this makes the UAV hold position
    odom_rate_hz: 50.0              # [Hz] /uav/odom publishing rate (simulated time)
    physics_step_s: 0.01            # [s] world step of the free-running loop (UAV at uav rate)
    vehicle: sim                    # 'sim' (simulated UAV) or 'external' (UAV pose from /uav/odom,
                                    # flown by px4_bridge + PX4); external free-runs
    external_start_state: tracking  # external: the world starts at this /px4_bridge/state
    vehicle_timeout_s: 1.0          # [s] external: no /uav/odom this long ends as vehicle_lost
    max_catch_up_s: 0.5             # [s] free-running: most simulated time one tick catches up
    exit_on_mission_end: false      # exit once the final outcome is out (the launch then ends)
    exit_delay_s: 1.0               # [s] the final outcome stays latched this long before
    publish_tf: true                # /tf map -> base_link -> lidar (when tf2_ros is installed)
    # PX4-like UAV model (koopman_nav.sim.UavSimConfig); PX4 parameter names in brackets.
    uav:
      k_vel_xy_per_s: 1.8           # [1/s] horizontal velocity gain (MPC_XY_VEL_P_ACC)
      k_vel_z_per_s: 4.0            # [1/s] vertical velocity gain (MPC_Z_VEL_P_ACC)
      max_velocity_xy_m_s: 12.0     # [m/s] (MPC_XY_VEL_MAX)
      max_velocity_up_m_s: 3.0      # [m/s] (MPC_Z_VEL_MAX_UP)
      max_velocity_down_m_s: 1.5    # [m/s] (MPC_Z_VEL_MAX_DN)
      max_acceleration_xy_m_s2: 5.0   # [m/s^2] (MPC_ACC_HOR_MAX)
      max_acceleration_up_m_s2: 4.0   # [m/s^2] (MPC_ACC_UP_MAX)
      max_acceleration_down_m_s2: 3.0  # [m/s^2] (MPC_ACC_DOWN_MAX)
      max_tilt_deg: 45.0            # [deg] (MPC_TILTMAX_AIR)
      hold_gain_xy_per_s: 0.95      # [1/s] position hold after a stale command (MPC_XY_P)
      hold_gain_z_per_s: 1.0        # [1/s] (MPC_Z_P)
      command_latency_s: 0.05       # [s] command to velocity-loop delay
      actuator_time_constant_s: 0.05  # [s] first-order lag of the acceleration; 0 = none
      physics_rate_hz: 200.0        # [Hz] integration rate of the UAV (>= 100)
      wind_drag_per_s: 0.25         # [1/s] wind acceleration per unit wind velocity
      gust_time_constant_s: 2.0     # [s] correlation time of the gusts
      gravity_m_s2: 9.8             # [m/s^2]
    # LiDAR defaults; a scenario's lidar: section overrides them (koopman_nav.sim.LidarSpec).
    lidar:
      range_m: 20.0                 # [m] (paper: 20 m)
      channels: 16                  # [-] beams
      vertical_fov_deg: [-15.0, 15.0]  # [deg] lowest and highest beam
      horizontal_samples: 1800      # [-] azimuth samples per revolution
      rate_hz: 5.0                  # [Hz] revolutions per second (scan rate)
      noise_std_m: 0.01             # [m] Gaussian range noise (paper: 0.01 m)
      self_points: 0                # [-] airframe returns per scan (perception drops them)
perception_module:
  ros__parameters:
    # base_link -> lidar (koopman_nav.extrinsics.SensorMount); the same in every node
    lidar_mount:
      translation_m: [0.0, 0.0, 0.0]  # [m] sensor origin in base_link (x forward, y left, z up)
      rpy_deg: [0.0, 0.0, 0.0]        # [deg] roll, pitch, yaw of the sensor on base_link
    # LiDAR perception (koopman_nav.nodes.perception_node; core koopman_nav.perception.detect).
    # How the defaults were chosen: python -m koopman_nav.bench.perception.
    max_pose_age_s: 0.1             # [s] largest |odometry stamp - scan stamp| of the pose used
    lidar_frame: lidar              # clouds in another frame_id are rejected
    max_points: 300000              # [-] larger clouds are thinned evenly to this many points
    perception:
      self_filter_shape: sphere     # 'sphere' or 'box' around the sensor: the airframe's returns
      self_filter_radius_m: 0.5     # [m] radius of the 'sphere' self filter (sensor frame)
      self_filter_half_extents_m: [0.4, 0.4, 0.2]  # [m] half sizes x y z of the 'box' filter
      ground_distance_threshold_m: 0.1  # [m] RANSAC inlier distance; on or under it is ground
      ground_ransac_iterations: 50  # [-] RANSAC iterations (open3d segment_plane)
      ground_ransac_max_points: 2000  # [-] points the plane is fitted on (even stride)
      ground_max_tilt_deg: 30.0     # [deg] steeper planes are not ground (walls)
      ground_min_inliers: 50        # [-] fewer inliers: no ground in view, nothing dropped
      ground_min_clearance_m: 0.2   # [m] the ground lies at least this far below the sensor
      ransac_seed: 0                # [-] seed of open3d's RANSAC (reproducible detections)
      voxel_size_m: 0.1             # [m] voxel edge of the downsampling before clustering
      voxel_max_points: 1000        # [-] downsample only above this many points
      cluster_eps_m: 0.7            # [m] DBSCAN radius; spans the LiDAR ring gap (0.35 m at 10 m)
      cluster_min_neighbours: 3     # [-] DBSCAN core-point neighbours
      min_cluster_points: 5         # [-] smaller clusters are dropped
      centre_estimator: sphere_fit  # 'sphere_fit' (measured better) or 'centroid' (paper)
      sphere_fit_min_points: 8      # [-] smaller clusters skip the sphere fit (circle fit next)
      sphere_fit_max_rms_m: 0.05    # [m] worse fits fall back (circle fit, then centroid)
      sphere_fit_max_radius_m: 3.0  # [m] larger fitted radii fall back
      sphere_fit_max_condition: 10000.0  # [-] worse-conditioned fits (arcs) fall back
obstacle_tracker:
  ros__parameters:
    # base_link -> lidar (koopman_nav.extrinsics.SensorMount); the same in every node
    lidar_mount:
      translation_m: [0.0, 0.0, 0.0]  # [m] sensor origin in base_link (x forward, y left, z up)
      rpy_deg: [0.0, 0.0, 0.0]        # [deg] roll, pitch, yaw of the sensor on base_link
    # Obstacle tracker (koopman_nav.nodes.tracker_node; core koopman_nav.tracking.Tracker).
    publish_rate_hz: 5.0            # [Hz] timer: republishes when no tracks for 1.5 periods
    publish_on_detections: true     # publish the tracks as soon as detections are fed
    max_pose_age_s: 0.1             # [s] largest |odometry stamp - detections stamp| of the pose
    max_future_s: 0.5               # [s] detections stamped further ahead of the clock: rejected
    detections_timeout_s: 1.0       # [s] no detections this long: tracks withheld (MPC holds)
    tracking:
      ts: 0.2                       # [s] Ts, sampling period of the track histories
      gate_m: 1.0                   # [m] association gate around the predicted position
      gate_growth_m_s: 1.0          # [m/s] the gate widens this much per second unseen
      confirm_hits: 3               # [-] consecutive hits that confirm a tentative track
      delete_after_s: 1.0           # [s] a track missed this long while in view is deleted
      unseen_delete_after_s: 4.0    # [s] ... and one out of the LiDAR's view coasts this long
      hidden_radius_growth_m_s: 0.5  # [m/s] radius growth of a track out of view, per second
      sensor_vertical_fov_deg: [-15.0, 15.0]  # [deg] LiDAR beams (simulator lidar.vertical_fov)
      sensor_min_range_m: 0.5       # [m] closer is self-filtered (perception self_filter_radius)
      sensor_max_range_m: 20.0      # [m] LiDAR range (simulator lidar.range_m)
      occlusion_hides: true         # a missed track behind a nearer detection is hidden too
      merge_hides: false            # a cluster of 2+ tracks updates none: they coast, hidden
      merge_min_excess_m: 0.2       # [m] ... when larger than each of them by more than this
      reid_window_s: 8.0            # [s] a lost track can be resumed this long (0 = off)
      reid_gate_m: 1.5              # [m] re-identification gate around its predicted position
      reid_gate_growth_m_s: 0.5     # [m/s] the gate widens this much per second since seen
      reid_radius_tolerance_m: 0.5  # [m] largest radius change of a re-identified detection
      reid_velocity_horizon_s: 1.0  # [s] a lost track's velocity is kept this long, then held
      suppress_fragments: false     # a detection overlapping a track hit this scan starts none
      history_length: 151           # [samples] history buffer (30 s: the Koopman window)
      savgol_window: 11             # [samples] Savitzky-Golay window of the history
      savgol_polyorder: 2           # [-] Savitzky-Golay polynomial order
      velocity_window: 3            # [samples] span of the velocity difference
      radius_window: 10             # [samples] the radius is the median of this many
px4_bridge:
  ros__parameters:
    # MAVLink bridge to PX4 (koopman_nav.nodes.px4_bridge_node; core koopman_nav.mavlink).
    # How to fly PX4 SITL with it, the states and the safety notes: docs/px4.md.
    goal: [20.0, 0.0, 2.0]          # [m] initial goal in map (ENU); /goal_pose moves it
    update_rate_hz: 50.0            # [Hz] bridge step: read MAVLink, state machine, send
    bridge:
      connection: udpin:127.0.0.1:14540  # pymavlink link; PX4 SITL sends 14580 -> 14540
      baud_rate: 921600             # [baud] serial links only (PX4 TELEM2)
      system_id: 255                # [-] our MAVLink system id (ground-station range)
      component_id: 190             # [-] our component id (MAV_COMP_ID_MISSIONPLANNER)
      target_system: 0              # [-] the vehicle's system id; 0 = first autopilot heard
      target_component: 0           # [-] the vehicle's component id; 0 = its heartbeat's
      heartbeat_period_s: 1.0       # [s] our HEARTBEAT period; also the reconnect period
      heartbeat_timeout_s: 5.0      # [s] no vehicle HEARTBEAT this long: link_lost
      setpoint_rate_hz: 20.0        # [Hz] velocity setpoint stream (PX4 needs > 2 Hz)
      command_timeout_s: 0.5        # [s] watchdog: older /cmd_vel gives a position hold
      hold_below_speed_m_s: 0.01    # [m/s] slower /cmd_vel (the planner's hold): position hold
      offboard_warmup_s: 1.5        # [s] stream before requesting OFFBOARD (PX4: > 1 s)
      ack_timeout_s: 1.0            # [s] wait for a COMMAND_ACK (and pause after a refusal)
      command_retries: 3            # [-] resends of a refused or unanswered command
      mode_confirm_timeout_s: 3.0   # [s] accepted mode/arm must show in the HEARTBEAT by then
      takeoff_altitude_m: 2.0       # [m] take-off altitude in map (the launcher: scenario start z)
      takeoff_speed_m_s: 1.0        # [m/s] climb rate of the take-off's position setpoint
      takeoff_tolerance_m: 0.2      # [m] take-off ends this far below its altitude
      max_velocity_m_s: [2.0, 2.0, 1.0]  # [m/s] per-axis bound (ENU x y z) of every setpoint
      local_origin_m: [0.0, 0.0, 0.0]  # [m] PX4's local origin in map (ENU); map = local + this
      goal_tolerance_m: 0.25        # [m] 'at the goal': tracking -> hover (scenarios: 0.3)
      hover_before_land_s: 2.0      # [s] hover at the goal before landing
      land_at_goal: false           # land (MAV_CMD_NAV_LAND) after the hover at the goal
      arm_timeout_s: 30.0           # [s] retry arming while PX4 answers TEMPORARILY_REJECTED
      arm_retry_max_s: 4.0          # [s] longest pause between two arm requests (doubling)
      on_exit: hold                 # PX4 mode left at exit in flight: hold (AUTO.LOITER) | land
      exit_timeout_s: 4.0           # [s] wait at exit for PX4 to confirm that mode
      yaw_mode: initial             # heading: initial (at arming) | fixed (yaw_deg) | velocity
      yaw_deg: 0.0                  # [deg] the fixed heading in map (REP-103: 0 = east, CCW)
      yaw_min_speed_m_s: 0.3        # [m/s] velocity mode: slower commands keep the heading
      vehicle_parameters: [COM_OF_LOSS_T, COM_OBL_RC_ACT, NAV_DLL_ACT, COM_DISARM_PRFLT]  # read and logged
