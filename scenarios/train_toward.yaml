name: train_toward
description: "Training (default configuration's mixed stage). A (1,3,1) box drawn on or near the path (x in [-1,6], y in [-0.5,0.5]) that first moves toward the robot along x at 0.15 m/s, then back and forth between x=-1 and x=6; the goal behind its range (x in [8.5,11.5], y in [-1.5,1.5]); start heading in [-1.2,1.2] rad."
world: {bounds: [[-6.0, -6.0], [14.0, 6.0]], walls: []}
robot: {start: [-3.9, [-0.5, 0.5], [-1.2, 1.2]]}
goals: [[[8.5, 11.5], [-1.5, 1.5]]]
goal_tolerance: 0.2
global_planner: straight
replan: false                 # the paper's kind: the global path stays fixed
obstacles:
  - size: [1.0, 3.0, 1.0]
    position: [[-1.0, 6.0], [-0.5, 0.5]]
    motion: {axis: x, range: [-1.0, 6.0], speed: 0.15, first: toward}
runs: 1
time_limit: 80.0
