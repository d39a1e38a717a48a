name: train_cross
description: "Training (default configuration's mixed stage). A (1,3,1) box at x in [-0.5,4] that sweeps across the path along y between -2.5 and 2.5 at 0.25 m/s, drawn anywhere in that range; the goal x in [6,11], y in [-1.5,1.5]; start heading in [-1.2,1.2] rad."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, [-0.5, 0.5], [-1.2, 1.2]]}
goals: [[[6.0, 11.0], [-1.5, 1.5]]]
goal_tolerance: 0.2
global_planner: straight
replan: false                 # the paper's kind: the global path stays fixed
obstacles:
  - size: [1.0, 3.0, 1.0]
    position: [[-0.5, 4.0], [-2.5, 2.5]]
    motion: {axis: y, range: [-2.5, 2.5], speed: 0.25}
runs: 1
time_limit: 80.0
