"""``rlnav bench train``: the training figures (sample efficiency, SB3 beside ours, sim-to-real, throughput).

    rlnav bench train [--parts efficiency,sb3,throughput] [--configs default,paper] [--agents dqn,qlearning]
                      [--seeds 0,1,2] [--json OUT]

- ``efficiency``: for each configuration and agent, ``rlnav train`` in one process per seed, stopping
  once the greedy policy reaches ``target_success`` (90%) over ``eval_episodes`` (100) runs of the last
  stage (train_stage2 for ``paper``, the mixed stage for ``default``); the episodes and wall-clock seconds at that point, and their median over the
  seeds (a run that never gets there within its budget counts as its budget, marked ``not reached``).
  The budget is 600 episodes for ``default`` and 1,200 for ``paper`` unless ``--episodes`` says.
- ``sb3``: Stable-Baselines3's DQN with its default hyper-parameters on ``rlnav/Navigation-v0``
  (the default's last stage, the same state and actions) for as many environment steps as our median default run
  took, then 100 greedy runs on the same evaluation seeds: its success rate and wall-clock beside ours,
  as ratios, measured in this one run.
- ``simreal``: each sim-to-real randomisation (lidar noise and dropped beams, one period of latency,
  odometry drift, the profile's limits varied) trained into the default configuration (one seed): what
  it costs (episodes and wall-clock to 90% on the clean stage) and what it buys (greedy success over
  100 runs on the matching perturbed world, beside the plain default model's on the same world).
- ``throughput``: transitions per second the trainer ingests over Zenoh from K = 1 and K = 2 worker
  processes (updates off, so the figure is the bus and the decoding), and gradient updates per second
  of the learner on a full buffer (batch 64 and the configured one).
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np

from rlnav.log import progress


def add_arguments(p) -> None:
    p.add_argument("--parts", default="efficiency,sb3,throughput",
                   help="comma-separated: efficiency, sb3, simreal, throughput")
    p.add_argument("--configs", default="default,paper")
    p.add_argument("--agents", default="dqn,qlearning")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--episodes", type=int, default=None, help="episode budget of each run (default 600 / 1200)")
    p.add_argument("--throughput-seconds", type=float, default=20.0)
    p.add_argument("--sb3-steps", type=int, default=20_000,
                   help="SB3's steps when the efficiency part did not run (else: our median run's)")
    p.add_argument("--ours-model", default=None, help="our model to score beside SB3 when efficiency did not run")
    p.add_argument("--ours-wall-s", type=float, default=0.0, help="its training wall-clock (s)")
    p.add_argument("--simreal", default=",".join(SIMREAL), help="randomisations to measure (simreal part)")
    p.add_argument("--baseline-model", default="models/dqn_default.rlnav",
                   help="the plain default model the randomised ones are compared with (simreal part)")
    p.add_argument("--run-dir", default="runs/bench-train")
    p.add_argument("--json", default=None, help="write every figure here")


BUDGET = {"default": 600, "paper": 1200}


def efficiency(configs, agents, seeds, episodes, run_dir, say=print, done=lambda: None) -> dict:
    """``done()`` after each training run."""
    from rlnav.agent.config import preset
    from services.trainer.train import train_in_process
    out = {}
    for name in configs:
        for agent in agents:
            budget = episodes or BUDGET.get(name, 600)
            runs = []
            for seed in seeds:
                cfg = preset(name, agent).replace(seed=seed, episodes=budget, stop_at_target=True)
                t0 = time.process_time()
                s = train_in_process(cfg, f"bench-{agent}-{name}-s{seed}", f"{run_dir}/{agent}-{name}-s{seed}",
                                     None, progress=False, say=say)
                solved = s["solved"]
                runs.append({"seed": seed, "reached": solved is not None,
                             "episodes": solved["episode"] if solved else budget,
                             "wall_s": solved["wall_s"] if solved else s["wall_s"],
                             "cpu_s": solved["cpu_s"] if solved else round(time.process_time() - t0, 1),
                             "steps": s["transitions"],
                             "best_success": s["best"].get("success"), "steps_per_s": s["steps_per_s"],
                             "model": s["out"]})
                say(f"[bench] {agent} {name} seed {seed}: " + _words(runs[-1]))
                done()
            med = {k: statistics.median(r[k] for r in runs) for k in ("episodes", "wall_s", "cpu_s", "steps")}
            out[f"{agent}/{name}"] = {"budget": budget, "runs": runs, "median": med,
                                      "reached": sum(r["reached"] for r in runs)}
            say(f"[bench] {agent} {name}: median {med['episodes']:.0f} episodes, {med['wall_s']:.0f} s "
                f"({out[f'{agent}/{name}']['reached']}/{len(runs)} seeds reached 90%)")
    return out


def _words(r) -> str:
    return (f"{'reached 90% at' if r['reached'] else 'not reached in'} {r['episodes']} episodes, {r['wall_s']:.0f} s "
            f"wall ({r['cpu_s']:.0f} s CPU), {r['steps']} steps, best {r['best_success']}")


def sb3(steps: int, ours: dict | None, seed: int = 0, say=print) -> dict:
    """SB3 DQN (its defaults) on the Gym env of the default configuration (same state, actions, reward)
    for ``steps`` environment steps, then 100 greedy runs on the evaluation seeds, scored like ours under
    the same ends (``ours``: {"model": path, "wall_s": training seconds})."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import DQN

    import rlnav.sim.env  # noqa: F401
    from rlnav.agent.config import preset
    from rlnav.agent.model import ModelFile
    from services.trainer.evaluation import Evaluator
    torch.set_num_threads(1)
    cfg = preset("default")
    kw = {"scenario": cfg.curriculum.stages[-1], "actions": cfg.actions, "encoding": cfg.encoding.to_dict(),
          "reward": cfg.reward.to_dict()}
    env = gym.make("rlnav/Navigation-v0", **kw)
    t0 = time.perf_counter()
    model = DQN("MlpPolicy", env, seed=seed, verbose=0)
    model.learn(total_timesteps=int(steps))
    wall = time.perf_counter() - t0
    ev_env = gym.make("rlnav/Navigation-v0", **kw).unwrapped
    reached = 0
    for i in range(100):
        obs, _ = ev_env.reset(seed=cfg.evaluation.eval_seed + i)
        while True:
            a, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = ev_env.step(int(a))
            if term or trunc:
                break
        reached += info["outcome"] == "reached"
    res = {"steps": int(steps), "sb3_wall_s": round(wall, 1), "sb3_success": reached / 100,
           "scored": f"bare greedy policy, training ends, 100 runs of {kw['scenario']} (seeds 1,000,000+)"}
    if ours:
        ev = Evaluator(cfg)
        mine = ev.evaluate(ModelFile.load(ours["model"]), cfg.curriculum.stages[-1], 100, as_trained=True)["success"]
        ev.close()
        res.update(ours_success=mine, ours_wall_s=ours["wall_s"],
                   success_ratio_ours_over_sb3=round(mine / res["sb3_success"], 2) if res["sb3_success"] else None,
                   wall_ratio_sb3_over_ours=round(wall / max(ours["wall_s"], 1e-9), 2))
    say(f"[bench] SB3 DQN defaults, {steps} steps: {res['sb3_success']:.0%} greedy success over 100 runs, "
        f"{wall:.0f} s" + (f"; ours {res['ours_success']:.0%}, {ours['wall_s']:.0f} s" if ours else ""))
    env.close()
    return res


