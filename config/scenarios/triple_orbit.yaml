# Three drones orbiting one point (an inspection target) 120 degrees apart, on a 2.5 m circle
# that the route crosses 24 m out of 34 m: the swept disc is never free for long, so the timing
# of the crossing is not chosen by the scenario. The LiDAR (20 m) sees the orbit from about
# x = 4 m, so the tracks are ~8 s old (Koopman active) when the UAV reaches it. The light gusty
# wind makes the seeds differ (they also draw the LiDAR noise).
name: triple_orbit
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
      type: circle
      center: [24.0, 0.0, 2.0]    # [m]
      radius: 2.5                 # [m]
      speed: 1.8                  # [m/s], counter-clockwise: period 8.7 s
      phase: 0.0                  # [rad]
  - shape: sphere
    radius: 0.5
    motion:
      type: circle
      center: [24.0, 0.0, 2.0]
      radius: 2.5
      speed: 1.8
      phase: 2.0943951023931953  # [rad] 2 pi / 3
  - shape: sphere
    radius: 0.5
    motion:
      type: circle
      center: [24.0, 0.0, 2.0]
      radius: 2.5
      speed: 1.8
      phase: 4.1887902047863905  # [rad] 4 pi / 3
wind:
  mean: [0.0, 0.3, 0.0]   # [m/s] light cross wind
  gust_std: 0.3           # [m/s]
