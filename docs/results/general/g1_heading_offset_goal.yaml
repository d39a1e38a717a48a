name: g1_heading_offset_goal
description: "Held-out check. Start heading 0.9 rad, a fixed (1,3,1) box at (0.5, 0.5), goal (5, 1)."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, 0.0, 0.9]}
goals: [[5.0, 1.0]]
obstacles:
  - {size: [1.0, 3.0, 1.0], position: [0.5, 0.5]}
runs: 5
time_limit: 120.0
