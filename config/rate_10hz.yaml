# ts = 0.1 s: 10 Hz control, a 20 Hz LiDAR. An overlay of config/koopman_nav.yaml: only what
# changes. ROS 2 takes both files (`--params-file config/koopman_nav.yaml --params-file
# config/rate_10hz.yaml`, the later one wins); the launcher and the evaluator take one file,
# merged by `python -m koopman_nav.parameters config/koopman_nav.yaml config/rate_10hz.yaml >
# merged.yaml`. Fly it with a scenario at the same ts (config/scenarios/
# paper_three_movers_10hz.yaml); `python -m koopman_nav.bench.cycle --rate-10hz` does both.
# The horizon stays H = 15 steps (1.5 s): 30 steps (3 s, the paper's span) doubled the QP and
# flew closer (0.39 m against 0.74 m minimum clearance on the paper mission, docs/profile.md).
# The predictor's sample-counted options (delay lags, windows) keep their values.
simulator:
  ros__parameters:
    lidar:
      rate_hz: 20.0                 # [Hz] two scans per control period
koopman_mpc:
  ros__parameters:
    prediction:
      ts: 0.1                       # [s] the tracks' sampling period
    mpc:
      ts: 0.1                       # [s] the planner's period
obstacle_tracker:
  ros__parameters:
    publish_rate_hz: 10.0           # [Hz] the watchdog timer of the tracks
    tracking:
      ts: 0.1                       # [s] the grid of the track histories
