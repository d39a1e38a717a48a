name: g4_toward_fast
description: "Held-out check. A (1.5,2,1) box at x in [2,7] on the path moving toward the robot along x at 0.2 m/s, then between x=1 and x=7; goal (10, 0.5)."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, 0.0, 0.0]}
goals: [[10.0, 0.5]]
obstacles:
  - size: [1.5, 2.0, 1.0]
    position: [[2.0, 7.0], 0.0]
    motion: {axis: x, range: [1.0, 7.0], speed: 0.2, first: toward}
runs: 5
time_limit: 150.0
