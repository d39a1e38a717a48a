"""The learning code: a DQN update moves Q toward the Bellman target, Q-learning learns a corridor
through the training loop, n-step returns, prioritized replay, bad transitions dropped and counted,
checkpoints round trip and refusal of bad ones (never half-loaded), the kept model's rule, and two
trainings of one seed give the same weights."""

import hashlib
import json
import threading
import time

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from rlnav.agent.config import Algorithm, preset  # noqa: E402
from rlnav.agent.dqn import DQN  # noqa: E402
from rlnav.agent.encoding import Encoder  # noqa: E402
from rlnav.agent.model import ModelError, ModelFile  # noqa: E402
from rlnav.agent.replay import Batch, NStep, PrioritizedReplay  # noqa: E402
from rlnav.runtime import set_torch_threads  # noqa: E402
from services.trainer.files import RunFiles  # noqa: E402
from services.trainer.loop import Step, keep_best, train  # noqa: E402
from services.trainer.run import Run, pack_checkpoint, unpack_checkpoint  # noqa: E402

set_torch_threads(1)       # as the trainer does: a tiny net gains nothing from more, and a busy machine loses


def fixed_batch(n=64, seed=0):
    rng = np.random.default_rng(seed)
    return Batch(obs=rng.uniform(0, 3, (n, 14)).astype(np.float32), action=rng.integers(0, 3, n),
                 reward=rng.normal(0, 1, n).astype(np.float32), next_obs=rng.uniform(0, 3, (n, 14)).astype(np.float32),
                 done=(rng.random(n) < 0.2).astype(np.float32), discount=np.full(n, 0.99, np.float32),
                 weight=np.ones(n, np.float32), index=np.arange(n))


@pytest.mark.parametrize("double, dueling, huber", [(False, False, False), (True, True, True)])
def test_dqn_update_moves_q_toward_the_bellman_target(double, dueling, huber):
    dqn = DQN(Algorithm(double=double, dueling=dueling, huber=huber, lr=3e-3, target_update=10_000), 14, 3,
              Encoder().scale)
    b = fixed_batch()
    obs, act = torch.from_numpy(b.obs), torch.from_numpy(b.action)
    with torch.no_grad():
        nxt = torch.from_numpy(b.next_obs)
        q_next = dqn.target(nxt)
        a_next = (dqn.q(nxt) if double else q_next).argmax(1, keepdim=True)
        y = torch.from_numpy(b.reward) + 0.99 * (1 - torch.from_numpy(b.done)) * q_next.gather(1, a_next).squeeze(1)

    def err():
        with torch.no_grad():
            return float((dqn.q(obs).gather(1, act[:, None]).squeeze(1) - y).pow(2).mean())

    e0 = err()
    loss, td = dqn.update(b)
    assert err() < e0
    assert loss > 0 and td.shape == (64,)
    for _ in range(50):          # the target net is frozen (target_update 10000): y does not move
        dqn.update(b)
        dqn.update_target()
    assert err() < 0.5 * e0


def test_target_network_is_copied_every_c_updates():
    dqn = DQN(Algorithm(target_update=3), 14, 3, Encoder().scale)
    b = fixed_batch()
    t0 = dqn.target.named_numpy()["out.weight"].copy()
    for _ in range(2):
        dqn.update(b)
        dqn.update_target()
    assert np.array_equal(dqn.target.named_numpy()["out.weight"], t0)
    dqn.update(b)
    dqn.update_target()
    assert np.array_equal(dqn.target.named_numpy()["out.weight"], dqn.q.named_numpy()["out.weight"])


class Scripted:
    """The loop's actors from a list of passes (lists of steps); sets ``stop`` once they are used up."""
    max_updates = 10 ** 9

    def __init__(self, passes):
        self.passes = iter(passes)
        self.stop = threading.Event()
        self.published = []

    def act(self, run):
        steps = next(self.passes, None)
        if steps is None:
            self.stop.set()
            return []
        return steps

    def publish(self, kind, payload):
        self.published.append((kind, payload))


def run_of(cfg, tmp_path, name="run") -> Run:
    return Run(cfg, name, RunFiles(tmp_path / name), say=lambda *a, **k: None)


