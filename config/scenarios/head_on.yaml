# A sphere flying straight at the UAV along its path: the head-on crossing.
name: head_on
duration_s: 25.0          # [s]
ts: 0.2                   # [s]
uav:
  start: [0.0, 0.0, 2.0]  # [m]
  goal: [20.0, 0.0, 2.0]  # [m]
  radius: 0.3             # [m]
  goal_tolerance_m: 0.3   # [m]
obstacles:
  - shape: sphere
    radius: 0.6           # [m]
    motion:
      type: linear
      start: [20.0, 0.0, 2.0]      # [m]
      velocity: [-1.0, 0.0, 0.0]   # [m/s] toward the UAV
