name: train_far
description: "Training (default configuration's mixed stage). A fixed (1,3,1) box drawn far along the path (x in [2,6], y in [-1.5,1.5]), met at full speed; the goal 1.5 to 9 m behind it (x in [8,11.5], y in [-2,2]); start heading in [-1.2,1.2] rad."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, [-0.5, 0.5], [-1.2, 1.2]]}
goals: [[[8.0, 11.5], [-2.0, 2.0]]]
goal_tolerance: 0.2
global_planner: straight
replan: false                 # the paper's kind: the global path stays fixed
obstacles:
  - {size: [1.0, 3.0, 1.0], position: [[2.0, 6.0], [-1.5, 1.5]]}
runs: 1
time_limit: 80.0
