name: g5_big_box
description: "Held-out check. A larger fixed box (1.5,4,1) at x=3, y in [-1,1]; goal (9, 0)."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, 0.0, 0.0]}
goals: [[9.0, 0.0]]
obstacles:
  - {size: [1.5, 4.0, 1.0], position: [3.0, [-1.0, 1.0]]}
runs: 5
time_limit: 120.0
