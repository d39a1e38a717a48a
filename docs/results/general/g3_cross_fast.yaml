name: g3_cross_fast
description: "Held-out check. A (0.8,2.5,1) box at x=2 crossing the path along y between -3 and 3 at 0.4 m/s (drawn anywhere); goal (8, 0)."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, 0.0, 0.0]}
goals: [[8.0, 0.0]]
obstacles:
  - size: [0.8, 2.5, 1.0]
    position: [2.0, [-3.0, 3.0]]
    motion: {axis: y, range: [-3.0, 3.0], speed: 0.4}
runs: 5
time_limit: 120.0
