"""``dqn`` and ``qlearning``: the agents' learned policies (rlnav/agent/policy.py) behind the plugin
interface. Thin on purpose: the encoding, the network and the action scaling live in ``rlnav.agent``;
the safety layer, the goal checker and the rest are the core's. The default model is
``models/<agent>_default.rlnav`` when it exists. A model of the other agent, or one that does not fit
the robot profile or the scan, is refused with the loader's message (:class:`ModelError`, a ValueError).
"""

from __future__ import annotations

from pathlib import Path

from rlnav.control.core import LocalPlanner

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"


class _LearnedPlanner(LocalPlanner):
    agent = ""
    DEFAULTS = {}
    model_source = None

    def configure(self, profile, params=None):
        super().configure(profile, params)
        from rlnav.agent.policy import load_policy       # numpy only, loaded with the plugin
        src = self.model_source
        if src is None:
            src = MODELS_DIR / f"{self.agent}_default.rlnav"
            if not src.exists():
                raise ValueError(f"{self.name}: no model given (--model PATH) and no default {src}")
        self.policy = load_policy(src, profile=profile, expect_agent=self.agent)
        self.model_name = str(src) if not isinstance(src, (bytes, bytearray, memoryview)) else "<bytes>"
        self.plan = None

    def set_plan(self, points, goals):
        super().set_plan(points, goals)
        self.policy.reset(self.plan, self.goals)

    def reset(self):
        if getattr(self, "plan", None) is not None:
            self.policy.reset(self.plan, self.goals)

    def load_model(self, data) -> None:
        """New weights from the trainer (same agent, encoding, actions, network), else ModelError."""
        self.policy.update(data)

    def compute_velocity(self, pose, velocity, scan):
        return self.policy.command(pose=pose, vel=velocity, scan=scan)


class DQNPlanner(_LearnedPlanner):
    name = agent = "dqn"


class QLearningPlanner(_LearnedPlanner):
    name = agent = "qlearning"
