"""A short soak of the default ``rlnav up`` (trainer, workers, robot0's sim and planner): every process
alive and restarted never, nothing dropped, and no process growing by more than 10 MiB once its first
two minutes are over (the 30-minute figures: docs/reliability.md). And the two causes of the trainer's
growth, each held to its fix: the replay buffer's pages and the transitions that piled up in the inbox
while a greedy evaluation held the learner's loop."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import time

import pytest

from conftest import REPO


# In a fresh interpreter: in the test's own process, memory that earlier tests freed (malloc keeps it)
# can hold the buffer without any new page, whatever the buffer does.
_BUFFER_RSS = """
import json, sys
from rlnav.agent import replay

def rss_mib():       # anonymous memory: the code pages a first call touches are not the buffer's
    for line in open("/proc/self/status"):
        if line.startswith("RssAnon:"):
            return int(line.split()[1]) / 1024.0

def add():
    buf.add([0.5] * 30, 1, 0.1, [0.5] * 30, False, 0.99)

before = rss_mib()
buf = getattr(replay, sys.argv[1])(50_000, 30)
made = rss_mib()
for i in range(100):        # the first calls' own allocations, not the buffer's
    add()
warm = rss_mib()
for i in range(buf.capacity - 100):
    add()
print(json.dumps([made - before, rss_mib() - warm]))
"""


@pytest.mark.parametrize("name", ["ReplayBuffer", "PrioritizedReplay"])
def test_a_replay_buffer_takes_its_memory_when_made_not_as_it_fills(name):
    r = subprocess.run([sys.executable, "-c", _BUFFER_RSS, name], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    made, filling = json.loads(r.stdout.splitlines()[-1])
    assert made >= 11.0, made           # 2 x 5.7 MiB of observations
    assert filling < 2.0, filling


class FakeBus:
    """What TrainerNode and WorkerNode use of a Bus, with no router: puts are kept."""

    def __init__(self):
        self.puts: list[tuple[str, bytes]] = []

    def inbox(self, key, maxsize=64, keep_latest=True):
        from rlnav.bus import Inbox
        return Inbox(maxsize, keep_latest)

    def liveliness(self, key):
        return queue.Queue()

    def declare_token(self, key):
        pass

    def put(self, key, payload, reliable=False):
        self.puts.append((key, payload))

    def count_drop(self, key, error):
        pass


def test_workers_are_told_to_wait_while_an_evaluation_holds_the_trainer(tmp_path):
    """A full greedy evaluation holds the learner's loop for minutes on a busy machine: transitions
    sent meanwhile would pile up in the inbox (2,900 batches, 45 MiB, in a 10-minute soak)."""
    pytest.importorskip("torch")
    from rlnav.agent.config import preset
    from rlnav.messages import unpack
    from rlnav.protocol import TrainerKeys
    from services.trainer.files import RunFiles
    from services.trainer.run import Run
    from services.trainer.service import TrainerNode
    cfg = preset("default").replace(**{"curriculum.stages": ("train_stage2",)})
    run = Run(cfg, "r", RunFiles(str(tmp_path), None), say=lambda *a: None)
    bus = FakeBus()
    node = TrainerNode(bus, run, say=lambda *a, **k: None)
    during = []
    try:
        run.evaluator.evaluate(run.model(), "train_stage2", 1,
                               on_episode=lambda rec: during.append(node.status()["accepting"]))
    finally:
        run.close()
    said = [unpack(p)["accepting"] for k, p in bus.puts if k == TrainerKeys.status]
    assert during == [False] and said == [False, True], (during, said)


def test_a_worker_starts_no_episode_while_the_trainer_is_not_accepting():
    """An episode shorter than a batch never reaches the wait between batches: the start waits too."""
    from services.trainer.worker import WorkerNode
    w = WorkerNode(FakeBus(), "w0", say=lambda *a, **k: None)
    w.actor, w.status_at = object(), time.monotonic()
    w.status = {"state": "running", "accepting": False}
    assert not w.ready()
    w.status = {"state": "running", "accepting": True}
    assert w.ready()


@pytest.mark.slow
def test_four_minute_soak_keeps_every_process_flat_after_two_minutes(tmp_path):
    out = tmp_path / "soak.json"
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "bench", "soak", "--minutes", "4", "--warmup", "20",
                        "--sample", "20", "--workers", "2", "--json", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["up_alive"] and not r["restarts"], r
    assert r["trainer_episodes"] > 0 and r["robot_outcomes"] >= 0
    assert not any(r["dropped"].values()), r["dropped"]
    late = {n: g for n, g in r["growth_after_2min_mib"].items() if g is not None}
    print(f"\nSOAK 4 min, 2 workers: RSS growth after the first two minutes, MiB: {late}")
    assert {"trainer", "planner", "sim", "router", "dashboard"} <= set(late), late
    assert all(g <= 10.0 for g in late.values()), late
