name: two_box_cross
description: two boxes, one crossing the path along y, one fixed off to the side; start heading 0.5; other goal
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, 0.5, 0.5]}
goals: [[6.0, -1.0]]
obstacles:
  - size: [0.6, 2.0, 1.0]
    position: [0.0, [-2.0, 2.0]]
    motion: {axis: y, range: [-2.5, 2.5], speed: 0.3}
  - {size: [1.5, 0.8, 1.0], position: [3.0, -0.4]}
runs: 3
time_limit: 100.0
