"""Request bodies and response models of the REST API (every route returns one of these).

A response serves what is stored as it is: an episode's fields are the protocol's record's, with the
types but not the checks of a record that comes in over the bus.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator

from rlnav.protocol import EPISODE_SUMMARY_FIELDS, EpisodeRecord, OutcomeName
from services.dashboard.world_view import shipped_scenarios

Coordinate = Annotated[float, Field(ge=-1e4, le=1e4, allow_inf_nan=False)]
# Robot names become part of a Zenoh key: no '/', '*', '$' or '?' may reach the bus.
RobotName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# ---------------------------------------------------------------- runs and episodes


class RunOut(BaseModel):
    run_id: str
    source: Literal["trainer", "sim"]
    agent: str | None
    config: dict
    state: str
    episodes: int = Field(description="episodes the trainer reported (its own count)")
    updates: int
    transitions: int
    dropped: int
    created: float
    stamp: float
    stored_episodes: int = Field(description="episodes kept in the database")
    reached: int
    last_reward: float | None
    mean_reward_100: float | None = Field(description="mean reward of the last 100 stored episodes")
    success_rate_100: float | None = Field(description="share of 'reached' among the last 100 episodes")


EpisodeSummary = create_model("EpisodeSummary", id=(int, ...), **{
    name: (EpisodeRecord.model_fields[name].annotation, ...) for name in EPISODE_SUMMARY_FIELDS})


class EpisodePage(BaseModel):
    total: int
    offset: int
    limit: int
    items: list[EpisodeSummary]


class EpisodeDetail(EpisodeSummary):
    trajectory: list[list[float]] = Field(description="[[t, x, y, yaw], ...], t in simulated seconds")
    rewards: list[float] = Field(description="the reward of each step")
    metrics: dict = Field(description="Table 3 metrics where the record has them (sim runs)")
    world: dict | None = Field(description="bounds, walls, goals, planned_path, obstacles with tracks")


class EpisodeExport(EpisodeSummary):
    trajectory: list[list[float]]
    rewards: list[float]


class Curve(BaseModel):
    """The training reward per episode with its trailing moving average (the paper's Fig. 5)."""
    run_id: str
    window: int
    episode: list[int]
    reward: list[float | None]
    moving_average: list[float | None]
    outcome: list[OutcomeName]
    greedy: list[bool]


# ---------------------------------------------------------------- evaluations


class Stat(BaseModel):
    mean: float | None
    std: float | None
    n: int


class EvaluationOut(BaseModel):
    eval_id: str
    scenario: str
    planner: str
    model: str | None
    n_runs: int
    reached: int
    stamp: float
    time_s: Stat = Field(description="execution time over reached runs (Table 3)")
    path_area_m2: Stat = Field(description="area between planned and executed paths over reached runs")
    summary: dict


class EvalRunOut(BaseModel):
    idx: int
    seed: int
    outcome: OutcomeName
    time_s: float | None
    path_area_m2: float | None
    path_length_m: float | None
    min_clearance_m: float | None
    max_lateral_error_m: float | None
    trajectory: list[list[float]]
    planned_path: list[list[float]]
    goals: list[list[float]]
    obstacles: list[dict]


class EvaluationDetail(EvaluationOut):
    runs: list[EvalRunOut]
    world: dict | None


class PaperRow(BaseModel):
    scenario: str
    plan_length_m: float
    reached: int
    runs: int
    time_s: Stat | None
    path_area_m2: Stat | None


class PaperTable(BaseModel):
    source: str
    planner: str
    rows: list[PaperRow]


class EvalIn(_In):
    scenario: str = Field(description="a shipped scenario name (GET /api/scenarios)")
    planner: Literal["dqn", "qlearning", "dwa", "teb"]
    model: str | None = Field(None, max_length=4096, description="model file for dqn/qlearning")
    runs: int = Field(5, ge=1, le=100)
    seed: int = Field(0, ge=0, le=2**31 - 1)

    @field_validator("scenario")
    @classmethod
    def _known_scenario(cls, v: str) -> str:
        known = shipped_scenarios()
        if v not in known:
            raise ValueError(f"unknown scenario {v!r}; known: {', '.join(known)}")
        return v


# ---------------------------------------------------------------- jobs


class TrainIn(_In):
    agent: Literal["dqn", "qlearning"] = "dqn"
    episodes: int = Field(1000, ge=1, le=1_000_000)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    # At least one worker: `rlnav train` then runs the trainer service over our router, which publishes
    # its episode records and status for the page (in one process it would not touch the bus).
    workers: int = Field(1, ge=1, le=16)


class JobOut(BaseModel):
    job_id: str
    kind: Literal["train", "eval"]
    argv: list[str]
    params: dict
    pid: int | None
    state: Literal["running", "stopping", "stopped", "finished", "failed", "lost"]
    returncode: int | None
    started: float
    ended: float | None
    log_tail: str = Field(description="the last lines of the job's output")
    out_path: str | None


# ---------------------------------------------------------------- robots


class RobotOut(BaseModel):
    name: str
    online: bool
    last_seen: float | None
    pose: list[float] | None = Field(description="[x, y, yaw]: ground truth in sim, else odometry")
    odom: dict | None
    goal: list[float] | None
    estop: bool
    lockstep: bool | None = Field(None, description="a lockstep sim (a training worker), from its sim/status")
    scenario: str | None
    run: int | None
    seed: int | None
    clearance: float | None
    sim_time: float | None
    last_outcome: dict | None
    planner: dict | None
    counts: dict[str, int]


class RobotDetail(RobotOut):
    scan: list[list[float]] | None = Field(description="lidar hits in the world frame")
    plan: list[list[float]] | None
    trail: list[list[float]]
    obstacles: list[dict]


class GoalIn(_In):
    x: Coordinate
    y: Coordinate
    yaw: Annotated[float, Field(ge=-10.0, le=10.0, allow_inf_nan=False)] = 0.0
    frame_id: str = Field("odom", pattern=r"^[A-Za-z0-9_/\-]{1,64}$")


class EstopIn(_In):
    stop: bool = Field(True, description="true: stop at once and hold; false: release")


class ActionOut(BaseModel):
    robot: str
    key: str
    published: dict


# ---------------------------------------------------------------- misc


class ScenarioOut(BaseModel):
    name: str
    description: str
    bounds: list[list[float]]
    walls: list[dict]
    goal_tolerance: float
    time_limit: float
    runs: int


class Health(BaseModel):
    status: Literal["ok"]
    schema_version: int
    uptime_s: float
    connect: list[str]
    dropped: dict[str, int] = Field(description="malformed messages dropped, per key")
    written: int
    write_failures: int
    writer_overflow: int
