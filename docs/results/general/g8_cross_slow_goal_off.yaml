name: g8_cross_slow_goal_off
description: "Held-out check. A (1,3,1) box at x=4 crossing along y between -2 and 2 at 0.1 m/s, drawn anywhere; goal off the axis at (7, -1.5)."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, 0.0, 0.0]}
goals: [[7.0, -1.5]]
obstacles:
  - size: [1.0, 3.0, 1.0]
    position: [4.0, [-2.0, 2.0]]
    motion: {axis: y, range: [-2.0, 2.0], speed: 0.1}
runs: 5
time_limit: 120.0
