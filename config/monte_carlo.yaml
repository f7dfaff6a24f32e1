# Random missions of the Monte Carlo benchmark (koopman_nav.bench.monte_carlo.GeneratorConfig).
# Mission i of seed S is drawn from numpy's generator seeded with [S, i]: it does not depend on
# --count, --jobs or the machine. Ranges are [low, high], drawn uniformly.
generator:
  distance_m: [20.0, 30.0]          # [m] start to goal, on a random heading
  start_xy_m: [-5.0, 5.0]           # [m] start x and y
  altitude_m: [1.5, 3.0]            # [m] start and goal z
  movers: [3, 10]                   # [-] spherical movers per mission (inclusive)
  mover_radius_m: [0.3, 0.8]        # [m]
  mover_speed_m_s: [0.3, 2.0]       # [m/s]
  laws: [linear, circle, figure8, random, waypoints]  # motion laws, drawn with equal weight
  crossing_fraction: [0.2, 0.8]     # [-] where along the start-goal line a mover crosses it
  crossing_height_m: [-0.5, 0.5]    # [m] crossing height relative to the line
  crossing_time_jitter_s: [-2.0, 2.0]  # [s] mover at the crossing this far from the UAV
  uav_nominal_speed_m_s: 1.6        # [m/s] assumed UAV speed that times the crossings
  circle_radius_m: [1.5, 4.0]       # [m]
  figure8_half_extent_m: [1.0, 3.0] # [m] a and b
  linear_overshoot_s: [3.0, 8.0]    # [s] a linear mover runs this long past the line, bounces
  waypoint_leg_m: [3.0, 8.0]        # [m] length of the legs after the crossing
  random_box_half_m: [3.0, 5.0]     # [m] half size of the random walker's bounds (XY)
  random_turn_rate_std: [0.2, 0.8]  # [rad/s]
  keep_clear_m: 2.0                 # [m] no mover surface this close to the start or the goal
  path_margin_m: 0.3                # [m] "crosses": centre within radius + UAV radius + this
  duration_per_metre_s: 2.0         # [s] mission time limit per metre of start-goal distance
  duration_extra_s: 10.0            # [s] plus this
  ts: 0.2                           # [s] control period (the planner's mpc.ts)
  uav_radius_m: 0.3                 # [m]
  goal_tolerance_m: 0.3             # [m]
  check_step_s: 0.2                 # [s] time grid of the crossing and keep-clear checks
  max_redraws: 50                   # [-] redraws of a mover that fails the checks
runner:
  # [s] wall-clock limit of one mission run; only a hung run (a bug) reaches it: a normal one
  # takes seconds. The one wall-clock setting of the benchmark, and it decides no outcome of a
  # run that finishes.
  mission_timeout_s: 900.0
  # [s] solver budget of the benchmark's runs: mpc.time_limit_s lifted far above any solve, so
  # only the iteration budget (mpc.max_iter) ends one and the outcomes do not depend on load
  # (--solver-budget keeps the parameter file's).
  solver_time_limit_s: 10.0
