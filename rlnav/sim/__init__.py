"""The simulated world: PyBullet physics and lidar, the run recorder, the navigation environment."""
