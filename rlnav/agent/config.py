"""Every hyper-parameter of a training run, in sections, with the named configurations.

:class:`TrainConfig` holds the run's own fields (agent, seed, episodes, actions, profile) and one
section per concern: ``algorithm``, ``replay``, ``exploration``, ``evaluation``, ``curriculum``,
``randomisation``, ``encoding`` (rlnav/agent/encoding.py) and ``reward`` (rlnav/agent/reward.py). Each
knob lives in one place; the command line is generated from the fields (:func:`add_arguments`): the
run's fields are flags (``--seed 3``), every field is ``--set section.field=VALUE`` (or ``--set
field=VALUE`` where only one section has that field), ``--config`` names a preset or a YAML file, and
``--help-config`` lists every field with its docstring.

``paper`` is the paper's agent as faithfully as its text allows (Sect. 2.3 and 3): the 14-value state,
the three actions, the inverse-ratio reward, DQN with experience replay and a periodically copied
target network on a 64-128-32-3 ReLU net, squared-error loss, and the train_stage1 -> train_stage2
curriculum. What the paper leaves open (learning rate, discount, buffer, batch, exploration schedule,
reward magnitudes, lookahead) is chosen here and marked "not in the paper". The dataclasses' defaults
are the paper's.

``default`` is what measurements chose (docs/agents.md has the figures): the same state, actions and
network with the "better than the paper" switches that paid off.

``walls`` is the default made to drive among walls and clutter, trained on the world families and
chosen on their validation worlds (docs/agents.md, "Among walls").
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import re
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

from rlnav.agent.actions import ACTION_SETS
from rlnav.agent.encoding import EncodingConfig, checked_fields
from rlnav.agent.model import AGENTS
from rlnav.agent.reward import RewardConfig
from rlnav.profile import PROFILES


def check_types(obj) -> None:
    """Each field holds the type of its default (an int does for a float): a YAML file or a status
    from the bus is untrusted."""
    for f in dataclasses.fields(obj):
        if f.default is dataclasses.MISSING:
            continue
        v, want = getattr(obj, f.name), type(f.default)
        ok = isinstance(v, want) and (want is bool or not isinstance(v, bool))
        if not ok and want is float:
            ok = isinstance(v, int) and not isinstance(v, bool)
        if not ok:
            raise ValueError(f"{f.name}: expected {want.__name__}, got {v!r}")


class Section:
    """A section's plain-dict form (tuples as lists) and its checked way back."""

    def __post_init__(self):
        check_types(self)

    def to_dict(self) -> dict:
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "Section":
        d = checked_fields(cls, d, cls.__name__.lower())
        tuples = {f.name for f in dataclasses.fields(cls) if isinstance(f.default, tuple)}
        return cls(**{k: tuple(v) if k in tuples else v for k, v in d.items()})


@dataclass(frozen=True)
class Algorithm(Section):
    """The learner: DQN (paper, Sect. 2.3) with its switches, or tabular Q-learning."""
    hidden: tuple = (64, 128, 32)
    """hidden layer sizes, ReLU (paper, Fig. 3)"""
    dueling: bool = False
    """dueling heads (value + advantage) on the last hidden layer"""
    lr: float = 1e-3
    """Adam learning rate (not in the paper)"""
    gamma: float = 0.99
    """discount factor (not in the paper)"""
    n_step: int = 1
    """n-step returns"""
    batch_size: int = 64
    """minibatch size (not in the paper)"""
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
    huber: bool = False
    """Huber loss instead of the squared error of the paper's algorithm"""
    grad_clip: float = 10.0
    """gradient norm clip (0: none)"""
    q_alpha: float = 0.2
    """Q-learning: tabular learning rate"""
    q_replay: int = 0
    """Q-learning: extra updates per step on transitions replayed from the buffer (0: plain Q-learning)"""


@dataclass(frozen=True)
class Replay(Section):
    """The replay memory D (paper, Sect. 2.3)."""
    buffer_size: int = 50_000
    """replay memory capacity N (not in the paper)"""
    prioritized: bool = False
    """proportional prioritized replay (alpha 0.6, beta 0.4 -> 1)"""
    per_alpha: float = 0.6
    """prioritized replay's alpha"""
    per_beta: float = 0.4
    """prioritized replay's initial beta (annealed to 1 over the run)"""


