name: train_two
description: "Training (default configuration's mixed stage). Two smaller fixed boxes, (0.6,1.6,1) at x in [-1,2], y in [-1.5,1.5] and (1.2,1.0,1) at x in [3.5,6.5], y in [-1.5,1.5]; the goal x in [8,11.5], y in [-2,2]; start heading in [-1.2,1.2] rad."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, [-0.5, 0.5], [-1.2, 1.2]]}
goals: [[[8.0, 11.5], [-2.0, 2.0]]]
goal_tolerance: 0.2
global_planner: straight
replan: false                 # the paper's kind: the global path stays fixed
obstacles:
  - {size: [0.6, 1.6, 1.0], position: [[-1.0, 2.0], [-1.5, 1.5]]}
  - {size: [1.2, 1.0, 1.0], position: [[3.5, 6.5], [-1.5, 1.5]]}
runs: 1
time_limit: 80.0
