name: g7_heading_sideways
description: "Held-out check. Start heading -1.5 rad (sideways to the path), a fixed (1,3,1) box at (1, y in [-1,1]), goal (6, 0)."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, 0.0, -1.5]}
goals: [[6.0, 0.0]]
obstacles:
  - {size: [1.0, 3.0, 1.0], position: [1.0, [-1.0, 1.0]]}
runs: 5
time_limit: 120.0
