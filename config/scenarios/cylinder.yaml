# A vertical cylinder (a walking person) standing on the ground and pacing across the path,
# plus a static pole: the only scenario where obstacles are not spheres.
name: cylinder
duration_s: 30.0          # [s]
ts: 0.2                   # [s]
uav:
  start: [0.0, 0.0, 1.5]  # [m]
  goal: [16.0, 0.0, 1.5]  # [m]
  radius: 0.3             # [m]
  goal_tolerance_m: 0.3   # [m]
obstacles:
  - shape: cylinder
    radius: 0.3           # [m]
    height: 1.8           # [m], base on the ground (motion z = 0)
    motion:
      type: waypoints
      points: [[7.0, -3.0, 0.0], [7.0, 3.0, 0.0]]  # [m]
      speed: 0.8          # [m/s]
      loop: true
  - shape: cylinder
    radius: 0.15          # [m]
    height: 4.0           # [m]
    motion:
      type: static
      position: [11.0, 0.5, 0.0]   # [m]
