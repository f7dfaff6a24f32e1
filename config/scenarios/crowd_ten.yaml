# A crowd of ten movers mixing every motion law around a 24 m path.
name: crowd_ten
duration_s: 60.0          # [s]
ts: 0.2                   # [s]
seed: 3                   # default seed (drives the random walkers)
uav:
  start: [0.0, 0.0, 2.0]  # [m]
  goal: [24.0, 0.0, 2.0]  # [m]
  radius: 0.3             # [m]
  goal_tolerance_m: 0.3   # [m]
obstacles:
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: circle
      center: [4.0, 0.0, 2.0]
      radius: 1.5
      speed: 0.7
      phase: 0.0
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: circle
      center: [9.0, 1.0, 2.5]
      radius: 2.0
      speed: -0.9
      phase: 1.0
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: figure8
      center: [13.0, 0.0, 2.0]
      size: [1.0, 2.5]
      period: 18.0
      phase: 0.5
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: figure8
      center: [19.0, -1.0, 1.5]
      size: [2.0, 1.5]
      period: 14.0
      phase: 2.0
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: linear
      start: [6.5, -4.0, 2.0]
      velocity: [0.0, 0.8, 0.1]
      bounds: [[6.0, -4.0, 1.0], [7.0, 4.0, 3.0]]
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: linear
      start: [16.0, 4.0, 2.0]
      velocity: [0.2, -0.7, 0.0]
      bounds: [[15.0, -4.0, 1.0], [17.0, 4.0, 3.0]]
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: waypoints
      points: [[11.0, -3.0, 2.0], [11.0, 3.0, 2.0], [12.0, 3.0, 1.5]]
      speed: 0.6
      loop: true
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: random
      start: [21.0, 2.0, 2.0]
      speed: 0.6
      bounds: [[18.0, -4.0, 2.0], [23.0, 4.0, 2.0]]
      turn_rate_std: 0.5
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: random
      start: [3.0, -2.0, 2.0]
      speed: 0.5
      bounds: [[1.0, -4.0, 2.0], [6.0, 4.0, 2.0]]
      turn_rate_std: 0.8
  - shape: sphere
    radius: 0.4           # [m]
    motion:
      type: static
      position: [22.0, -1.5, 2.0]
