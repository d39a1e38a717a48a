name: g6_two_static
description: "Held-out check. Two fixed (1,2,1) boxes, at (0, -0.6) and (5, 0.8); goal (10, 0)."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, 0.0, 0.0]}
goals: [[10.0, 0.0]]
obstacles:
  - {size: [1.0, 2.0, 1.0], position: [0.0, -0.6]}
  - {size: [1.0, 2.0, 1.0], position: [5.0, 0.8]}
runs: 5
time_limit: 120.0
