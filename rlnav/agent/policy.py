"""The learned local policy as the planner runs it: a model file in, (v, w) out. numpy only.

Interface (stable; the planner's ``dqn`` and ``qlearning`` plugins wrap it)::

    from rlnav.agent.policy import load_policy, ModelError
    from rlnav.profile import get_profile

    policy = load_policy("models/dqn_default.rlnav",             # a path (.rlnav or its .onnx export), the file's bytes, or a ModelFile
                         profile=get_profile("turtlebot3_burger"),  # the robot driven (default: the model's)
                         expect_agent="dqn")                      # optional: refuse a qlearning model
    policy.reset(plan, goals)             # plan: (N, 2) float array, the global path in the odom frame;
                                          # goals: [(x, y), ...] in order, or None for the plan's end
    v, w = policy.command(pose=(x, y, yaw), vel=(v, w), scan=scan)   # scan: rlnav.messages.Scan

- ``load_policy`` raises :class:`ModelError` (a ``ValueError``) with a clear message for a file that is
  unreadable, truncated, altered, of another format version, internally inconsistent (layer shapes
  against the encoding and action count), of the wrong agent (``expect_agent``), or whose actions
  cannot be scaled onto ``profile``. Nothing is half-loaded: the policy exists only if all checks pass.
- ``command`` returns one of the model's actions scaled to the profile (see rlnav/agent/actions.py),
  as Python floats; it raises :class:`ModelError` on a scan that does not cover every sector of the
  encoding (e.g. a 270-degree lidar under a 12-sector model), checked once per scan geometry.
  It does no safety checking: the planner's safety layer owns that.
- ``policy.last`` after each ``command``: ``{"state": [...], "q": [...] | None, "action": int,
  "known_state": bool}`` (``known_state`` is False when a Q-table has never seen the state: it then acts
  as in the nearest state it has seen, by L1 distance over the bin indices, preferring states of the
  same angle and path-distance bins).
- ``policy.agent`` ("dqn" | "qlearning"), ``policy.model`` (the :class:`~rlnav.agent.model.ModelFile`),
  ``policy.actions`` ((n, 2) scaled (v, w)), ``policy.describe()`` (a human summary of the model),
  ``policy.goal_index`` (the goal it is steering for; it advances within ``goal_tolerance`` of a goal,
  a keyword of ``reset``, default 0.2 m), ``policy.update(source)`` (new weights of the same shape
  from the trainer's ``rlnav/trainer/weights`` bytes; on refusal the old weights stay).

The control period the model was trained at is ``policy.model.dt`` (0.1 s): call ``command`` at it.
"""

from __future__ import annotations

import math

import numpy as np

from rlnav.agent.encoding import Encoder, sector_of
from rlnav.agent.model import ModelError, ModelFile, read_file
from rlnav.agent.onnx_model import OnnxQNet, from_onnx, looks_like_onnx
from rlnav.profile import RobotProfile

__all__ = ["LearnedPolicy", "ModelError", "load_policy"]


def read_model(source) -> ModelFile:
    """A :class:`ModelFile` from a path or bytes (an ``.rlnav`` file, or its ONNX export: see
    rlnav/agent/onnx_model.py), or a :class:`ModelFile`, checked."""
    if isinstance(source, ModelFile):
        return source.validate()
    if isinstance(source, (bytes, bytearray, memoryview)):
        data, where = bytes(source), "model"
    else:
        data, where = read_file(source), str(source)
    if not looks_like_onnx(data):
        return ModelFile.from_bytes(data, where)
    try:
        return from_onnx(data)
    except ModelError as e:
        raise ModelError(f"{where}: {e}") from None
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        raise ModelError(f"{where}: malformed rlnav metadata in the ONNX model ({type(e).__name__}: {e})") from None


def load_policy(source, profile: RobotProfile | None = None, expect_agent: str | None = None) -> "LearnedPolicy":
    """A :class:`LearnedPolicy` from a model path, its bytes, or a :class:`ModelFile`."""
    model = read_model(source)
    if expect_agent is not None and model.agent != expect_agent:
        raise ModelError(f"model is a {model.agent} model, the {expect_agent} planner needs a {expect_agent} one")
    return LearnedPolicy(model, profile)


