"""The rlnav protocol in one place: every key expression, how a run ends, and the records the services
exchange (docs/protocol.md is the contract outside clients rely on).

Keys are built only here. A record is a pydantic model whose fields, in order, are the msgpack map on
the wire; the trainer's encoder, the dashboard's validation, its columns and its response models are
derived from it, so each field is named once. The ROS-shaped messages and their codecs are in
:mod:`rlnav.messages`.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

PREFIX = "rlnav"


# ---------------------------------------------------------------- key expressions


class RobotKeys:
    """The keys of one robot, ``rlnav/<robot>/<leaf>``; ``RobotKeys("*")`` are those of every robot."""

    def __init__(self, robot: str = "robot0"):
        k = f"{PREFIX}/{robot}"
        self.robot = robot
        self.scan = f"{k}/scan"                     # LaserScan, from the sim or a bridge
        self.odom = f"{k}/odom"                     # Odometry, from the sim or a bridge
        self.plan = f"{k}/plan"                     # Path, from the sim or a bridge
        self.goal = f"{k}/goal"                     # PoseStamped; anyone may send a new goal
        self.cancel = f"{k}/goal/cancel"            # {"stamp"}: drop the plan and goals, stop (an action's cancel)
        self.cmd_vel = f"{k}/cmd_vel"               # Twist, from the planner
        self.episode = f"{k}/episode"               # episode events, from the sim
        self.estop = f"{k}/estop"                   # {"stop": bool}, from the dashboard or an operator
        self.truth = f"{k}/truth"                   # ground truth, from the sim only
        self.goal_status = f"{k}/goal_status"       # a planner's goal status, forwarded by the bridges
        self.planner_state = f"{k}/planner/state"
        self.planner_local = f"{k}/planner/local"   # what the planner sees and chose, for RViz (5 Hz)
        self.sim_status = f"{k}/sim/status"
        self.bridge_status = f"{k}/bridge/status"


ANY_ROBOT = RobotKeys("*")


class TrainerKeys:
    """The trainer's keys: workers send transitions, the trainer sends weights, records and status."""
    transitions = f"{PREFIX}/trainer/transitions/*"     # per worker: .../transitions/<robot>
    workers = f"{PREFIX}/trainer/workers/*"             # per worker: a liveliness token .../workers/<robot>
    weights = f"{PREFIX}/trainer/weights"
    episodes = f"{PREFIX}/trainer/episodes"
    status = f"{PREFIX}/trainer/status"

    @staticmethod
    def transitions_of(robot: str) -> str:
        return f"{PREFIX}/trainer/transitions/{robot}"

    @staticmethod
    def worker_of(robot: str) -> str:
        return f"{PREFIX}/trainer/workers/{robot}"


EVAL_RESULTS = f"{PREFIX}/eval/results"


def robot_of(key: str) -> str | None:
    """``rlnav/<robot>/...`` -> ``<robot>``."""
    parts = str(key).split("/")
    return parts[1] if len(parts) >= 3 and parts[0] == PREFIX else None


# ---------------------------------------------------------------- outcomes


class Outcome(StrEnum):
    """How a run ends."""
    REACHED = "reached"
    COLLISION = "collision"
    OUT_OF_BOUNDS = "out_of_bounds"
    TIMEOUT = "timeout"


OUTCOMES = tuple(o.value for o in Outcome)
# The same names as a Literal: a field of this type is a plain string enum in the API's schema.
OutcomeName = Literal[OUTCOMES]


# ---------------------------------------------------------------- records

Name = Annotated[str, Field(min_length=1, max_length=200)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Int64 = Annotated[int, Field(ge=-2 ** 63, le=2 ** 63 - 1)]   # what SQLite's INTEGER holds
Count = Annotated[int, Field(ge=0, le=2 ** 63 - 1)]
Pose = tuple[Finite, Finite, Finite, Finite]                 # [t, x, y, yaw]
Point = tuple[Finite, Finite]


class Record(BaseModel):
    """A record from the bus: untrusted, so every field is checked; fields it does not name are ignored."""
    model_config = ConfigDict(allow_inf_nan=False, extra="ignore")


def _nan_to_none(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


class EpisodeRecord(Record):
    """One training episode, on ``rlnav/trainer/episodes`` (trainer -> dashboard)."""
    run_id: Name
    episode: Count
    robot: Name = "robot0"
    scenario: Name
    seed: Int64
    reward: Finite | None                   # the trainer sends null for a non-finite return
    length: Count
    outcome: OutcomeName
    epsilon: Finite | None = None
    loss: float | None = None               # NaN early in training is taken as null, not refused
    time_s: Finite = Field(ge=0.0)
    stamp: Finite
    greedy: bool = False
    trajectory: list[Pose] = Field(default_factory=list)
    rewards: list[Finite] = Field(default_factory=list)

    _loss = field_validator("loss", mode="before")(_nan_to_none)


EPISODE_FIELDS = tuple(EpisodeRecord.model_fields)
# An episode at a glance (a page, a CSV row): the record without its per-step arrays.
EPISODE_SUMMARY_FIELDS = tuple(f for f in EPISODE_FIELDS if f not in ("trajectory", "rewards"))

RunState = Literal["running", "finished", "stopped"]


class RunStatus(Record):
    """A training run's progress, on ``rlnav/trainer/status`` (trainer, 1 Hz). The trainer adds what its
    workers need (epsilon, stage, workers...: docs/agents.md); these are the fields every reader may use."""
    run_id: Name
    agent: Name | None = None
    config: dict = Field(default_factory=dict)
    state: RunState = "running"
    episodes: Count = 0
    updates: Count = 0
    transitions: Count = 0
    dropped: Count = 0
    stamp: Finite


STATUS_FIELDS = tuple(RunStatus.model_fields)


class EvalRun(Record):
    """One run of an evaluation, as in the evaluation JSON; the fields it does not name are kept as sent.
    The sim's outcome event carries one as its ``record``."""
    model_config = ConfigDict(allow_inf_nan=False, extra="allow")
    seed: Int64
    outcome: OutcomeName
    time_s: Finite | None = None
    path_area_m2: Finite | None = None
    path_length_m: Finite | None = None
    min_clearance_m: Finite | None = None
    max_lateral_error_m: Finite | None = None
    trajectory: list[Pose] = Field(default_factory=list)
    planned_path: list[Point] = Field(default_factory=list)
    goals: list[Point] = Field(default_factory=list)
    obstacles: list[dict] = Field(default_factory=list)


class EvalResult(Record):
    """An evaluation, on ``rlnav/eval/results`` (``rlnav eval``): the evaluation JSON plus its ``eval_id``."""
    eval_id: Name
    scenario: Name
    planner: Name
    model: str | None = None
    runs: list[EvalRun] = Field(min_length=1)
    summary: dict = Field(default_factory=dict)
    stamp: Finite | None = None
