"""``rlnav sim``: the simulated robot on the bus, in real time or in lockstep (docs/protocol.md).

Publishes ``odom``, ``scan``, ``plan``, ``goal`` (1 Hz and on change), ``episode`` events and the
ground truth ``truth`` (pose and boxes, for evaluation and the dashboard); obeys ``cmd_vel``. A goal
published on ``rlnav/<robot>/goal`` by anyone else replaces the current run's goal (planned anew).
A ``get`` on ``odom``, ``scan`` or ``episode`` answers with the latest odom, scan or run start, so a
client that joins late, or lost a sample, asks rather than waits.

In lockstep only a command for the latest state advances the world, one period: a command that says
which state it answers (``header.stamp``) and names another is ignored and counted, so no answer can
be taken twice or for the wrong state, however late it comes.

``--robots robot0,robot1,...`` hosts several robots in one world (``SharedSim``), each on its own keys
as above, each an obstacle in the others' lidar; in lockstep the world steps once every robot has
answered its latest state.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
import time

import numpy as np

from rlnav import messages as msg
from rlnav.bus import Bus, add_bus_args
from rlnav.messages import Episode, Goal, Path, Twist
from rlnav.profile import PROFILES, get_profile
from rlnav.protocol import RobotKeys
from rlnav.runtime import stop_on_signals
from rlnav.scenario import RunSetup, ScenarioError, load_scenario
from rlnav.sim.run import CMD_TIMEOUT_S, RunRecorder
from rlnav.sim.shared import SharedWorld
from rlnav.sim.world import LIDAR_MODELS, LidarConfig, Perturbation, StepInfo, World
from rlnav.log import log

REPUBLISH_S = 1.0          # plan and goal: 1 Hz (Zenoh does not latch)
PAUSE_AFTER_OUTCOME_S = 1.0


class SimNode:
    """The sim on the bus. With several worlds (scenarios), the runs drive them in turn."""

    def __init__(self, bus: Bus, worlds: list[World], robot: str, base_seed: int, runs: int | None):
        self.worlds = worlds
        self.world = worlds[0]
        self.bus, self.keys = bus, RobotKeys(robot)
        self.robot = robot
        self.base_seed, self.runs = base_seed, runs
        self.run_index = -1
        self.clock = 0.0            # simulated seconds since this process started (lockstep stamps)
        self.lockstep = False
        self._last_plan_pub = -math.inf
        self._last_status_pub = -math.inf
        self._goal_box = bus.inbox(self.keys.goal, maxsize=4, remote_only=True)
        self.state_stamp: float | None = None    # the stamp of the latest odom and scan
        self.ignored_cmds = 0                    # lockstep: commands for another state than the latest
        self.steps = 0
        self.work_s: collections.deque = collections.deque(maxlen=1000)   # the latest steps' own time
        self.latest: dict[str, bytes] = {}       # key -> the payload a get answers with
        for key in (self.keys.odom, self.keys.scan, self.keys.episode):
            bus.serve_latest(key, lambda key=key: self.latest.get(key))

    # ------------------------------------------------------------ publishing

    def stamp(self) -> float:
        return self.clock if self.lockstep else time.time()

    def publish_plan_goal(self) -> None:
        w, st = self.world, self.stamp()
        self.bus.put(self.keys.plan, msg.encode_path(Path(stamp=st, points=w.plan)))
        gx, gy = w.goal
        self.bus.put(self.keys.goal, msg.encode_goal(Goal(stamp=st, x=gx, y=gy)))
        self._last_plan_pub = time.monotonic()

    def _put_latest(self, key: str, payload: bytes, reliable: bool = False) -> None:
        self.latest[key] = payload
        self.bus.put(key, payload, reliable=reliable)

    def publish_state(self) -> None:
        st = self.state_stamp = self.stamp()
        odom = self.world.odom(st)
        odom.run = self.run_index
        # both made before either goes: the scan's cast would otherwise run beside the odom's delivery
        # (the router's and the client's threads) on the same cores, and delay the state it completes
        odom, scan = msg.encode_odom(odom), msg.encode_scan(self.world.scan(st))
        self._put_latest(self.keys.odom, odom)
        self._put_latest(self.keys.scan, scan)
        if self.bus.listened(self.keys.truth):      # the dashboard's; a lockstep run has no use for it
            self.bus.put(self.keys.truth, msg.pack({**self.world.truth(), "stamp": st}))

    def maybe_republish(self) -> None:
        now = time.monotonic()
        if now - self._last_plan_pub >= REPUBLISH_S:
            self.publish_plan_goal()
        # the status on a clock of its own: a fast lockstep starts runs (and publishes their plans)
        # more often than once a second, which must not silence it
        if now - self._last_status_pub >= REPUBLISH_S:
            self._last_status_pub = now
            self.bus.put(self.keys.sim_status,
                         msg.pack({"dropped": dict(self.bus.dropped), "steps": self.steps, "run": self.run_index,
                                   "lockstep": self.lockstep, "scenario": self.world.scenario.name,
                                   "ignored_cmds": self.ignored_cmds, **self.work_ms()}),
                         reliable=True)

    def work_ms(self) -> dict:
        """The sim's own time per step over the latest 1,000 (the world's step, the record, the state
        made and sent; not the wait for a command), p50 and p99 in ms: beside ``rlnav bench sim``'s
        figure for the step alone, what running among the other processes costs it."""
        if not self.work_s:
            return {}
        p50, p99 = np.percentile(self.work_s, [50, 99]) * 1e3
        return {"step_work_ms": {"p50": round(float(p50), 4), "p99": round(float(p99), 4)}}

    def episode(self, event: str, **extra) -> None:
        w = self.world
        e = Episode(event=event, robot=self.robot, run=self.run_index, seed=w.seed,
                    scenario=w.scenario.name, stamp=self.stamp(), outcome=w.outcome if event == "outcome" else None,
                    time_s=w.t if event == "outcome" else None, extra=extra)
        payload = msg.encode_episode(e)
        if event == "start":
            self.latest[self.keys.episode] = payload
        self.bus.put(self.keys.episode, payload, reliable=True)

    # ------------------------------------------------------------ runs

    def next_seed(self) -> int:
        return self.base_seed + self.run_index + 1

    def next_run(self) -> bool:
        seed = self.next_seed()
        self.run_index += 1
        if self.runs is not None and self.run_index >= self.runs:
            return False
        self.world = self.worlds[self.run_index % len(self.worlds)]
        self.world.reset(seed)
        self.recorder = RunRecorder(self.world)
        # everything a planner needs to answer the run's states: they say which run they belong to
        self.episode("start", goals=[list(g) for g in self.world.goals], start=list(self.world.setup.start),
                     plan=self.world.plan.tolist(), bounds=[list(b) for b in self.world.scenario.bounds],
                     walls=[{"size": list(w.size[:2]), "position": list(w.position[:2]), "yaw": w.yaw}
                            for w in self.world.scenario.walls])
        self.publish_plan_goal()
        self.publish_state()
        return True

    def apply_goal_requests(self) -> None:
        """A goal from outside (dashboard, user) replaces the current run's goals."""
        for key, payload in self._goal_box.drain():
            try:
                g = msg.decode_goal(payload)
            except msg.DecodeError as e:
                self.bus.count_drop(key, e)
                continue
            w = self.world
            (x0, y0), (x1, y1) = w.scenario.bounds
            if not (x0 <= g.x <= x1 and y0 <= g.y <= y1):  # far goals made the planner's grid explode
                self.bus.count_drop(key, msg.DecodeError(f"goal ({g.x:g}, {g.y:g}) is outside the world's bounds"))
                continue
            setup = RunSetup(seed=w.seed, start=(w.x, w.y, w.yaw), goals=[(g.x, g.y)],
                             obstacles=w.setup.obstacles)
            t0 = w.t
            w.reset(w.seed, setup)
            w.t = t0  # keep the boxes where they were
            self.recorder = RunRecorder(w)
            self.publish_plan_goal()

    def step(self, cmd: Twist) -> bool:
        """One control period; publishes the new state; False when the run has ended."""
        began, t0 = time.perf_counter(), self.world.t
        going_on = self.stepped(self.world.step(cmd.v, cmd.w), t0)
        self.work_s.append(time.perf_counter() - began)
        return going_on

    def stepped(self, info: StepInfo, t0: float) -> bool:
        """What follows a step of the world from its time ``t0``: the clock, the record, the new state,
        the events; False when the run has ended."""
        w = self.world
        self.clock += w.t - t0
        self.steps += 1
        self.recorder.sample()
        if w.outcome is None or not self.lockstep:
            # in lockstep the next run's first state answers this cmd_vel: a scan of the ended run
            # would be answered too, and that command would move the next run's robot (runs after the
            # first would then start one period late, unlike the same seed run alone)
            self.publish_state()
        if info.goal_reached and w.outcome is None:
            self.publish_plan_goal()
        if w.outcome is not None:
            self.episode("outcome", record=self.recorder.record())
            return False
        return True

    # ------------------------------------------------------------ clocks

    def answers_latest(self, cmd: Twist) -> bool:
        """A command for the latest state; one that does not say which state it answers is taken for
        it (a client that answers each new scan once)."""
        return cmd.stamp is None or msg.stamp_to_dict(cmd.stamp) == msg.stamp_to_dict(self.state_stamp)

    def answer(self, key: str, payload: bytes) -> Twist | None:
        """Lockstep: a cmd_vel for the latest state, or None for one that is malformed (dropped and
        counted) or answers another state (ignored and counted)."""
        try:
            cmd = msg.decode_twist(payload)
        except msg.DecodeError as e:
            self.bus.count_drop(key, e)
            return None
        if not self.answers_latest(cmd):
            self.ignored_cmds += 1
            return None
        return cmd

    def run_lockstep(self, stop) -> None:
        self.lockstep = True
        cmd_box = self.bus.inbox(self.keys.cmd_vel, maxsize=1024, keep_latest=False)
        if not self.next_run():
            return
        while not stop.is_set():
            item = cmd_box.get(timeout=0.05)
            self.maybe_republish()
            self.apply_goal_requests()
            cmd = None if item is None else self.answer(*item)
            if cmd is not None and not self.step(cmd) and not self.next_run():
                return

    def run_realtime(self, stop) -> None:
        self.lockstep = False
        cmd = LatestCommand(self.bus, self.keys.cmd_vel)
        if not self.next_run():
            return
        tick = Ticker(self.world.dt)
        while tick.wait(stop):
            self.maybe_republish()
            self.apply_goal_requests()
            if not self.step(cmd.now()):
                # keep publishing for a second with the robot stopped, then the next run
                end = time.monotonic() + PAUSE_AFTER_OUTCOME_S
                while time.monotonic() < end and not stop.is_set():
                    stop.wait(tick.period)
                    self.publish_state()
                if not self.next_run():
                    return
                tick.restart()