def corridor_obs(pos: int) -> np.ndarray:
    """State of cell ``pos`` of a 1-D corridor, written as an encoded state (path distance = 0.2 * pos)."""
    o = np.full(14, 3.5, np.float32)
    o[0], o[1] = 0.0, 0.2 * pos
    return o


def test_qlearning_learns_a_tiny_deterministic_corridor_through_the_loop(tmp_path):
    """Cells 0..4; action 0 steps forward, 1 back, 2 stays. Cell 4 is the goal (+10, terminal),
    stepping back from cell 0 fails (-10, terminal), every other step costs 0.1."""
    cfg = preset("paper", "qlearning").replace(q_alpha=0.5, gamma=0.9, learning_starts=10**9, episodes=10**6)
    run = run_of(cfg, tmp_path)
    rng = np.random.default_rng(0)

    def episodes():
        for _ in range(300):
            pos = int(rng.integers(0, 4))
            for t in range(30):
                a = int(rng.integers(3)) if rng.random() < 0.3 else run.qtable.act(corridor_obs(pos))
                nxt = pos + (1 if a == 0 else -1 if a == 1 else 0)
                r, term = (10.0, True) if nxt >= 4 else (-10.0, True) if nxt < 0 else (-0.1, False)
                ended = term or t == 29
                yield [Step("corridor", corridor_obs(pos), a, r, corridor_obs(max(nxt, 0)), term, ended,
                            {"length": t + 1} if ended else None)]
                pos = nxt
                if ended:
                    break

    actors = Scripted(episodes())
    train(run, actors, actors.stop)
    assert run.episodes == 300 and [kind for kind, _ in actors.published] == ["episode"] * 300
    assert [run.qtable.act(corridor_obs(p)) for p in range(4)] == [0, 0, 0, 0]
    # Q(3, forward) = 10 exactly (terminal); Q(2, forward) = -0.1 + 0.9 * 10
    assert run.qtable.values(corridor_obs(3))[0] == pytest.approx(10.0, abs=0.01)
    assert run.qtable.values(corridor_obs(2))[0] == pytest.approx(8.9, abs=0.05)
    m = run.model()
    assert m.agent == "qlearning" and len(m.qkeys) == 4      # cells 0..3; the goal cell is never left
    run.close()


def test_n_step_returns_and_their_discount():
    ns = NStep(3, 0.5)
    o = [np.full(2, i, np.float32) for i in range(6)]
    out = []
    for i in range(4):
        out += ns.push(o[i], 0, 1.0, o[i + 1], False, False)
    assert len(out) == 2
    obs, a, R, nxt, done, disc = out[0]
    assert obs[0] == 0 and R == pytest.approx(1 + 0.5 + 0.25) and nxt[0] == 3 and disc == pytest.approx(0.125)
    out = ns.push(o[4], 0, 2.0, o[5], True, True)        # terminal: flush what is pending
    assert [x[0][0] for x in out] == [2, 3, 4]
    assert out[-1][2] == pytest.approx(2.0) and out[-1][4] is True and out[-1][5] == pytest.approx(0.5)
    assert out[0][2] == pytest.approx(1 + 0.5 * 1 + 0.25 * 2)


def test_prioritized_replay_samples_by_priority():
    buf = PrioritizedReplay(100, 2, seed=0)
    for i in range(10):
        buf.add(np.zeros(2), 0, 0.0, np.zeros(2), False, 0.99)
    buf.update_priorities(np.arange(10), np.r_[np.full(9, 1e-6), 100.0])
    b = buf.sample(64)
    assert (b.index == 9).mean() > 0.9
    assert b.weight.max() == pytest.approx(1.0) and (b.weight > 0).all()
    buf.update_priorities(np.arange(10), np.ones(10))
    assert len(set(buf.sample(200).index.tolist())) == 10


def test_bad_transitions_are_dropped_and_counted(tmp_path):
    run = run_of(preset("paper").replace(episodes=10**6), tmp_path)
    good = np.zeros(14, np.float32)
    bad_nan = good.copy()
    bad_nan[3] = np.nan
    bad = [(np.zeros(13, np.float32), 1, 0.5, good), (bad_nan, 1, 0.5, good), (good, 3, 0.5, good),
           (good, -1, 0.5, good), (good, 1, float("inf"), good), (good, 1, 0.5, np.full(14, np.inf)),
           ("nope", 1, 0.5, good), (good, 1.5, 0.5, good)]
    actors = Scripted([[Step("w", good, 1, 0.5, good, False, False)] + [Step("w", *b, False, False) for b in bad]])
    train(run, actors, actors.stop)
    assert (run.transitions, run.dropped, len(run.buffer)) == (1, 8, 1)
    run.close()