@dataclass(frozen=True)
class Exploration(Section):
    """Epsilon-greedy acting."""
    eps_start: float = 1.0
    """initial exploration rate"""
    eps_end: float = 0.05
    """final exploration rate"""
    eps_decay_episodes: int = 200
    """episodes over which epsilon falls linearly from eps_start to eps_end"""
    weight_sync: int = 1
    """episodes between two copies of the learner's weights into the (numpy) actor"""


@dataclass(frozen=True)
class Evaluation(Section):
    """The periodic greedy evaluation on the last stage, and the model it keeps."""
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
    eval_seed: int = 1_000_000
    """first scenario seed of the evaluation runs (the same runs for every evaluation)"""
    stage: str = ""
    """the stage evaluated (empty: the curriculum's last); families' validation worlds
    (``corridor:val,rooms:val``) choose the model on worlds it never trained on"""


@dataclass(frozen=True)
class Curriculum(Section):
    """The training stages (paper, Sect. 4)."""
    stages: tuple = ("train_stage1", "train_stage2")
    """stages trained on in order, the last one evaluated; a stage is a scenario or a comma list of
    them taken in turn (on the command line, stages are separated by spaces)"""
    stage_success: float = 0.8
    """greedy success rate on a stage (over stage_eval_runs runs) that moves training to the next"""
    stage_check_every: int = 10
    """episodes between two greedy checks of a stage that is not the last"""
    stage_eval_runs: int = 5
    """greedy runs per stage check"""


@dataclass(frozen=True)
class Randomisation(Section):
    """Sim-to-real randomisation while training (rlnav/sim/world.py LidarConfig and Perturbation)."""
    lidar_noise: float = 0.0
    """lidar range noise std (m)"""
    lidar_dropout: float = 0.0
    """probability that a beam returns nothing"""
    odom_drift: float = 0.0
    """odometry error per metre travelled (fraction)"""
    latency_steps: int = 0
    """commands act this many control periods late"""
    limit_scale: tuple = (1.0, 1.0)
    """robot velocity/acceleration limits scaled by U(lo, hi) per episode"""


@dataclass(frozen=True)
class TrainConfig:
    agent: str = field(default="dqn", metadata={"choices": AGENTS})
    """the agent trained: dqn | qlearning"""
    seed: int = 0
    """seed of the network initialisation, the exploration and the training episodes' draws"""
    episodes: int = 600
    """training episodes, all curriculum stages together"""
    stop_at_target: bool = False
    """end training once the full greedy evaluation reaches evaluation.target_success"""
    actions: str = field(default="paper", metadata={"choices": tuple(ACTION_SETS)})
    """action set: paper (3 actions, Sect. 3) | fine (3 speeds x 5 turn rates, Sect. 6 future work)"""
    profile: str = field(default="burger_sim", metadata={"choices": tuple(PROFILES)})
    """robot profile trained on (rlnav/profile.py)"""
    replan: bool = False
    """replan the path on a rolling costmap of the lidar while training and evaluating, as the planner
    replans by default (clutter that is not in the map)"""
    algorithm: Algorithm = field(default_factory=Algorithm)
    replay: Replay = field(default_factory=Replay)
    exploration: Exploration = field(default_factory=Exploration)
    evaluation: Evaluation = field(default_factory=Evaluation)
    curriculum: Curriculum = field(default_factory=Curriculum)
    randomisation: Randomisation = field(default_factory=Randomisation)
    encoding: EncodingConfig = field(default_factory=EncodingConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self):
        check_types(self)
        for f in dataclasses.fields(self):
            choices = f.metadata.get("choices")
            if choices and getattr(self, f.name) not in choices:
                raise ValueError(f"{f.name} {getattr(self, f.name)!r} is not one of {', '.join(choices)}")
        a = self.algorithm
        for name, value in (("algorithm.n_step", a.n_step), ("algorithm.batch_size", a.batch_size),
                            ("algorithm.train_freq", a.train_freq), ("algorithm.target_update", a.target_update),
                            ("replay.buffer_size", self.replay.buffer_size),
                            ("evaluation.eval_every", self.evaluation.eval_every),
                            ("curriculum.stage_check_every", self.curriculum.stage_check_every)):
            if value < 1:
                raise ValueError(f"{name} must be at least 1, got {value}")
        if not self.curriculum.stages:
            raise ValueError("curriculum.stages is empty")
        # the test split is for the figures reported once every choice is made (docs/worlds.md)
        for where, stage in [("curriculum.stages", s) for s in self.curriculum.stages] + [("evaluation.stage", self.evaluation.stage)]:
            test = [item for item in stage.split(",") if item.strip().endswith(":test")]
            if test:
                raise ValueError(f"{where}: {', '.join(test)} is test data: train on :train worlds, choose on :val")

    def to_dict(self) -> dict:
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        """From :meth:`to_dict`'s form (a model file's ``training``, the trainer's status, a YAML file);
        refuses (ValueError) a field that does not exist."""
        d = checked_fields(cls, d, "training config")
        for k in set(d) & set(SECTIONS):
            if not isinstance(d[k], dict):
                raise ValueError(f"{k}: expected a mapping of its fields, got {d[k]!r}")
            try:
                d[k] = SECTIONS[k].from_dict(d[k])
            except ValueError as e:
                raise ValueError(e if str(e).startswith(f"{k}:") else f"{k}: {e}") from None
        return cls(**d)

    def replace(self, **kw) -> "TrainConfig":
        """A copy with some fields changed; a section's field by its dotted name:
        ``cfg.replace(episodes=3, **{"algorithm.lr": 3e-4})``."""
        sections: dict[str, dict] = {}
        top = {}
        for name, value in kw.items():
            part, fld = resolve(name)
            if part is None:
                top[fld] = value
            else:
                sections.setdefault(part, {})[fld] = value
        for part, changes in sections.items():
            top[part] = dataclasses.replace(top.get(part, getattr(self, part)), **changes)
        return dataclasses.replace(self, **top)