class SharedSim:
    """Several robots in one world (rlnav/sim/shared.py), each a SimNode of its own on its own keys,
    each with its own run count, seeds and outcomes, stepped together.

    Real time: each period every robot whose run goes on moves under its latest command, then each
    publishes its state. A robot whose run has ended stands still for a second, publishing, as one
    robot's sim does, then starts its next run once no other robot stands on its start.

    Lockstep: the world steps one period once every robot whose run goes on has answered its latest
    state (the first answer counts; a later one, or one for another state, is ignored and counted), then
    each publishes its next state. A robot whose run has ended starts its next run on that step, as one
    robot's sim does, unless another robot stands on its start: it then stands where it stopped, waited
    for by no one, until a later step clears its start."""

    def __init__(self, bus: Bus, shared: SharedWorld, robots: list[str], base_seed: int, runs: int | None):
        self.shared = shared
        self.nodes = [SimNode(bus, [w], robot, base_seed, runs) for robot, w in zip(robots, shared.robots)]

    def run_realtime(self, stop) -> None:
        commands = [LatestCommand(n.bus, n.keys.cmd_vel) for n in self.nodes]
        resume_at: dict[int, float] = {}     # robots between two runs: when the next may start
        done = set()                          # robots whose runs are all made
        for i, n in enumerate(self.nodes):
            if not n.next_run():
                done.add(i)
        tick = Ticker(self.shared.robots[0].dt)
        while len(done) < len(self.nodes) and tick.wait(stop):
            between = list(resume_at)       # those whose run ended on an earlier tick
            driving = [i for i in range(len(self.nodes)) if i not in resume_at and i not in done]
            for i in driving:
                self.nodes[i].maybe_republish()
                self.nodes[i].apply_goal_requests()
            t0, moves = {}, {}
            for i in driving:
                cmd = commands[i].now()
                t0[i], moves[i] = self.nodes[i].world.t, (cmd.v, cmd.w)
            for i, info in self.shared.step(moves).items():
                if not self.nodes[i].stepped(info, t0[i]):
                    resume_at[i] = time.monotonic() + PAUSE_AFTER_OUTCOME_S
            for i in between:
                self.nodes[i].publish_state()
                if time.monotonic() >= resume_at[i] and self.start_is_clear(i):
                    del resume_at[i]
                    if not self.nodes[i].next_run():
                        done.add(i)

    def run_lockstep(self, stop) -> None:
        boxes = [n.bus.inbox(n.keys.cmd_vel, maxsize=1024, keep_latest=False) for n in self.nodes]
        answers: dict[int, Twist] = {}
        between: set[int] = set()            # run ended, start taken: no one waits for them
        done = set()
        for i, n in enumerate(self.nodes):
            n.lockstep = True
            if not n.next_run():
                done.add(i)
        while not stop.is_set():
            driving = [i for i in range(len(self.nodes)) if i not in between and i not in done]
            if not driving:                  # nothing moves, so no start is cleared any more
                if between:
                    log.warning(f"sim: {', '.join(self.nodes[i].robot for i in sorted(between))}: start taken for good")
                return
            for i in driving:
                self.nodes[i].maybe_republish()
                self.nodes[i].apply_goal_requests()
            unanswered = [i for i in driving if i not in answers]
            if unanswered:
                # wait on one robot that has not answered, then take what every robot sent
                first = boxes[unanswered[0]].get(timeout=0.05)
                for i in driving:
                    self.take_answers(i, ([first] if first and i == unanswered[0] else []) + boxes[i].drain(), answers)
                continue
            t0 = {i: self.nodes[i].world.t for i in driving}
            moves = {i: (answers[i].v, answers[i].w) for i in driving}
            answers.clear()
            ended = [i for i, info in self.shared.step(moves).items() if not self.nodes[i].stepped(info, t0[i])]
            for i in sorted(between | set(ended)):
                if self.start_is_clear(i):
                    between.discard(i)
                    if not self.nodes[i].next_run():
                        done.add(i)
                else:
                    between.add(i)

    def take_answers(self, i: int, items: list, answers: dict[int, Twist]) -> None:
        """Robot ``i``'s first command for its latest state, into ``answers``; the others counted."""
        n = self.nodes[i]
        for key, payload in items:
            cmd = n.answer(key, payload)
            if cmd is None:
                continue
            if i in answers:
                n.ignored_cmds += 1
            else:
                answers[i] = cmd

    def start_is_clear(self, i: int) -> bool:
        """Whether robot ``i``'s next run may start: no other robot stands on its start."""
        n = self.nodes[i]
        x, y, _ = n.world.scenario.draw(n.next_seed()).start
        return self.shared.clear_at(i, x, y)