def random_steps(run, n, seed=0):
    rng = np.random.default_rng(seed)
    D = run.obs_dim
    return [[Step("w", rng.uniform(0, 3, D).astype(np.float32), int(rng.integers(3)), float(rng.normal()),
                  rng.uniform(0, 3, D).astype(np.float32), False, i % 50 == 49)] for i in range(n)]


def trained_run(cfg, tmp_path, name="run", steps=300) -> Run:
    run = run_of(cfg.replace(episodes=10**6), tmp_path, name)
    actors = Scripted(random_steps(run, steps))
    train(run, actors, actors.stop)
    run.episodes, run.stage = 6, 1
    return run


def test_checkpoint_round_trip(tmp_path):
    cfg = preset("default").replace(learning_starts=64)
    run = trained_run(cfg, tmp_path)
    assert run.updates > 100
    run.evals = [{"episode": 5, "success": 0.5}]
    data = run.checkpoint()
    again = run_of(cfg.replace(episodes=10**6), tmp_path, "again")
    again.restore(data)
    assert (again.updates, again.episodes, again.transitions, again.stage) == (run.updates, run.episodes, run.transitions, 1)
    assert again.evals == run.evals and again.wall_before > 0
    for k, v in run.dqn.q.named_numpy().items():
        assert np.array_equal(v, again.dqn.q.named_numpy()[k])
    s1, s2 = run.dqn.opt.state_dict(), again.dqn.opt.state_dict()
    for i in s1["state"]:
        assert torch.equal(s1["state"][i]["exp_avg_sq"], s2["state"][i]["exp_avg_sq"])
    assert again.epsilon() == run.epsilon()
    # with the buffer
    third = run_of(cfg, tmp_path, "third")
    third.restore(run.checkpoint(with_buffer=True))
    assert len(third.buffer) == len(run.buffer) and np.array_equal(third.buffer.obs[:10], run.buffer.obs[:10])


