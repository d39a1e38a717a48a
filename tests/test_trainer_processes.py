"""The trainer service on real processes: a router, `rlnav trainer` and two `rlnav worker`s over Zenoh.

The buffer receives transitions from both workers; episode records and the status carry the contract's
fields; a killed worker is noticed (its liveliness token goes) and training goes on, and it rejoins
when it comes back; the trainer killed with SIGKILL resumes from its checkpoint; `rlnav train` (in one
process) writes a model; its configuration options."""

import json
import os
import signal
import subprocess
import time

import pytest

from rlnav.bus import Bus
from rlnav.messages import unpack
from rlnav.protocol import EPISODE_FIELDS, STATUS_FIELDS, TrainerKeys
from tests.conftest import REPO, RLNAV

FAST = ["--set", "learning_starts=100", "--set", "batch_size=32", "--set", "stage_check_every=1000",
        "--set", "eval_every=1000", "--set", "eval_quick=2", "--set", "eval_episodes=2"]


def latest(box, timeout):
    end = time.monotonic() + timeout
    last = None
    while time.monotonic() < end:
        item = box.get(timeout=0.2)
        if item is not None:
            last = unpack(item[1])
            for _, p in box.drain():
                last = unpack(p)
            return last
    return last


def wait_status(box, cond, timeout):
    end = time.monotonic() + timeout
    st = None
    while time.monotonic() < end:
        s = latest(box, 2.0)
        if s is not None:
            st = s
            if cond(s):
                return s
    raise AssertionError(f"status never satisfied the condition; last: "
                         f"{ {k: v for k, v in (st or {}).items() if k != 'config'} }")


@pytest.mark.slow     # a fault test
def test_two_workers_feed_the_trainer_which_notices_a_dead_one_and_resumes_after_kill_9(router, procs, tmp_path):
    run_dir = tmp_path / "run"
    trainer_args = ["trainer", "--connect", router, "--agent", "dqn", "--episodes", "100000", "--run-dir",
                    str(run_dir), "--checkpoint-every", "50", *FAST]
    with Bus(connect=[router]) as bus:
        status = bus.inbox(TrainerKeys.status, maxsize=8)
        episodes = bus.inbox(TrainerKeys.episodes, maxsize=64, keep_latest=False)
        trainer = procs.start(*trainer_args)
        procs.start("worker", "--robot", "w1", "--connect", router, "--batch", "16")
        w2 = procs.start("worker", "--robot", "w2", "--connect", router, "--batch", "16")

        st = wait_status(status, lambda s: all(s["workers"].get(r, {}).get("transitions", 0) > 0 for r in ("w1", "w2"))
                         and s["updates"] > 0, 120)
        assert set(STATUS_FIELDS) <= set(st) and st["state"] == "running" and st["agent"] == "dqn"
        assert st["transitions"] == sum(w["transitions"] for w in st["workers"].values())

        # episode records: exactly the contract's fields, from both robots
        robots = set()
        end = time.monotonic() + 60
        while robots != {"w1", "w2"} and time.monotonic() < end:
            item = episodes.get(timeout=0.5)
            if item is not None:
                rec = unpack(item[1])
                assert tuple(rec) == EPISODE_FIELDS
                assert rec["outcome"] in ("reached", "collision", "out_of_bounds", "timeout")
                assert len(rec["trajectory"]) == rec["length"] + 1 and len(rec["rewards"]) == rec["length"]
                robots.add(rec["robot"])
        assert robots == {"w1", "w2"}
        log = [json.loads(line) for line in (run_dir / "episodes.jsonl").read_text().splitlines()]
        assert {r["robot"] for r in log} >= {"w1", "w2"}

        # a worker dies: noticed at once (its liveliness token goes), training goes on with the other;
        # it comes back and rejoins
        os.killpg(w2.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        st = wait_status(status, lambda s: s["workers"]["w2"]["alive"] is False, 30)
        assert time.monotonic() - t_kill < 10
        n = st["workers"]["w1"]["transitions"]
        wait_status(status, lambda s: s["workers"]["w1"]["transitions"] > n, 30)
        procs.start("worker", "--robot", "w2", "--connect", router, "--batch", "16")
        wait_status(status, lambda s: s["workers"]["w2"]["alive"] is True, 60)

        # the trainer is killed outright: started again on the same run dir it resumes
        st = wait_status(status, lambda s: s["updates"] >= 120, 120)
        os.killpg(trainer.pid, signal.SIGKILL)
        trainer.wait()
        assert (run_dir / "checkpoint.rlnav-ckpt").exists()
        status.drain()
        trainer2 = procs.start(*trainer_args)
        st2 = wait_status(status, lambda s: s["run_id"] == st["run_id"] and s["updates"] > 0, 60)
        assert st2["episodes"] >= 1 and st2["updates"] >= 50
        trainer2.terminate()
        out = trainer2.communicate(timeout=30)[0]
        assert "resumed run " + st["run_id"] in out


def test_a_truncated_checkpoint_is_refused_with_a_clear_message(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoint.rlnav-ckpt").write_bytes(b"\x84\xa6format\xb0rlnav-checkpoint")
    r = subprocess.run([*RLNAV, "trainer", "--connect", "tcp/127.0.0.1:9", "--run-dir", str(run_dir)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "refused" in r.stderr and "truncated" in r.stderr


def test_rlnav_train_in_one_process_writes_a_model_and_the_log(tmp_path):
    out = tmp_path / "m.rlnav"
    r = subprocess.run([*RLNAV, "train", "--agent", "dqn", "--episodes", "3", "--out", str(out), "--seed", "1",
                        "--run-dir", str(tmp_path / "run"), "--no-progress", "--set", "curriculum.stages=train_stage2",
                        *FAST], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "steps/s" in r.stdout
    from rlnav.agent.policy import load_policy
    pol = load_policy(out, expect_agent="dqn")
    assert pol.model.seed == 1 and pol.model.training["episodes"] == 3
    assert "greedy_success" in pol.model.metrics
    log = [json.loads(x) for x in (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()]
    train = [x for x in log if not x["greedy"]]
    assert [x["episode"] for x in train] == [1, 2, 3]
    assert all(set(EPISODE_FIELDS) <= set(x) for x in log)
