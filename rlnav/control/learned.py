"""``dqn`` and ``qlearning``: the agents' learned policies (rlnav/agent/policy.py) behind the plugin
interface. Thin on purpose: the encoding, the network and the action scaling live in ``rlnav.agent``;
the safety layer, the goal checker and the rest are the core's. The default model is
``models/<agent>_default.rlnav`` when it exists. A model of the other agent, or one that does not fit
the robot profile or the scan, is refused with the loader's message (:class:`ModelError`, a ValueError).
"""

from __future__ import annotations

from rlnav.control.plugin import LocalPlanner
from rlnav.resources import MODELS_DIR


class _LearnedPlanner(LocalPlanner):
    agent = ""

    def configure(self, profile, params=None, model=None) -> None:
        """``model``: a path, the file's bytes or a loaded model file; None for the default model."""
        from rlnav.agent.policy import load_policy       # numpy only, loaded with the plugin
        if model is None:
            model = MODELS_DIR / f"{self.agent}_default.rlnav"
            if not model.exists():
                raise ValueError(f"{self.name}: no model given (--model PATH) and no default {model}")
        self.policy = load_policy(model, profile=profile, expect_agent=self.agent)
        super().configure(profile, params)

    def set_plan(self, points, goals) -> None:
        replan = self.plan is not None and [tuple(map(float, g)) for g in goals] == self.goals
        super().set_plan(points, goals)
        if replan:          # another path to the same goals: the state's memory (motion) carries on
            self.policy.replace_plan(self.plan)
        else:
            self.policy.reset(self.plan, self.goals)

    def reset(self) -> None:
        if self.plan is not None:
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
