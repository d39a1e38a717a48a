"""rlnav: a reinforcement-learning local planner for mobile robots, networked over Zenoh.

This package holds what every service shares (the Zenoh session, key expressions, message codecs,
scenario files, robot profiles, geometry); the services themselves live in ``services/``.

``import rlnav`` registers the Gymnasium env ``rlnav/Navigation-v0`` (rlnav/sim/env.py) with
Gymnasium, when Gymnasium is or gets imported: Gymnasium 1.x reads no plugin entry points, and
importing it here would cost every rlnav process (the CLI, each service) a fifth of a second.
"""

import importlib.abc
import importlib.util
import sys

__version__ = "0.1.0"
PROTOCOL_VERSION = 1
GYM_ENV_ID = "rlnav/Navigation-v0"


def register_gym_env(gym) -> None:
    """Register ``rlnav/Navigation-v0`` with the ``gymnasium`` module ``gym`` (once); the env's module
    loads at ``gym.make``."""
    if GYM_ENV_ID not in gym.registry:
        gym.register(id=GYM_ENV_ID, entry_point="rlnav.sim.env:NavigationEnv")


class _RegisterWhenGymnasiumLoads(importlib.abc.MetaPathFinder):
    """Finds nothing itself: it wraps the loading of ``gymnasium`` so the env is registered right after."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            exec_module = spec.loader.exec_module

            def exec_and_register(module):
                exec_module(module)
                register_gym_env(module)
            spec.loader.exec_module = exec_and_register
        return spec


if "gymnasium" in sys.modules:
    register_gym_env(sys.modules["gymnasium"])
else:
    sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())
