name: g2_diagonal_far
description: "Held-out check. Start (-4,-2), goal (11, 2): a long diagonal path; a fixed (1,3,1) box at x=3 with y in [-0.8,0.4] on it."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-4.0, -2.0, 0.0]}
goals: [[11.0, 2.0]]
obstacles:
  - {size: [1.0, 3.0, 1.0], position: [3.0, [-0.8, 0.4]]}
runs: 5
time_limit: 150.0