SECTIONS = {f.name: f.default_factory for f in dataclasses.fields(TrainConfig)
            if f.default_factory is not dataclasses.MISSING}
RUN_FIELDS = tuple(f.name for f in dataclasses.fields(TrainConfig) if f.name not in SECTIONS)


def _plain(v):
    if hasattr(v, "to_dict"):
        return v.to_dict()
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    return v


def resolve(name: str) -> tuple[str | None, str]:
    """``section.field`` or a field's bare name -> (section or None for the run's fields, field); a bare
    name is accepted where only one section has it."""
    if "." in name:
        part, fld = name.split(".", 1)
        if part not in SECTIONS:
            raise ValueError(f"unknown section {part!r} in {name!r}; sections: {', '.join(SECTIONS)}")
        if fld not in {f.name for f in dataclasses.fields(SECTIONS[part])}:
            raise ValueError(f"unknown field {name!r} (see --help-config)")
        return part, fld
    if name in RUN_FIELDS:
        return None, name
    owners = [p for p, cls in SECTIONS.items() if name in {f.name for f in dataclasses.fields(cls)}]
    if len(owners) == 1:
        return owners[0], name
    if owners:
        raise ValueError(f"field {name!r} is in several sections: say {' or '.join(f'{p}.{name}' for p in owners)}")
    raise ValueError(f"unknown configuration field {name!r} (see --help-config)")


# ---------------------------------------------------------------- the named configurations


def paper() -> TrainConfig:
    """The paper's agent (see the module's docstring)."""
    return TrainConfig()


# The default configuration's training stage: six scenario files taken in turn, episode by episode
# (rlnav/sim/env.py load_stage): boxes near and far along a path of 6-15 m, boxes that move
# toward, away from or across the path, two smaller boxes, start headings in [-1.2, 1.2] rad.
MIXED_STAGE = "train_near,train_far,train_toward,train_away,train_cross,train_two"


def default() -> TrainConfig:
    """Chosen from the measurements in docs/agents.md: Double DQN, 3-step returns, Huber loss, the goal's
    distance and bearing, each sector's obstacle motion and the signed path offset and heading in the
    state, unquantised values for the network; the fine action set (3 speeds x 5 turn rates); the
    paper's reward with a 4x path term (path_weight 0.2), a clearance cost (clearance_weight 0.1 below
    0.5 m of range) and the area cost (area_weight 1: Table 3's metric, swept per step); trained on the
    mixed stage ``MIXED_STAGE`` (train_stage2 alone never shows a moving box, a box far along the path or
    a goal beyond 10 m). 1,200 episodes, a greedy evaluation every 50 (the mixed stage's runs are about
    three times as long as train_stage2's); the kept model is the closest to the path among the
    evaluations within 2 points of the best success (one standard error of a success near 98% on 100
    runs)."""
    return TrainConfig(actions="fine", episodes=1200,
                       algorithm=Algorithm(double=True, n_step=3, huber=True),
                       evaluation=Evaluation(eval_every=50, select_margin=0.02),
                       curriculum=Curriculum(stages=(MIXED_STAGE,)),
                       encoding=EncodingConfig(goal_features=True, motion_features=True, path_features=True,
                                               quantise=False),
                       reward=RewardConfig(path_weight=0.2, clearance_weight=0.1, area_weight=1.0))


