# The paper's mission with two more movers (five in all): the cycle benchmark's load case of
# five tracks (python -m koopman_nav.bench.cycle --scenario config/benchmarks/five_movers.yaml).
name: five_movers
duration_s: 40.0          # [s] mission time limit
ts: 0.2                   # [s] control period of the nodes
seed: 7                   # default seed; the command line may override it
uav:
  start: [0.0, 0.0, 2.0]  # [m] ENU map
  goal: [20.0, 0.0, 2.0]  # [m]
  radius: 0.3             # [m] safety radius R of the UAV
  goal_tolerance_m: 0.3   # [m]
obstacles:
  - shape: sphere
    radius: 0.5           # [m]
    motion:
      type: circle
      center: [6.0, 0.0, 2.0]   # [m]
      radius: 1.5               # [m]
      speed: 0.6                # [m/s], counter-clockwise
      phase: 0.0                # [rad]
  - shape: sphere
    radius: 0.5
    motion:
      type: figure8
      center: [11.0, 0.0, 2.0]
      size: [1.0, 2.0]          # [m] half-extents along x and y
      period: 16.0              # [s]
      phase: 0.0
  - shape: sphere
    radius: 0.5
    motion:
      type: linear
      start: [15.5, -3.0, 2.0]
      velocity: [0.0, 0.5, 0.0] # [m/s]
      bounds: [[15.0, -3.0, 1.0], [16.0, 3.0, 3.0]]  # [m] reflects at them
  - shape: sphere
    radius: 0.5
    motion:
      type: linear
      start: [8.5, 3.0, 2.0]
      velocity: [0.0, -0.6, 0.0] # [m/s]
      bounds: [[8.0, -3.0, 1.0], [9.0, 3.0, 3.0]]
  - shape: sphere
    radius: 0.4
    motion:
      type: circle
      center: [13.5, 0.0, 2.0]
      radius: 1.2
      speed: 0.5
      phase: 3.14
lidar:
  range_m: 20.0           # [m] paper: 20 m
  noise_std_m: 0.01       # [m] paper: sigma = 0.01 m
