name: warehouse
description: "A 16 x 10 m warehouse: three rows of shelves, each in two racks with a cross aisle between them, so four aisles run east-west and one north-south. Up to eight robots share it (rlnav up --robots N --world scenarios/warehouse.yaml): two pass each other in the first aisle, then one robot in the third, one in the second, one more in the third (the two pass), one in the fourth, and last two that meet head-on in the narrow cross aisle (from the fourth aisle to the first and back). Each shuttles to the far end of its aisle; the others are its only moving obstacles. Alone (rlnav sim, rlnav eval) a robot drives robot0's part."
world:
  bounds: [[0.0, 0.0], [16.0, 10.0]]
  walls:
    # the outer walls
    - {size: [16.0, 0.2, 1.0], position: [8.0, 0.0]}
    - {size: [16.0, 0.2, 1.0], position: [8.0, 10.0]}
    - {size: [0.2, 10.0, 1.0], position: [0.0, 5.0]}
    - {size: [0.2, 10.0, 1.0], position: [16.0, 5.0]}
    # the racks: 0.6 m deep, 4.4 m long, the cross aisle at x 7.4 to 8.6
    - {size: [4.4, 0.6, 2.0], position: [5.2, 2.5]}
    - {size: [4.4, 0.6, 2.0], position: [10.8, 2.5]}
    - {size: [4.4, 0.6, 2.0], position: [5.2, 5.0]}
    - {size: [4.4, 0.6, 2.0], position: [10.8, 5.0]}
    - {size: [4.4, 0.6, 2.0], position: [5.2, 7.5]}
    - {size: [4.4, 0.6, 2.0], position: [10.8, 7.5]}
robots:
  - {robot: {start: [0.8, 1.2, 0.0]}, goals: [[14.2, 1.2]]}            # aisle 1, eastbound
  - {robot: {start: [15.2, 1.7, 3.1416]}, goals: [[1.8, 1.7]]}         # aisle 1, westbound
  - {robot: {start: [0.8, 6.0, 0.0]}, goals: [[14.2, 6.0]]}            # aisle 3, eastbound
  - {robot: {start: [0.8, 3.75, 0.0]}, goals: [[14.2, 3.75]]}          # aisle 2, eastbound
  - {robot: {start: [15.2, 6.5, 3.1416]}, goals: [[1.8, 6.5]]}         # aisle 3, westbound
  - {robot: {start: [15.2, 8.6, 3.1416]}, goals: [[1.8, 8.6]]}         # aisle 4, westbound
  - {robot: {start: [6.5, 9.5, 0.0]}, goals: [[6.5, 0.5]]}             # aisle 4, south through the cross aisle, aisle 1
  - {robot: {start: [9.5, 0.5, 3.1416]}, goals: [[9.5, 9.5]]}          # aisle 1, north through the cross aisle, aisle 4
goal_tolerance: 0.3
global_planner: navfn
runs: 2
time_limit: 120.0