# randomisation while training (fields of the config's randomisation section) -> the perturbed world
# it is evaluated on
SIMREAL = {
    "lidar": ({"lidar_noise": 0.03, "lidar_dropout": 0.1}, {"lidar": {"noise_std": 0.03, "dropout": 0.1}}),
    "latency": ({"latency_steps": 1}, {"perturbation": {"latency_steps": 1}}),
    "odom_drift": ({"odom_drift": 0.05}, {"perturbation": {"odom_drift": 0.05}}),
    "limits": ({"limit_scale": (0.5, 1.0)}, {"perturbation": {"limit_scale": (0.5, 0.7)}}),
}


def _perturbed(world: dict):
    from rlnav.sim.world import LidarConfig, Perturbation
    lidar = LidarConfig(**world["lidar"]) if "lidar" in world else None
    pert = Perturbation(**world["perturbation"]) if "perturbation" in world else None
    return lidar, pert


def simreal(which, seed, episodes, run_dir, baseline_model: str | None, say=print) -> dict:
    from rlnav.agent.config import preset
    from rlnav.agent.model import ModelFile
    from services.trainer.evaluation import Evaluator
    from services.trainer.train import train_in_process
    base_cfg = preset("default").replace(seed=seed, episodes=episodes or 600, stop_at_target=True)
    out = {}
    baseline = None
    if baseline_model is None:
        s = train_in_process(base_cfg, f"bench-simreal-none-s{seed}", f"{run_dir}/simreal-none-s{seed}", None,
                             progress=False, say=say)
        baseline_model = s["out"]
        out["none"] = {"episodes": (s["solved"] or {}).get("episode"), "wall_s": (s["solved"] or {}).get("wall_s")}
    baseline = ModelFile.load(baseline_model)
    for name in which:
        train_kw, world = SIMREAL[name]
        cfg = base_cfg.replace(**train_kw)
        s = train_in_process(cfg, f"bench-simreal-{name}-s{seed}", f"{run_dir}/simreal-{name}-s{seed}", None,
                             progress=False, say=say)
        lidar, pert = _perturbed(world)
        ev = Evaluator(base_cfg, lidar=lidar, perturbation=pert)
        robust = ev.evaluate(ModelFile.load(s["out"]), "train_stage2", 100)["success"]
        plain = ev.evaluate(baseline, "train_stage2", 100)["success"]
        ev.close()
        out[name] = {"train": train_kw, "eval_world": world, "episodes_to_90": (s["solved"] or {}).get("episode"),
                     "wall_s_to_90": (s["solved"] or {}).get("wall_s"), "best_clean_success": s["best"].get("success"),
                     "perturbed_success_randomised": robust, "perturbed_success_plain": plain}
        say(f"[bench] sim-to-real {name}: trained with {train_kw}: 90% at episode "
            f"{out[name]['episodes_to_90']} ({out[name]['wall_s_to_90']} s); on {world}: {robust:.0%} vs the plain "
            f"model's {plain:.0%}")
    return out


