# A 40 m route with three periodic movers spread along it (a circle, a figure eight, a circle
# turning the other way): the nearest is met after ~5 s, the farthest is in LiDAR view (20 m)
# for ~10 s before the UAV meets it, so the later encounters happen with long track histories.
# The light gusty wind makes the seeds differ (they also draw the LiDAR noise).
name: long_crossings
duration_s: 70.0          # [s]
ts: 0.2                   # [s]
uav:
  start: [0.0, 0.0, 2.0]  # [m]
  goal: [40.0, 0.0, 2.0]  # [m]
  radius: 0.3             # [m]
  goal_tolerance_m: 0.3   # [m]
obstacles:
  - shape: sphere
    radius: 0.5           # [m]
    motion:
      type: circle
      center: [12.0, 0.0, 2.0]    # [m]
      radius: 2.0                 # [m]
      speed: 1.2                  # [m/s], period 10.5 s
      phase: 1.0                  # [rad]
  - shape: sphere
    radius: 0.5
    motion:
      type: figure8
      center: [24.0, 0.0, 2.0]
      size: [1.5, 2.0]            # [m] half-extents along x and y
      period: 18.0                # [s], peak speed 1.5 m/s
      phase: 0.0
  - shape: sphere
    radius: 0.5
    motion:
      type: circle
      center: [34.0, 0.0, 2.0]
      radius: 2.5
      speed: -1.6                 # [m/s], clockwise: period 9.8 s
      phase: 0.0
wind:
  mean: [0.0, 0.3, 0.0]   # [m/s] light cross wind
  gust_std: 0.3           # [m/s]
