# The paper's infinity-shaped mover (Fig. 4), met late: a figure eight across the route 25 m
# out of 34 m, in LiDAR view (20 m) for ~9 s before the UAV reaches it. The light gusty wind
# makes the seeds differ (they also draw the LiDAR noise).
name: far_figure8
duration_s: 60.0          # [s]
ts: 0.2                   # [s]
uav:
  start: [0.0, 0.0, 2.0]  # [m]
  goal: [34.0, 0.0, 2.0]  # [m]
  radius: 0.3             # [m]
  goal_tolerance_m: 0.3   # [m]
obstacles:
  - shape: sphere
    radius: 0.5           # [m]
    motion:
      type: figure8
      center: [25.0, 0.0, 2.0]    # [m]
      size: [1.5, 2.5]            # [m] half-extents along x and y
      period: 18.0                # [s], peak speed 1.8 m/s
      phase: 0.0                  # [rad]
wind:
  mean: [0.0, 0.3, 0.0]   # [m/s] light cross wind
  gust_std: 0.3           # [m/s]