class LearnedPolicy:
    def __init__(self, model: ModelFile, profile: RobotProfile | None = None):
        self.profile = profile or model.profile
        k = model.actions.scale_for(self.profile)
        if not k > 0:
            raise ModelError(f"robot profile {self.profile.name!r} cannot drive any action of the "
                             f"{model.actions.name!r} set (max_v {self.profile.max_v}, max_w {self.profile.max_w})")
        self.encoder = Encoder(model.encoding, dt=model.dt)
        self._install(model)
        self.actions = model.actions.scaled(self.profile)
        self._commands = [(float(v), float(w)) for v, w in self.actions]
        self._last: tuple | None = None
        self._checked: tuple | None = None

    def _install(self, model: ModelFile) -> None:
        self.model = model
        self.agent = model.agent
        if model.agent == "dqn":
            self._q = OnnxQNet(model.onnx, Encoder(model.encoding).scale) if model.onnx else model.qnet()
            self._table = None
        else:
            self._q = None
            self._table = {bytes(k.tobytes()): i for i, k in enumerate(model.qkeys)}
            # the nearest-state fallback searches the states of the same angle and path-distance bins first
            self._groups: dict[bytes, np.ndarray] = {}
            if len(model.qkeys):
                head = np.ascontiguousarray(model.qkeys[:, :2])
                order = np.lexsort((head[:, 1], head[:, 0]))
                _, first = np.unique(head[order], axis=0, return_index=True)
                for rows in np.split(order, first[1:]):
                    self._groups[head[rows[0]].tobytes()] = rows

    # ------------------------------------------------------------ interface

    def reset(self, plan, goals=None, goal_tolerance: float = 0.2) -> None:
        self.encoder.reset(plan, goals, goal_tolerance)

    def replace_plan(self, plan) -> None:
        """Another path to the same goals (a replan)."""
        self.encoder.replace_plan(plan)

    @property
    def goal_index(self) -> int:
        return self.encoder.goal_index

    def command(self, pose, vel, scan) -> tuple[float, float]:
        self._check_scan(scan)
        state = self.encoder.encode(pose, vel, scan)
        a, q, known = self.act(state)
        self._last = (state, q, a, known)
        return self._commands[a]

    @property
    def last(self) -> dict:
        """The last decision (see the module docstring), made into lists when asked for, not each step."""
        if self._last is None:
            return {}
        state, q, a, known = self._last
        return {"state": state.tolist(), "q": None if q is None else q.tolist(), "action": a, "known_state": known}

    def act(self, state: np.ndarray) -> tuple[int, np.ndarray | None, bool]:
        """Greedy action of an encoded state: (index, Q-values, state known)."""
        if self._q is not None:
            q = self._q(state)
            return int(q.argmax()), q, True
        key = self.encoder.key(state)
        i = self._table.get(key)
        known = i is not None
        if not known:
            if not len(self.model.qkeys):
                return 0, None, False
            # a state the table never saw: act as in the nearest one it did (L1 over the bin indices),
            # among those with the same angle and path-distance bins when there are any
            k = np.frombuffer(key, dtype=np.int16)
            rows = self._groups.get(k[:2].tobytes())
            keys = self.model.qkeys if rows is None else self.model.qkeys[rows]
            j = int(np.argmin(np.abs(keys - k).sum(axis=1, dtype=np.int32)))
            i = j if rows is None else int(rows[j])
        q = self.model.qvalues[i]
        return int(np.argmax(q)), q, known

    def update(self, source) -> None:
        """New weights (same agent, encoding, actions and network) from bytes, a path or a ModelFile."""
        m = read_model(source)
        old = self.model
        if (m.agent, m.encoding, m.actions.table) != (old.agent, old.encoding, old.actions.table) or \
                (m.network.to_dict() if m.network else None) != (old.network.to_dict() if old.network else None):
            raise ModelError("new weights do not match the running model (agent, encoding, actions or network)")
        self._install(m)

    def describe(self) -> str:
        return self.model.describe() + f"\nrobot       {self.profile.name}: actions scaled by " \
                                       f"{self.model.actions.scale_for(self.profile):.3g}"

    # ------------------------------------------------------------ checks

    def _check_scan(self, scan) -> None:
        key = (float(scan.angle_min), float(scan.angle_increment), len(scan.ranges))
        if key == self._checked:
            return
        n = self.model.encoding.sectors
        covered = set(sector_of(scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges)), n).tolist())
        span = abs(scan.angle_increment) * len(scan.ranges)
        if len(covered) < n or span < 2 * math.pi - 2 * abs(scan.angle_increment) - 1e-6:
            raise ModelError(f"the scan covers {math.degrees(span):.0f} degrees ({len(covered)} of {n} sectors); "
                             f"the model's state needs a full 360-degree lidar")
        self._checked = key
