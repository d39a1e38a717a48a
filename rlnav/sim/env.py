"""The simulator as a learning environment: ``World`` + the agents' encoding, actions and reward.

Two layers over :class:`rlnav.sim.world.World`:

- :class:`NavCore`: the plain environment the trainers step (no Gymnasium overhead): ``reset(seed)``
  returns the encoded state, ``step(action)`` returns ``(state, reward, terminated, truncated, info)``;
  it also records the episode (trajectory, per-step rewards) for the trainer's episode records.
- :class:`NavigationEnv`: the same as a Gymnasium env, registered as ``rlnav/Navigation-v0`` by
  ``import rlnav`` (and by this module). Its observation is the encoded state times the encoder's
  ``scale`` (each value in about [-1, 1], what our networks see after their input scaling); its actions
  are ``Discrete(len(action set))``; ``render_mode="rgb_array"`` draws the world from above
  (rlnav/sim/render.py: walls, obstacles, path, goals, scan, robot), at ``render_fps`` = 1 / ``dt``::

      import gymnasium as gym
      import rlnav  # registers rlnav/Navigation-v0
      env = gym.make("rlnav/Navigation-v0", scenario="scn1b", render_mode="rgb_array")

Keywords of the env (and fields of :class:`EnvConfig`): ``scenario`` (a file or a shipped name),
``profile``, ``actions`` ("paper" | "fine" | "nav"), ``encoding`` and ``reward`` (dicts of their config fields),
``lidar`` (dict of :class:`LidarConfig`), ``perturbation`` (dict of :class:`Perturbation`), ``dt``,
``lidar_model`` ("analytic" | "pybullet").

The lidar is the world's (``lidar_model``): every body in these worlds is a box standing on the floor,
so by default the scan is computed in closed form (``rlnav.sim.world.box_ranges``: ray/box slab
intersection, 2-D at the lidar's height), within a millimetre of PyBullet's ``rayTestBatch``
(tests/test_lidar.py checks it), with the same noise and dropout; ``"pybullet"`` casts the rays.
Dynamics, contact and outcomes stay the world's.

Odometry drift (``Perturbation.odom_drift``) shifts the pose the agent *encodes*, as on a real robot;
the world's ground truth decides the outcome.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from rlnav.agent.actions import ActionSet
from rlnav.agent.encoding import EncodingConfig, Encoder
from rlnav.agent.reward import OUTCOME_OF, TIMEOUT, RewardConfig, reward
from rlnav.control.costmap import Replanner
from rlnav.profile import get_profile
from rlnav.scenario import Scenario, load_scenario
from rlnav.sim.run import RunRecorder
from rlnav.sim.world import LidarConfig, Perturbation, World
from rlnav.worlds.make import SPLITS, parse_generated, world_scenario

ENV_ID = "rlnav/Navigation-v0"
STAGE_SEP = ","                      # as the sim lists its scenarios


@dataclass(frozen=True)
class Generated:
    """A stage's item ``FAMILY:SPLIT``: the family's worlds on that split (docs/worlds.md), one world
    per run of the item, in seed order from the split's first."""
    family: str
    split: str

    def scenario(self, k: int) -> Scenario:
        lo, hi = SPLITS[self.split]
        return world_scenario(self.family, lo + k % (hi - lo))


def load_stage(name: str) -> list[Scenario | Generated]:
    """A training stage: one scenario (a file or a shipped name) or family of worlds (``corridor:train``),
    or a comma list of them (``train_near,rooms:train``): run ``seed`` of the stage is on its item
    number ``seed % n``, so consecutive episodes (and the evaluation's fixed seeds) take them in turn;
    on a family, it is world ``seed // n`` of it."""
    parts = [p.strip() for p in str(name).split(STAGE_SEP) if p.strip()]
    if not parts:
        raise ValueError(f"empty stage {name!r}")
    out: list[Scenario | Generated] = []
    for part in parts:
        generated = parse_generated(part)
        out.append(Generated(*generated) if generated else load_scenario(part))
    return out


