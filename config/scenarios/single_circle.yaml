# One sphere on a circle across the path (the paper's circular prediction case, Fig. 4).
name: single_circle
duration_s: 30.0          # [s]
ts: 0.2                   # [s]
uav:
  start: [0.0, 0.0, 2.0]  # [m]
  goal: [16.0, 0.0, 2.0]  # [m]
  radius: 0.3             # [m]
  goal_tolerance_m: 0.3   # [m]
obstacles:
  - shape: sphere
    radius: 0.5           # [m]
    motion:
      type: circle
      center: [8.0, 0.0, 2.0]   # [m]
      radius: 2.0               # [m]
      speed: 0.8                # [m/s]
      phase: -1.5707963267948966  # [rad] starts on the path's right
