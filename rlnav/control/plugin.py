"""The local planner plugin interface (Nav2's ``nav2_core::Controller``) and what plugins share.

A plugin is configured once, with the robot's profile, its typed parameters and, for a learned one,
its model; then it is given plans and asked for a velocity every control period. Everything around
that (goal and progress checkers, recovery, smoother, safety layer) is the core's
(:mod:`rlnav.control.core`), so a plugin never has to be trusted with the robot's safety.

Plugins are chosen by name from :data:`PLUGINS`. Adding one: a :class:`LocalPlanner` subclass with
its ``Params`` dataclass and ``compute_velocity``, in its own module here, and a line in the registry.
"""

from __future__ import annotations

import abc
import importlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import ClassVar

import numpy as np

from rlnav.geometry import closest_point_on_path, path_length, point_at_arclength
from rlnav.messages import Scan
from rlnav.profile import RobotProfile

# name -> "module:class"; loaded on demand so a numpy-only plugin never imports torch.
PLUGINS: dict[str, str] = {
    "dqn": "rlnav.control.learned:DQNPlanner",
    "qlearning": "rlnav.control.learned:QLearningPlanner",
    "dwa": "rlnav.control.dwa:DWAPlanner",
    "teb": "rlnav.control.teb:TEBPlanner",
}


def typed_params(cls, given, owner: str):
    """``given`` (None, a mapping of names to values, or a ``cls``) as a ``cls``, the defaults filled
    in. An unknown name, or a value of another type than the default's, is refused with ValueError."""
    if given is None or isinstance(given, cls):
        return given or cls()
    if not isinstance(given, Mapping):
        raise ValueError(f"{owner}: parameters must be a mapping, not {type(given).__name__}")
    base = cls()
    known = sorted(f.name for f in fields(cls))
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise ValueError(f"{owner}: unknown parameter(s) {unknown}; known: {', '.join(known) or 'none'}")
    values = {}
    for name, v in given.items():
        default = getattr(base, name)
        if isinstance(default, bool):
            ok = isinstance(v, bool)
        elif isinstance(default, int):
            ok = isinstance(v, int) and not isinstance(v, bool)
        else:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            v = float(v) if ok else v
        if not ok:
            raise ValueError(f"{owner}: parameter {name!r} must be a {type(default).__name__}, not {v!r}")
        values[name] = v
    return replace(base, **values)


@dataclass(frozen=True)
class NoParams:
    """The parameters of a plugin that has none."""


class LocalPlanner(abc.ABC):
    """A local planner plugin. The core calls :meth:`configure` once, then :meth:`set_plan` for each
    plan (and each goal reached along it), :meth:`reset` after a recovery, and
    :meth:`compute_velocity` every control period; :meth:`load_model` with new weights."""
    name: ClassVar[str]
    Params: ClassVar[type] = NoParams          # the plugin's parameter dataclass

    def configure(self, profile: RobotProfile, params=None, model=None) -> None:
        """``params``: a mapping of the plugin's parameters or a ``Params``; ``model``: a learned plugin's
        model (a path or the file's bytes; None for its default). ValueError when either does not fit."""
        if model is not None:
            raise ValueError(f"plugin {self.name!r} takes no model")
        self.profile = profile
        self.params = typed_params(self.Params, params, self.name)
        self.plan: np.ndarray | None = None
        self.goals: list[tuple[float, float]] = []
        self.reset()

    def set_plan(self, points, goals) -> None:
        """The global plan to follow and the goals along it that are still to be reached, in order."""
        self.plan = np.asarray(points, dtype=float).reshape(-1, 2)
        self.goals = [tuple(map(float, g)) for g in goals]

    def reset(self) -> None:
        """Forget what was kept between decisions (a new plan, the end of a recovery)."""

    @abc.abstractmethod
    def compute_velocity(self, pose, velocity, scan: Scan) -> tuple[float, float]:
        """(v, w) for the robot at ``pose`` (x, y, yaw) moving at ``velocity`` (v, w), seeing ``scan``."""

    def local_plan(self):
        """The poses (N, >= 2: x, y[, yaw]) the plugin last planned to drive through, None if it keeps none."""
        return None

    def load_model(self, data) -> None:
        """New weights while running; ValueError for a plugin without a model, or weights that do not
        fit the running one (which then stays)."""
        raise ValueError(f"plugin {self.name!r} takes no model")


def make_plugin(name: str, profile: RobotProfile, params=None, model=None) -> LocalPlanner:
    if name not in PLUGINS:
        raise ValueError(f"unknown planner plugin {name!r}; known: {', '.join(PLUGINS)}")
    module, cls = PLUGINS[name].split(":")
    plugin = getattr(importlib.import_module(module), cls)()
    plugin.configure(profile, params, model)
    return plugin


# ---------------------------------------------------------------- what plugins share


def scan_points_robot(scan: Scan, max_range: float | None = None) -> np.ndarray:
    """Returns of a scan as (P, 2) points in the robot frame (beams with no return dropped)."""
    r = np.asarray(scan.ranges, dtype=np.float64)
    ok = np.isfinite(r) & (r < scan.range_max) & (r >= scan.range_min)
    if max_range is not None:
        ok &= r <= max_range
    a = scan.angles()[ok]
    r = r[ok]
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def scan_points_world(scan: Scan, pose, max_range: float | None = None) -> np.ndarray:
    return robot_to_world(scan_points_robot(scan, max_range), pose)


def robot_to_world(p: np.ndarray, pose) -> np.ndarray:
    """(P, 2) points in the frame of a robot at ``pose`` (x, y, yaw), in the world's."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1]])


def carrot(plan: np.ndarray, pose, lookahead: float, goal=None) -> tuple[np.ndarray, float, float]:
    """The point ``lookahead`` metres along the plan past the robot's closest point (pure-pursuit
    carrot), never past ``goal`` (the next goal not yet reached, so an intermediate goal is not cut);
    also the arc length of that closest point and the arc length where the carrot must stop."""
    _, _, s, _ = closest_point_on_path(plan, pose[:2])
    end = path_length(plan) if goal is None else goal_arclength(plan, goal)
    return point_at_arclength(plan, min(s + lookahead, end)), s, end


def goal_arclength(plan: np.ndarray, goal) -> float:
    """Arc length along the plan of the point closest to ``goal``."""
    return closest_point_on_path(plan, goal)[2]
