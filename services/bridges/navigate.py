"""Goals through an action (ROS 1's move_base, free of ROS and Zenoh): the global path the bridge makes
itself when nothing on the robot publishes one, as move_base does with its global planner.

- With a map on ``/map`` (nav_msgs/OccupancyGrid, from map_server or SLAM): navfn on its occupied
  cells inflated by the robot's radius (:mod:`rlnav.global_planner`), in the map's frame. A start or a
  goal off the map, or no way between them, is a :class:`~rlnav.global_planner.NoPathError`.
- Without one: the straight line, in the goal's frame; the planner's replanning on its costmap takes
  it around what the scan sees.

Unknown cells are free space, as rlnav's map files and a costmap with ``track_unknown_space: false``.
"""

from __future__ import annotations

import math

import numpy as np

from rlnav import global_planner
from rlnav.mapfile import OccupancyMap
from rlnav.scenario import Wall
from services.bridges.core import BridgeCore, MappingError, norm_frame

OCCUPIED = 65          # an OccupancyGrid cell above this is a wall (map_server's occupied_thresh 0.65)
MAX_MAP_CELLS = 4000 * 4000
MIN_MAP_RESOLUTION = 1e-3   # m; a finer cell is corrupt: the inflation's rings (radius / resolution) never end


def occupancy_map(msg, default_frame: str = "map") -> tuple[str, OccupancyMap]:
    """nav_msgs/OccupancyGrid (ROS 1 or ROS 2) -> its frame (``default_frame`` where it has none) and
    an :class:`OccupancyMap`."""
    info = msg.info
    w, h, res = int(info.width), int(info.height), float(info.resolution)
    if not (w > 0 and h > 0 and w * h <= MAX_MAP_CELLS and math.isfinite(res) and res >= MIN_MAP_RESOLUTION):
        raise MappingError(f"map of {w} x {h} cells at {res} m is not a valid map")
    d = msg.data
    data = np.frombuffer(d, dtype=np.int8) if isinstance(d, (bytes, bytearray)) else np.asarray(d, dtype=np.int8)
    if data.size != w * h:
        raise MappingError(f"map data holds {data.size} cells, {w} x {h} needs {w * h}")
    o = info.origin
    vals = (o.position.x, o.position.y, o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w)
    if not all(math.isfinite(float(v)) for v in vals):
        raise MappingError("map origin is not finite")
    yaw = math.atan2(2.0 * (o.orientation.w * o.orientation.z + o.orientation.x * o.orientation.y),
                     1.0 - 2.0 * (o.orientation.y ** 2 + o.orientation.z ** 2))
    # rows run along y, each row along x: the grid's [i, j] is (x, y)
    occupied = np.ascontiguousarray((data.reshape(h, w) > OCCUPIED).T)
    frame = norm_frame(msg.header.frame_id) or norm_frame(default_frame)
    return frame, OccupancyMap(occupied=occupied, resolution=res,
                               origin=(float(o.position.x), float(o.position.y), yaw))


def grid_of(m: OccupancyMap, inflation: float) -> global_planner.GridMap:
    """The map's walls inflated by ``inflation`` as the global planner's grid."""
    bounds = m.bounds()
    if abs(m.origin[2]) > 1e-9:    # a rotated map: its cells as boxes, each placed with its yaw
        walls = [Wall(size=size, position=pos, yaw=yaw) for size, pos, yaw in m.boxes()]
        return global_planner.GridMap(bounds, walls, inflation)
    grid = global_planner.GridMap(bounds, [], 0.0, resolution=m.resolution)
    occ = m.occupied[:grid.nx, :grid.ny]
    grown = occ | (global_planner.proximity(occ, m.resolution, inflation) > 0)
    grid.occ[:occ.shape[0], :occ.shape[1]] = grown
    return grid


class GoalPlanner:
    """The bridge's own global planner: navfn on the latest map, else the straight line."""

    def __init__(self, core: BridgeCore):
        self.core = core
        self.map_frame: str | None = None
        self.map: OccupancyMap | None = None
        self.grid: global_planner.GridMap | None = None

    def set_map(self, msg) -> None:
        frame, m = occupancy_map(msg, self.core.cfg.map_frame)
        self.core.mapper.to_odom(frame, np.zeros((1, 2)))   # refuse now a frame we can never map
        self.grid = grid_of(m, self.core.cfg.profile.radius)
        self.map_frame, self.map = frame, m

    def plan(self, goal_frame: str, gx: float, gy: float) -> tuple[str, np.ndarray]:
        """``(frame, points)`` from the robot's latest odometry to the goal (given in ``goal_frame``).
        MappingError without odometry or a transform; NoPathError where no path is found."""
        odom = self.core.odom
        if odom is None:
            raise MappingError("no odometry yet: the robot's position is unknown")
        mapper = self.core.mapper
        frame = self.map_frame if self.grid is not None else goal_frame
        goal = mapper.from_odom(frame, mapper.to_odom(goal_frame, np.array([[gx, gy]])))[0]
        start = mapper.from_odom(frame, np.array([[odom.x, odom.y]]))[0]
        if self.grid is None:
            return frame, global_planner.straight([start, goal])
        (x0, y0), (x1, y1) = self.map.bounds()
        for what, p in (("start", start), ("goal", goal)):
            if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
                raise global_planner.NoPathError(f"the {what} ({p[0]:.3g}, {p[1]:.3g}) is off the map")
        return frame, global_planner.plan_on_grid(self.grid, [start, goal])