class LatestCommand:
    """A robot's latest cmd_vel, zero once none has come for ``CMD_TIMEOUT_S`` (the base's watchdog)."""

    def __init__(self, bus: Bus, key: str):
        self.cmd, self.at = Twist(), -math.inf
        bus.on(key, msg.decode_twist, self._on_cmd, maxsize=8)

    def _on_cmd(self, key, t: Twist) -> None:
        self.cmd, self.at = t, time.monotonic()

    def now(self) -> Twist:
        return self.cmd if time.monotonic() - self.at <= CMD_TIMEOUT_S else Twist()


class Ticker:
    """Real time: one tick every ``period`` of wall time; one that falls far behind starts afresh."""

    def __init__(self, period: float):
        self.period = period
        self.restart()

    def restart(self) -> None:
        self.next = time.monotonic() + self.period

    def wait(self, stop) -> bool:
        """Wait for the next tick; False once ``stop`` is set."""
        if stop.is_set():
            return False
        delay = self.next - time.monotonic()
        if delay > 0:
            stop.wait(delay)
        self.next += self.period
        if self.next < time.monotonic() - self.period:  # fell far behind: do not spiral
            self.restart()
        return True


# ---------------------------------------------------------------- CLI


def add_world_arguments(p) -> None:
    """Options that shape the simulated world, shared by every command that builds one."""
    p.add_argument("--scenario", required=True,
                   help="scenario file or shipped name (scn1b); for rlnav sim a comma list drives them in turn")
    p.add_argument("--profile", default="burger_sim", choices=sorted(PROFILES), help="robot profile")
    p.add_argument("--period", type=float, default=0.1, help="control period in seconds (10 Hz)")
    p.add_argument("--beams", type=int, default=360, help="lidar beams")
    p.add_argument("--range-max", type=float, default=3.5, help="lidar maximum range (m)")
    p.add_argument("--lidar-noise", type=float, default=0.0, help="lidar range noise std (m)")
    p.add_argument("--lidar-dropout", type=float, default=0.0, help="probability of a dropped beam")
    p.add_argument("--lidar-model", default="analytic", choices=LIDAR_MODELS,
                   help="how the scan is cast: analytic (closed form against the boxes, within 1 mm of "
                        "PyBullet's) or pybullet (rayTestBatch)")