def throughput(seconds: float, say=print) -> dict:
    import tempfile
    import threading

    from rlnav.agent.actions import ActionSet
    from rlnav.agent.config import preset
    from rlnav.agent.dqn import DQN
    from rlnav.agent.encoding import Encoder
    from rlnav.agent.replay import ReplayBuffer
    from rlnav.bus import Bus
    from rlnav.procs import Supervisor, rlnav_argv, start_router
    from rlnav.runtime import set_torch_threads
    from services.trainer.files import RunFiles
    from services.trainer.loop import train
    from services.trainer.run import Run
    from services.trainer.service import TrainerNode

    def quiet(*a, **k):
        pass

    out = {}
    cfg = preset("default").replace(learning_starts=10**9, episodes=10**9, eval_every=10**9,
                                    stage_check_every=10**9, **{"curriculum.stages": ("train_stage2",)})
    for k in (1, 2):
        with Supervisor(quiet=True) as sup, tempfile.TemporaryDirectory() as d:
            ep = start_router(sup)
            with Bus(connect=[ep]) as bus:
                run = Run(cfg, "bench-throughput", RunFiles(d), say=quiet)
                node = TrainerNode(bus, run, say=quiet)
                for i in range(k):
                    sup.start(f"bench{i}", rlnav_argv("worker", "--robot", f"bench{i}", "--connect", ep), restart=False)
                stop = threading.Event()
                learner = threading.Thread(target=train, args=(run, node, stop))
                learner.start()
                end = time.monotonic() + 60
                while run.transitions == 0 and time.monotonic() < end:
                    time.sleep(0.05)
                n0, t0 = run.transitions, time.perf_counter()
                time.sleep(seconds)
                rate = (run.transitions - n0) / (time.perf_counter() - t0)
                stop.set()
                learner.join()
                out[f"transitions_per_s_K{k}"] = round(rate, 1)
                out[f"dropped_K{k}"] = run.dropped + node.transitions.overflow
                say(f"[bench] trainer ingests {rate:.0f} transitions/s over Zenoh from {k} worker(s)")
                node.close()
    set_torch_threads(1)
    base = preset("default")
    dim, n_actions = base.encoding.dim, len(ActionSet.named(base.actions))
    rng = np.random.default_rng(0)
    for bs in sorted({64, base.algorithm.batch_size}):
        dqn = DQN(base.algorithm, dim, n_actions, Encoder(base.encoding).scale)
        buf = ReplayBuffer(6000, dim)
        for _ in range(6000):
            buf.add(rng.random(dim), int(rng.integers(n_actions)), 0.0, rng.random(dim), False, 0.99)

        def update():
            dqn.update(buf.sample(bs))
            dqn.update_target()
        for _ in range(200):
            update()
        t0 = time.perf_counter()
        for _ in range(1000):
            update()
        rate = 1000 / (time.perf_counter() - t0)
        out[f"updates_per_s_batch{bs}"] = round(rate, 1)
        say(f"[bench] learner: {rate:.0f} gradient updates/s at batch {bs} (64-128-32 net, torch, 1 thread)")
    return out


def run(args) -> int:
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    res: dict = {"machine": {"cpus": __import__("os").cpu_count()}}
    configs, agents = [c for c in args.configs.split(",") if c], [a for a in args.agents.split(",") if a]
    # a bar of the training runs of efficiency and of each other part
    bar = progress(("efficiency" in parts) * len(configs) * len(agents) * len(seeds)
                   + sum(p in parts for p in ("sb3", "simreal", "throughput")), "bench train", unit="measurement")
    if "efficiency" in parts:
        res["efficiency"] = efficiency(configs, agents, seeds, args.episodes, args.run_dir, done=bar.update)
    if "sb3" in parts:
        ours = None
        eff = res.get("efficiency", {}).get("dqn/default")
        steps = args.sb3_steps
        if eff:       # the median run of our default configuration: its steps, its model, its time
            mid = sorted(eff["runs"], key=lambda r: r["steps"])[len(eff["runs"]) // 2]
            steps, ours = mid["steps"], {"model": mid["model"], "wall_s": mid["wall_s"]}
        elif args.ours_model:
            ours = {"model": args.ours_model, "wall_s": args.ours_wall_s}
        res["sb3"] = sb3(steps, ours)
        bar.update()
    if "simreal" in parts:
        import os
        base = args.baseline_model if args.baseline_model and os.path.exists(args.baseline_model) else None
        res["simreal"] = simreal([x for x in args.simreal.split(",") if x], seeds[0], args.episodes, args.run_dir, base)
        bar.update()
    if "throughput" in parts:
        res["throughput"] = throughput(args.throughput_seconds)
        bar.update()
    bar.close()
    print(json.dumps(res, indent=1))
    if args.json:
        from rlnav.runtime import atomic_write
        atomic_write(args.json, json.dumps(res, indent=1))
    return 0
