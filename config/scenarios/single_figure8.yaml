# One sphere on a figure eight across the path (the paper's infinity-shaped case, Fig. 4).
name: single_figure8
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
      type: figure8
      center: [8.0, 0.0, 2.0]   # [m]
      size: [1.5, 2.5]          # [m] half-extents along x and y
      period: 20.0              # [s]
      phase: 0.0                # [rad]