# The walls' training stage: one generated world of each family in turn (their train split,
# docs/worlds.md), then the paper-kind files of ``MIXED_STAGE`` (their paths stay fixed, as the paper's
# do); the model is chosen on the same families' validation worlds, never on a file it trained on.
FAMILIES = ("open_field", "barn_mapped", "barn_unmapped", "corridor", "rooms")
WALLS_STAGE = ",".join(f"{f}:train" for f in FAMILIES) + "," + MIXED_STAGE
WALLS_VALIDATION = ",".join(f"{f}:val" for f in FAMILIES)


def walls() -> TrainConfig:
    """The open-field agent (:func:`default`) made to drive among walls and clutter, each change measured
    on the families' validation worlds (docs/agents.md, "Among walls"): the path ahead as 6 points 0.3 m
    apart and 24 lidar sectors in the state; the nav action set (turning in place up to 1.5 rad/s);
    the path replanned on the lidar's costmap while training, as the planner replans; a progress
    reward (2 per metre along the path) against a step cost (0.1), without which its greedy runs timed
    out (0 of 25 after 300 episodes; 9 with it); no end on the heading (a path among walls turns back on itself) and the end at
    0.12 m of range (1.5 cm from the body: a 0.3 m gap leaves 4.5 cm each side); a 256-128 network and a
    200,000-transition buffer for the larger state (chosen, not measured against smaller ones); greedy
    evaluations every 150 episodes on 25 validation worlds."""
    return TrainConfig(actions="nav", episodes=3000, replan=True,
                       algorithm=Algorithm(hidden=(256, 128), double=True, n_step=3, huber=True, learning_starts=2000),
                       replay=Replay(buffer_size=200_000),
                       exploration=Exploration(eps_decay_episodes=600),
                       evaluation=Evaluation(eval_every=150, eval_quick=25, eval_episodes=50, eval_seed=0,
                                             select_margin=0.02, stage=WALLS_VALIDATION),
                       curriculum=Curriculum(stages=(WALLS_STAGE,)),
                       encoding=EncodingConfig(goal_features=True, motion_features=True, path_features=True,
                                               quantise=False, sectors=24, path_points=6, path_spacing=0.3),
                       reward=RewardConfig(path_weight=0.2, clearance_weight=0.1, area_weight=1.0, too_close=0.12,
                                           max_angle=4.0, progress_weight=2.0, step_cost=0.1, clearance_range=0.35,
                                           stall_time=10.0))


PRESETS = {"paper": paper, "default": default, "walls": walls}


def load(name: str) -> TrainConfig:
    """A preset by name, or a YAML file: the fields that differ from the preset its ``base`` names
    (default ``paper``, the dataclasses' defaults), nested by section as in :meth:`TrainConfig.to_dict`."""
    if name in PRESETS:
        return PRESETS[name]()
    path = Path(name)
    if path.suffix not in (".yaml", ".yml"):
        raise ValueError(f"unknown configuration {name!r}; known: {', '.join(PRESETS)}, or a .yaml file")
    import yaml
    try:
        d = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"{path}: cannot read a configuration: {getattr(e, 'strerror', None) or e}") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a mapping of configuration fields")
    base = d.pop("base", "paper")
    if base not in PRESETS:
        raise ValueError(f"{path}: base {base!r} is not a preset ({', '.join(PRESETS)})")
    merged = PRESETS[base]().to_dict()
    for k, v in d.items():
        if isinstance(v, dict) and isinstance(merged.get(k), dict):
            merged[k] = {**merged[k], **v}
        else:
            merged[k] = v
    try:
        return TrainConfig.from_dict(merged)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from None


def preset(name: str, agent: str | None = None) -> TrainConfig:
    """A configuration (:func:`load`) for ``agent`` (default: its own); a Q-table needs the quantised
    state, whatever the configuration."""
    cfg = load(name)
    if agent is not None:
        cfg = cfg.replace(agent=agent)
    if cfg.agent == "qlearning" and not cfg.encoding.quantise:
        cfg = cfg.replace(**{"encoding.quantise": True})
    return cfg


# ---------------------------------------------------------------- the command line