@dataclass
class EnvConfig:
    """Everything that shapes the environment (stored in the model file's training section)."""
    scenario: str = "train_stage2"
    profile: str = "burger_sim"
    actions: str = "paper"
    encoding: EncodingConfig = field(default_factory=EncodingConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    perturbation: Perturbation = field(default_factory=Perturbation)
    dt: float = 0.1
    lidar_model: str = "analytic"
    replan: bool = False          # replan the path on a rolling costmap of the lidar, as the planner does
                                  # (not where the scenario file says ``replan: false``)

    def to_dict(self) -> dict:
        return {"scenario": self.scenario, "profile": self.profile, "actions": self.actions,
                "encoding": self.encoding.to_dict(), "reward": self.reward.to_dict(),
                "lidar": dataclasses.asdict(self.lidar), "perturbation": dataclasses.asdict(self.perturbation),
                "dt": self.dt, "lidar_model": self.lidar_model, "replan": self.replan}

    @classmethod
    def from_dict(cls, d: dict) -> "EnvConfig":
        d = dict(d)
        if isinstance(d.get("encoding"), dict):
            d["encoding"] = EncodingConfig.from_dict(d["encoding"])
        if isinstance(d.get("reward"), dict):
            d["reward"] = RewardConfig.from_dict(d["reward"])
        if isinstance(d.get("lidar"), dict):
            d["lidar"] = LidarConfig(**d["lidar"])
        if isinstance(d.get("perturbation"), dict):
            p = dict(d["perturbation"])
            if "limit_scale" in p:
                p["limit_scale"] = tuple(p["limit_scale"])
            d["perturbation"] = Perturbation(**p)
        return cls(**d)


# ---------------------------------------------------------------- the plain environment


class NavCore:
    """World + encoding + actions + reward, stepped by the trainers (and wrapped by Gymnasium)."""

    def __init__(self, config: EnvConfig | None = None, scenario: Scenario | None = None):
        self.cfg = cfg = config or EnvConfig()
        self.profile = get_profile(cfg.profile)
        self.world: World | None = None
        if scenario is not None:
            self.stage_name, self.stage = scenario.name, [scenario]
        else:
            self.stage_name, self.stage = cfg.scenario, load_stage(cfg.scenario)
        self._use(0)
        self.replanner = Replanner(self.profile.radius) if cfg.replan else None
        self.replanned = False      # whether the last step's state is on a new plan
        self.action_set = ActionSet.named(cfg.actions)
        self.encoder = Encoder(cfg.encoding, dt=cfg.dt)
        self.n_actions = len(self.action_set)
        self.obs_dim = cfg.encoding.dim
        self.seed = 0

    def _use(self, i: int, k: int = 0) -> None:
        """Make the stage's item ``i`` (world ``k`` of a family) the current scenario: one world loads
        each in turn, so a stage of hundreds of worlds holds one PyBullet client, not one per world."""
        item = self.stage[i]
        self.scenario = item.scenario(k) if isinstance(item, Generated) else item
        if self.world is None:
            cfg = self.cfg
            self.world = World(self.scenario, self.profile, cfg.lidar, dt=cfg.dt, perturbation=cfg.perturbation,
                               lidar_model=cfg.lidar_model)
        elif self.world.scenario is not self.scenario:
            self.world.load(self.scenario)

    def set_stage(self, name: str) -> None:
        """Switch to the stage ``name`` (a scenario, or a comma list of them: the curriculum's next
        stage); nothing if it is the current one."""
        if name == self.stage_name:
            return
        self.stage_name, self.stage = name, load_stage(name)
        self._use(0)

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
        self.world = None

    def _observe(self):
        o = self.world.odom()
        self.pose, self.vel = (o.x, o.y, o.yaw), (o.v, o.w)
        self.scan = self.world.scan()
        self.replanned = False
        if self.replanner is not None and self.scenario.replan:     # a file may keep its path fixed
            e = self.encoder
            plan = self.replanner.step(self.world.t, self.pose, self.scan, e.plan, e.goals[e.goal_index:])
            if plan is not None:
                e.replace_plan(plan)
                self.replanned = True
        f = self.encoder.features(self.pose, self.scan)
        return self.encoder.encode(self.pose, self.vel, self.scan, f), f

    def reset(self, seed: int) -> np.ndarray:
        n = len(self.stage)
        self._use(int(seed) % n, int(seed) // n)        # a mixed stage: its items in turn, by seed
        w = self.world
        w.reset(seed)
        self.seed = seed
        # the robot's profile may be randomised per run (Perturbation.limit_scale): scale to it
        self.actions = self.action_set.scaled(w.profile)
        self.encoder.reset(w.plan, w.goals, self.scenario.goal_tolerance)
        if self.replanner is not None:
            self.replanner.reset()
            self.replanner.set_map(self.scenario.bounds, self.scenario.walls)   # as the sim's run start gives them
        obs, f = self._observe()
        self._progress = self._best = f.progress
        self._best_t = 0.0
        self.steps = 0
        self.ret = 0.0
        self.outcome: str | None = None
        self.reason: str | None = None
        self.recorder = RunRecorder(w)
        self.rewards: list[float] = []
        return obs

    @property
    def trajectory(self) -> list[list[float]]:
        """The episode's [[t, x, y, yaw], ...] so far, as the referee records a run."""
        return self.recorder.traj

    def step(self, action: int):
        """One control period under one of the agent's actions: ``(state, reward, terminated, truncated, info)``."""
        v, wz = self.actions[int(action)]
        return self.step_velocity(float(v), float(wz))

    def step_velocity(self, v: float, wz: float, world_ends_only: bool = False, stall_s: float = 0.0):
        """One control period under any command (what a planner sends). ``world_ends_only``: end on the
        world's outcomes alone, plus ``stall_s`` seconds without progress (reported as a timeout), as when
        the policy drives a robot rather than a training run; the reward is the same."""
        info = self.world.step(v, wz)
        obs, f = self._observe()
        w = self.world
        if self.replanned:                       # progress is measured along the new plan from here
            self._progress = self._best = f.progress
        if f.progress > self._best + 0.05:       # 5 cm farther along the path than ever: progress
            self._best, self._best_t = f.progress, w.t
        stalled = w.t - self._best_t
        r, terminated, reason = reward(f, self._progress, info.outcome, self.cfg.reward, stalled)
        if world_ends_only and terminated and reason not in (info.outcome, "stalled"):
            terminated, reason = False, None        # an agent's end: a deployed robot drives on
        if world_ends_only and not terminated and stall_s > 0 and stalled >= stall_s:
            terminated, reason = True, "stalled"
        self._progress = f.progress
        truncated = (not terminated) and info.outcome == TIMEOUT
        if truncated:
            reason = TIMEOUT
        self.steps += 1
        self.ret += r
        self.recorder.sample()
        self.rewards.append(r)
        if terminated or truncated:
            self.reason = reason
            self.outcome = OUTCOME_OF[reason]
        return obs, r, terminated, truncated, {"outcome": self.outcome, "reason": self.reason}


# ---------------------------------------------------------------- Gymnasium


class NavigationEnv(gym.Env):
    """``rlnav/Navigation-v0``: see the module's docstring. ``reset(seed=s)`` draws run ``s`` of the
    scenario; without a seed the runs follow each other from the last seed given."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: str = "train_stage2", render_mode: str | None = None, **kw):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r}: this env renders {self.metadata['render_modes']} only")
        cfg = EnvConfig.from_dict({"scenario": scenario, **kw})
        self.core = NavCore(cfg)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / cfg.dt)}
        self._view = None
        self.scale = self.core.encoder.scale
        c = cfg.encoding
        hi = np.ones(c.dim, dtype=np.float32)
        lo = -hi.copy()
        lo[1:2 + c.sectors] = 0.0
        if c.goal_features:
            lo[2 + c.sectors] = 0.0
        self.observation_space = gym.spaces.Box(lo, hi, dtype=np.float32)
        self.action_space = gym.spaces.Discrete(self.core.n_actions)
        self._next_seed = 0

    def _obs(self, state):
        return np.clip(state * self.scale, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._next_seed = int(seed)
        s = self._next_seed
        self._next_seed += 1
        return self._obs(self.core.reset(s)), {"seed": s}

    def step(self, action):
        state, r, term, trunc, info = self.core.step(int(action))
        return self._obs(state), float(r), bool(term), bool(trunc), info

    def render(self):
        """``rgb_array``: the world from above (rlnav/sim/render.py), with the path and the last scan."""
        if self.render_mode is None:
            return None
        from rlnav.sim.render import TopView
        core = self.core
        if self._view is None or self._view[0] is not core.scenario:
            self._view = (core.scenario, TopView(core.scenario.bounds))
        started = core.world.setup is not None
        return self._view[1].draw(core.world, core.encoder.plan if started else None,
                                  core.scan if started else None)

    def close(self):
        self.core.close()


def register() -> None:
    """Register ``rlnav/Navigation-v0`` (``import rlnav`` does it too, without importing this module)."""
    import rlnav
    rlnav.register_gym_env(gym)


register()