def test_bad_checkpoints_are_refused_and_nothing_is_half_loaded(tmp_path):
    cfg = preset("default").replace(learning_starts=64)
    data = trained_run(cfg, tmp_path).checkpoint()
    fresh = run_of(cfg, tmp_path, "fresh")
    before = fresh.dqn.q.named_numpy()
    for bad in (data[: len(data) // 2], data[:-1], b"", b"\x93garbage"):
        with pytest.raises(ModelError, match="truncated|not"):
            fresh.restore(bad, "ckpt")
    other = run_of(cfg.replace(hidden=(32, 32)), tmp_path, "other")
    with pytest.raises(ModelError, match="hidden=\\[64, 128, 32\\].*\\[32, 32\\]"):
        other.restore(data, "ckpt")
    # a checkpoint whose layer shapes lie about its config: refused by the shape check
    body = unpack_checkpoint(data)
    body["dqn"]["q"]["fc1.weight"] = np.zeros((128, 60), np.float32)
    with pytest.raises(ModelError, match="configured network"):
        fresh.restore(pack_checkpoint(body), "ckpt")
    after = fresh.dqn.q.named_numpy()
    assert all(np.array_equal(before[k], after[k]) for k in before) and fresh.updates == 0


def test_the_kept_model_is_the_closest_to_the_path_among_the_near_best_successes(tmp_path):
    published = []
    run = run_of(preset("default").replace(select_margin=0.02), tmp_path, "t")

    def evaluated(episode, success, deviation):
        keep_best(run, {"success": success, "deviation": deviation, "episode": episode, "runs": 100,
                        "data": f"model {episode}".encode()}, lambda kind, data: published.append(data))
        return run.files.out.read_bytes().decode(), run.best["episode"]

    assert evaluated(1, 0.90, 0.30) == ("model 1", 1)
    assert evaluated(2, 0.91, 0.50) == ("model 1", 1)       # within 0.02 of the best success, and closer
    assert evaluated(3, 0.93, None) == ("model 2", 2)       # 0.90 is out now: 2 is the closest left
    assert evaluated(4, 0.93, 0.45) == ("model 4", 4)
    assert evaluated(5, 0.92, 0.45) == ("model 4", 4)       # as close, less successful: never kept
    assert [c["episode"] for c in run.candidates] == [4]
    assert published == [b"model 1", b"model 2", b"model 4"]
    # candidates survive a checkpoint
    run.save_checkpoint()
    again = Run(run.cfg, "t", run.files, say=lambda *a: None)
    assert again.resume() and [c["episode"] for c in again.candidates] == [4]
    run.close()
    # without a margin only equal successes tie, and the closer one wins them
    exact = run_of(preset("paper"), tmp_path, "p")
    for episode, success, deviation, data in ((1, 0.9, 0.2, b"a"), (2, 0.91, 0.5, b"b"), (3, 0.91, 0.4, b"c")):
        keep_best(exact, {"success": success, "deviation": deviation, "episode": episode, "runs": 100, "data": data},
                  lambda kind, data: None)
    assert exact.files.out.read_bytes() == b"c"
    exact.close()


def weights_digest(path) -> str:
    m = ModelFile.load(path)
    h = hashlib.sha256()
    for k in sorted(m.params):
        h.update(k.encode() + np.ascontiguousarray(m.params[k], "<f4").tobytes())
    return h.hexdigest()


def test_two_trainings_of_one_seed_give_the_same_weights(tmp_path):
    """The whole loop in one process (acting, n-step, replay, updates, the target copy, the greedy
    evaluations through the planner and the kept model) is a function of its seed."""
    from services.trainer.train import train_in_process
    cfg = preset("default").replace(seed=5, episodes=6, learning_starts=200, batch_size=32, target_update=50,
                                    eval_every=3, eval_quick=2, eval_episodes=2,
                                    **{"curriculum.stages": ("train_stage2",)})
    digests, logs = [], []
    for name in ("a", "b"):
        train_in_process(cfg, name, str(tmp_path / name), None, progress=False, say=lambda *a: None)
        digests.append(weights_digest(tmp_path / name / "best.rlnav"))
        logs.append([(r["episode"], r["reward"], r["length"]) for r in map(json.loads,
                     (tmp_path / name / "episodes.jsonl").read_text().splitlines())])
    assert digests[0] == digests[1] and logs[0] == logs[1]
    other = cfg.replace(seed=6)
    train_in_process(other, "c", str(tmp_path / "c"), None, progress=False, say=lambda *a: None)
    assert weights_digest(tmp_path / "c" / "best.rlnav") != digests[0]     # the seed does matter


@pytest.mark.slow
def test_the_default_agent_learns_train_stage2(tmp_path):
    """The default configuration on train_stage2 alone, in 150 episodes (seed 1), the loop's greedy
    evaluation (20 runs) every 25 episodes keeping the best: the kept model reaches 80% or more of 50
    greedy runs through the planner, on seeds no evaluation chose it on. 150 is the smallest budget that
    clears 80% with a margin: seed 1's evaluations were 0.8, 0.65, 0.95, 1.0, 1.0 at 100 to 200 episodes
    (seed 0: 0.55 at 100, 0.9 at 200; seed 2: 0.75 at 150, so a seed does matter)."""
    from services.trainer.evaluation import Evaluator
    from services.trainer.train import train_in_process
    cfg = preset("default").replace(seed=1, episodes=150, eval_every=25, eval_quick=20, eval_episodes=20,
                                    **{"curriculum.stages": ("train_stage2",)})
    t0, cpu0 = time.perf_counter(), time.process_time()
    summary = train_in_process(cfg, "learns", str(tmp_path / "run"), None, progress=False, say=lambda *a: None)
    held_out = Evaluator(cfg.replace(eval_seed=2_000_000))    # seeds past training's and the loop's evaluations
    try:
        ev = held_out.evaluate(ModelFile.load(summary["out"]), "train_stage2", 50)
    finally:
        held_out.close()
    print(f"\nLEARNS: {summary['episodes']} episodes in {time.perf_counter() - t0:.0f} s "
          f"({time.process_time() - cpu0:.0f} s CPU); loop's evaluations "
          f"{[(e['episode'], e['success']) for e in summary['evals']]}; kept model {ev['success']:.0%} of 50 "
          f"held-out runs {ev['outcomes']}")
    assert ev["success"] >= 0.8, (ev, summary["evals"])
