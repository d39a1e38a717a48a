"""The simulated world: PyBullet physics and lidar, the run recorder, the navigation environment."""

# How a world casts its scan (rlnav.sim.world.World): in closed form against its boxes, or by PyBullet's
# rayTestBatch; importable without PyBullet, for the commands' options
LIDAR_MODELS = ("analytic", "pybullet")
