name: train_near
description: "Training (default configuration's mixed stage). A fixed (1,3,1) box drawn near the start (x in [-1,1], y in [-2,2]); the goal drawn 0.3 to 8 m behind its far side (x in [1.8,7], y in [-1.5,1.5]), so goals just behind a box are common; start heading drawn in [-1.2,1.2] rad. Widens train_stage2 (box x in [-0.5,0.5], goal x in [2,6], heading 0)."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, [-0.5, 0.5], [-1.2, 1.2]]}
goals: [[[1.8, 7.0], [-1.5, 1.5]]]
goal_tolerance: 0.2
global_planner: straight
replan: false                 # the paper's kind: the global path stays fixed
obstacles:
  - {size: [1.0, 3.0, 1.0], position: [[-1.0, 1.0], [-2.0, 2.0]]}
runs: 1
time_limit: 80.0