def parse_value(text: str, current):
    """A ``--set`` value read as the type of the field's current value. A tuple of numbers is a comma
    or space list (``64,128,32``); a tuple of words a space list, as its words may be comma lists."""
    if isinstance(current, bool):
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"expected true or false, got {text!r}")
    if isinstance(current, int):
        return int(text)
    if isinstance(current, float):
        return float(text)
    if isinstance(current, tuple):
        kind = type(current[0]) if current else str
        if kind is tuple:
            raise ValueError("a table: set it in a --config file")
        items = text.split() if kind is str else text.replace(",", " ").split()
        return tuple(kind(x) for x in items)
    return text


def apply_overrides(cfg: TrainConfig, items: list[str]) -> TrainConfig:
    """``FIELD=VALUE`` items (``algorithm.lr=3e-4``, ``encoding.goal_features=true``) onto ``cfg``."""
    changes = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"expected FIELD=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        name = k.strip().lstrip("-").replace("-", "_")
        part, fld = resolve(name)
        current = getattr(cfg if part is None else getattr(cfg, part), fld)
        try:
            changes[name] = parse_value(v.strip(), current)
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from None
    return cfg.replace(**changes)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The configuration's options: ``--config``, a flag per run field, ``--set``, ``--help-config``."""
    docs = field_docs(TrainConfig)
    p.add_argument("--config", default="default", metavar="NAME|FILE.yaml",
                   help=f"a preset ({', '.join(PRESETS)}) or a YAML file of fields (default: default)")
    for f in dataclasses.fields(TrainConfig):
        if f.name in SECTIONS:
            continue
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=docs[f.name])
        else:
            kind = {"int": int, "float": float}.get(f.type, str)
            p.add_argument(flag, type=kind, default=None, choices=f.metadata.get("choices"),
                           help=f"{docs[f.name]} (default: the configuration's)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="set a configuration field, e.g. --set algorithm.lr=3e-4 --set encoding.goal_features=true "
                        "(repeatable; --help-config lists the fields)")
    p.add_argument("--help-config", action="store_true", help="list the configuration's fields and exit")


def from_args(args) -> TrainConfig:
    """The configuration ``--config`` names, then ``--set``, then the run's flags; ValueError if bad."""
    cfg = preset(args.config, args.agent)
    cfg = apply_overrides(cfg, args.overrides)
    given = {name: getattr(args, name) for name in RUN_FIELDS if name != "agent" and getattr(args, name) is not None}
    return cfg.replace(**given) if given else cfg


def from_command_line(args, prog: str) -> TrainConfig | int:
    """A command's configuration (:func:`from_args`), or its exit status: 0 once ``--help-config`` has
    listed the fields, 2 after saying what is wrong."""
    try:
        if args.help_config:
            print(describe(preset(args.config, args.agent), args.config))
            return 0
        return from_args(args)
    except ValueError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2


def describe(cfg: TrainConfig, name: str) -> str:
    """Every field, its docstring and its value in ``cfg`` (``--help-config``)."""
    lines = []
    for part, obj in [(None, cfg)] + [(p, getattr(cfg, p)) for p in SECTIONS]:
        docs = field_docs(type(obj))
        if part is not None:
            lines.append(f"\n{part}: {docs.get('', '')}")
        for f in dataclasses.fields(obj):
            if part is None and f.name in SECTIONS:
                continue
            key = f.name if part is None else f"{part}.{f.name}"
            doc = " ".join(docs.get(f.name, "").split())
            lines.append(f"  {key:32s} {doc} [{name}: {_plain(getattr(obj, f.name))!r}]")
    return "\n".join(lines).lstrip("\n")


def field_docs(cls) -> dict[str, str]:
    """Field name -> the docstring written under it (CleanRL's style), or the comment after it on its
    line; ``""`` -> the class's docstring."""
    src = textwrap.dedent(inspect.getsource(cls))
    lines = src.splitlines()
    body = ast.parse(src).body[0].body
    doc = inspect.getdoc(cls) or ""
    out = {"": "" if doc.startswith(cls.__name__ + "(") else doc}     # not the dataclass's made-up one
    for a, b in zip(body, body[1:] + [None]):
        if not isinstance(a, ast.AnnAssign):
            continue
        if isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str):
            out[a.target.id] = b.value.value
        else:
            m = re.search(r"#\s*(.*)$", lines[a.lineno - 1])
            out[a.target.id] = m.group(1) if m else ""
    return out
