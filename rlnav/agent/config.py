"""Every hyper-parameter of a training run in one dataclass, with the two named configurations.

``paper`` is the paper's agent as faithfully as its text allows (Sect. 2.3 and 3): the 14-value state,
the three actions, the inverse-ratio reward, DQN with experience replay and a periodically copied
target network on a 64-128-32-3 ReLU net, squared-error loss, and the train_stage1 -> train_stage2
curriculum. What the paper leaves open (learning rate, discount, buffer, batch, exploration schedule,
reward magnitudes, lookahead) is chosen here and marked "not in the paper".

``default`` is what measurements chose (docs/agents.md has the figures): the same state, actions and
network with the "better than the paper" switches that paid off.

Each field's docstring (the string under it) is its ``--help`` in ``rlnav train``.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
from dataclasses import dataclass, field

from rlnav.agent.encoding import EncodingConfig, checked_fields
from rlnav.agent.reward import RewardConfig


@dataclass
class TrainConfig:
    # ---------------------------------------------------------------- run
    agent: str = "dqn"
    """dqn | qlearning"""
    seed: int = 0
    """seed of the network initialisation, the exploration and the training episodes' draws"""
    episodes: int = 600
    """training episodes, all curriculum stages together"""
    # ---------------------------------------------------------------- environment
    actions: str = "paper"
    """action set: paper (3 actions, Sect. 3) | fine (3 speeds x 5 turn rates, Sect. 6 future work)"""
    encoding: EncodingConfig = field(default_factory=EncodingConfig)
    """the state encoding (rlnav/agent/encoding.py); its fields as --set encoding.goal_features=true"""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """the reward's constants (rlnav/agent/reward.py); its fields as --set reward.goal_reward=20"""
    profile: str = "burger_sim"
    """robot profile trained on (rlnav/profile.py)"""
    curriculum: tuple = ("train_stage1", "train_stage2")
    """scenarios trained on in order (paper, Sect. 4); the last one is the one evaluated"""
    stage_success: float = 0.8
    """greedy success rate on a stage (over stage_eval_runs runs) that moves training to the next"""
    stage_check_every: int = 10
    """episodes between two greedy checks of a stage that is not the last"""
    stage_eval_runs: int = 5
    """greedy runs per stage check"""
    # sim-to-real randomisation (rlnav/sim/world.py LidarConfig and Perturbation)
    lidar_noise: float = 0.0
    """lidar range noise std (m) while training"""
    lidar_dropout: float = 0.0
    """probability that a beam returns nothing while training"""
    odom_drift: float = 0.0
    """odometry error per metre travelled while training (fraction)"""
    latency_steps: int = 0
    """commands act this many control periods late while training"""
    limit_scale: tuple = (1.0, 1.0)
    """robot velocity/acceleration limits scaled by U(lo, hi) per training episode"""
    # ---------------------------------------------------------------- DQN (paper, Sect. 2.3)
    hidden: tuple = (64, 128, 32)
    """hidden layer sizes, ReLU (paper, Fig. 3)"""
    lr: float = 1e-3
    """Adam learning rate (not in the paper)"""
    gamma: float = 0.99
    """discount factor (not in the paper)"""
    batch_size: int = 64
    """minibatch size (not in the paper)"""
    buffer_size: int = 50_000
    """replay memory capacity N (not in the paper)"""
    learning_starts: int = 1_000
    """transitions in the buffer before the first update"""
    train_freq: int = 2
    """environment steps per gradient update"""
    target_update: int = 500
    """updates between two copies of the network into the target network (C of the algorithm)"""
    tau: float = 1.0
    """target update weight: 1 copies (the paper's algorithm), below 1 is Polyak averaging every update"""
    double: bool = False
    """Double DQN target: the online net picks the next action, the target net values it"""
    dueling: bool = False
    """dueling heads (value + advantage) on the last hidden layer"""
    n_step: int = 1
    """n-step returns"""
    prioritized: bool = False
    """proportional prioritized replay (alpha 0.6, beta 0.4 -> 1)"""
    per_alpha: float = 0.6
    """prioritized replay's alpha"""
    per_beta: float = 0.4
    """prioritized replay's initial beta (annealed to 1 over the run)"""
    huber: bool = False
    """Huber loss instead of the squared error of the paper's algorithm"""
    grad_clip: float = 10.0
    """gradient norm clip (0: none)"""
    eps_start: float = 1.0
    """initial exploration rate"""
    eps_end: float = 0.05
    """final exploration rate"""
    eps_decay_episodes: int = 200
    """episodes over which epsilon falls linearly from eps_start to eps_end"""
    weight_sync: int = 1
    """episodes between two copies of the learner's weights into the (numpy) actor"""
    # ---------------------------------------------------------------- Q-learning
    q_alpha: float = 0.2
    """tabular learning rate"""
    q_replay: int = 0
    """extra updates per step on transitions replayed from the buffer (0: plain Q-learning)"""
    # ---------------------------------------------------------------- evaluation
    eval_every: int = 25
    """episodes between two greedy evaluations on the last stage"""
    eval_quick: int = 20
    """greedy runs of the screening evaluation"""
    eval_episodes: int = 100
    """greedy runs of the full evaluation (done when the screening reaches target_success)"""
    target_success: float = 0.9
    """the greedy success rate that counts as solved"""
    select_margin: float = 0.0
    """greedy success within this of the best evaluation's counts as a tie, which the smaller mean
    deviation from the path breaks (Table 3's area per metre; 0: only equal successes tie)"""
    stop_at_target: bool = False
    """end training once the full evaluation reaches target_success"""
    eval_seed: int = 1_000_000
    """first scenario seed of the evaluation runs (the same runs for every evaluation)"""

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["encoding"] = self.encoding.to_dict()
        d["reward"] = self.reward.to_dict()
        d["curriculum"] = list(self.curriculum)
        d["hidden"] = list(self.hidden)
        d["limit_scale"] = list(self.limit_scale)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = checked_fields(cls, d, "training config")
        if isinstance(d.get("encoding"), dict):
            d["encoding"] = EncodingConfig.from_dict(d["encoding"])
        if isinstance(d.get("reward"), dict):
            d["reward"] = RewardConfig.from_dict(d["reward"])
        for k in ("curriculum", "hidden", "limit_scale"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    def replace(self, **kw) -> "TrainConfig":
        return dataclasses.replace(self, **kw)


def paper() -> TrainConfig:
    """The paper's agent (see the module's docstring)."""
    return TrainConfig()


# The default configuration's training stage: six scenario files taken in turn, episode by episode
# (rlnav/sim/env.py load_stage): boxes near and far along a path of 6-15 m, boxes that move
# toward, away from or across the path, two smaller boxes, start headings in [-1.2, 1.2] rad.
MIXED_STAGE = "train_near+train_far+train_toward+train_away+train_cross+train_two"


def default() -> TrainConfig:
    """Chosen from the measurements in docs/agents.md: Double DQN, 3-step returns, Huber loss, the goal's
    distance and bearing, each sector's obstacle motion and the signed path offset and heading in the
    state, unquantised values for the network; the fine action set (3 speeds x 5 turn rates); the
    paper's reward with a 4x path term (path_weight 0.2), a clearance cost (clearance_weight 0.1 below
    0.5 m of range) and the area cost (area_weight 1: Table 3's metric, swept per step); trained on the
    mixed stage ``MIXED_STAGE`` (train_stage2 alone never shows a moving box, a box far along the path or
    a goal beyond 10 m: the earlier default, trained on it, got 25/30 of the paper's rows with 5
    collisions). 1,200 episodes, a greedy evaluation every 50 (the mixed stage's runs are about three
    times as long as train_stage2's); the kept model is the closest to the path among the evaluations
    within 2 points of the best success (one standard error of a success near 98% on 100 runs)."""
    return TrainConfig(double=True, n_step=3, huber=True, actions="fine", episodes=1200, eval_every=50,
                       select_margin=0.02,
                       encoding=EncodingConfig(goal_features=True, motion_features=True, path_features=True,
                                               quantise=False),
                       reward=RewardConfig(path_weight=0.2, clearance_weight=0.1, area_weight=1.0),
                       curriculum=(MIXED_STAGE,))


PRESETS = {"paper": paper, "default": default}


def preset(name: str, agent: str = "dqn") -> TrainConfig:
    """A named configuration for ``agent``; a Q-table needs the quantised state, whatever the preset."""
    if name not in PRESETS:
        raise ValueError(f"unknown configuration {name!r}; known: {', '.join(PRESETS)}")
    cfg = PRESETS[name]().replace(agent=agent)
    if agent == "qlearning" and not cfg.encoding.quantise:
        cfg = cfg.replace(encoding=dataclasses.replace(cfg.encoding, quantise=True))
    return cfg


def field_docs(cls=TrainConfig) -> dict[str, str]:
    """Field name -> the docstring written under it (CleanRL's style; becomes --help)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    out = {}
    for a, b in zip(body, body[1:]):
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant):
            out[a.target.id] = str(b.value.value)
    return out
