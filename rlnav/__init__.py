"""rlnav: a reinforcement-learning local planner for mobile robots, networked over Zenoh.

This package holds what every service shares (the Zenoh session, key expressions, message codecs,
scenario files, robot profiles, geometry); the services themselves live in ``services/``.
"""

__version__ = "0.1.0"
PROTOCOL_VERSION = 1
