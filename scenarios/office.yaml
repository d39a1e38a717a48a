name: office
description: "A building from a ROS map_server map (maps/office.yaml and its PGM, as map_saver writes them): three rooms south of a corridor and three north of it, 0.9 m doors, a desk and a cupboard; the occupied cells are the walls. From the south-west room to the north-east one."
world: {map: maps/office.yaml}
robot: {start: [1.0, 1.9, 1.5708]}
goals: [[7.2, 5.2]]
goal_tolerance: 0.2
global_planner: navfn
runs: 2
time_limit: 120.0