def world_from_args(args, scenario: str | None = None) -> World:
    sc = load_scenario(scenario or args.scenario)
    return World(sc, get_profile(args.profile), lidar_from_args(args), dt=args.period, perturbation=Perturbation(),
                 lidar_model=args.lidar_model)


def lidar_from_args(args) -> LidarConfig:
    if args.beams < 12 or args.beams > msg.MAX_BEAMS:
        raise ScenarioError(f"--beams must be in [12, {msg.MAX_BEAMS}]")
    return LidarConfig(beams=args.beams, range_max=args.range_max, noise_std=args.lidar_noise,
                       dropout=args.lidar_dropout)


def shared_world_from_args(args) -> SharedWorld:
    """The one world of ``--robots``: a scenario with a place for each robot."""
    if "," in args.scenario:
        raise ScenarioError("--robots: a shared world is one scenario, not a list")
    return SharedWorld(load_scenario(args.scenario), len(args.robots), get_profile(args.profile), lidar_from_args(args),
                       dt=args.period, seed=args.seed, lidar_model=args.lidar_model)


def robot_list(text: str) -> list[str]:
    names = [r.strip() for r in text.split(",")]
    if not all(names) or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"expected distinct robot names separated by commas, not {text!r}")
    return names


def add_arguments(p) -> None:
    add_world_arguments(p)
    add_bus_args(p)
    p.add_argument("--lockstep", action="store_true",
                   help="each cmd_vel advances one control period (else: real time)")
    p.add_argument("--seed", type=int, default=0, help="base seed: run i uses seed + i")
    p.add_argument("--runs", type=int, default=None, help="stop after this many runs (default: forever)")
    p.add_argument("--robots", type=robot_list, default=None, metavar="NAMES",
                   help="several robots in one world, a comma list (robot0,robot1): the i-th takes the "
                        "scenario's i-th place in its 'robots' section (--robot is not used)")


def run(args) -> int:
    if args.robots is not None:
        return run_shared(args)
    try:
        worlds = [world_from_args(args, s) for s in args.scenario.split(",")]
    except (ScenarioError, ValueError) as e:
        print(f"rlnav sim: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    with Bus.from_args(args) as bus:
        node = SimNode(bus, worlds, args.robot, args.seed, args.runs)
        log.info(f"sim {args.scenario} robot={args.robot} "
                 f"{'lockstep' if args.lockstep else 'real-time'} period={args.period}s")
        (node.run_lockstep if args.lockstep else node.run_realtime)(stop)
    for w in worlds:
        w.close()
    return 0


def run_shared(args) -> int:
    try:
        shared = shared_world_from_args(args)
    except (ScenarioError, ValueError) as e:
        print(f"rlnav sim: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    with Bus.from_args(args) as bus:
        sim = SharedSim(bus, shared, args.robots, args.seed, args.runs)
        log.info(f"sim {args.scenario} robots={','.join(args.robots)} in one world, "
                 f"{'lockstep' if args.lockstep else 'real-time'} period={args.period}s")
        (sim.run_lockstep if args.lockstep else sim.run_realtime)(stop)
    shared.close()
    return 0
