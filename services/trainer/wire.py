"""The trainer's payloads on the bus (msgpack maps; docs/agents.md lists every field, the keys are
:class:`rlnav.protocol.TrainerKeys`).

- transitions (worker -> trainer): a batch of one worker's consecutive one-step transitions, arrays as
  float32/uint8 little-endian bytes; the batch that ends an episode also carries the worker's part of
  the episode record (``record``).
- heartbeat (worker -> trainer, 1 Hz): ``{"robot", "episodes", "steps", "model_version", "stamp"}``, so
  an idle or stuck worker is told apart from a dead one.
- weights (trainer -> workers and planners): the model file's bytes (rlnav/agent/model.py).
- episodes (trainer -> dashboard): one :class:`rlnav.protocol.EpisodeRecord` per episode.
- status (trainer, 1 Hz): :class:`rlnav.protocol.RunStatus` plus ``epsilon``, ``stage`` (the scenario
  workers should run), ``weights_version``, ``workers`` and ``best``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from rlnav.messages import DecodeError, pack, unpack
from rlnav.protocol import EPISODE_FIELDS, OUTCOMES

WIRE_VERSION = 1
MAX_BATCH = 1024


def encode_batch(robot: str, obs, action, reward, next_obs, terminated, ended, *, run_id: str | None,
                 episode: int, seed: int, first_step: int, model_version: int, record: dict | None = None) -> bytes:
    obs = np.ascontiguousarray(obs, "<f4")
    n, dim = obs.shape
    d = {"v": WIRE_VERSION, "robot": robot, "run_id": run_id, "episode": int(episode), "seed": int(seed),
         "first_step": int(first_step), "n": int(n), "dim": int(dim), "model_version": int(model_version),
         "obs": obs.tobytes(), "next_obs": np.ascontiguousarray(next_obs, "<f4").tobytes(),
         "action": np.ascontiguousarray(action, "<u1").tobytes(),
         "reward": np.ascontiguousarray(reward, "<f4").tobytes(),
         "terminated": np.ascontiguousarray(terminated, "<u1").tobytes(),
         "ended": np.ascontiguousarray(ended, "<u1").tobytes()}
    if record is not None:
        d["record"] = record
    return pack(d)


def decode_batch(payload: bytes) -> dict:
    """A transitions batch as arrays; raises DecodeError on anything malformed (wrong sizes included).
    Values are not checked here: the learner drops non-finite transitions one by one and counts them."""
    m = unpack(payload)
    if m.get("v") != WIRE_VERSION:
        raise DecodeError(f"transitions: wire version {m.get('v')!r}, expected {WIRE_VERSION}")
    robot = m.get("robot")
    if not isinstance(robot, str) or not robot:
        raise DecodeError("transitions: missing robot")
    n, dim = m.get("n"), m.get("dim")
    if not all(isinstance(x, int) and not isinstance(x, bool) for x in (n, dim)):
        raise DecodeError(f"transitions: n and dim must be integers, got {n!r}, {dim!r}")
    if not (0 < n <= MAX_BATCH and 0 < dim <= 256):
        raise DecodeError(f"transitions: n={n}, dim={dim} out of range")
    out = {"robot": robot, "n": n, "dim": dim, "run_id": m.get("run_id"), "record": m.get("record"),
           "episode": m.get("episode"), "seed": m.get("seed"), "model_version": m.get("model_version")}
    for key, dtype, count in (("obs", "<f4", n * dim), ("next_obs", "<f4", n * dim), ("action", "<u1", n),
                              ("reward", "<f4", n), ("terminated", "<u1", n), ("ended", "<u1", n)):
        v = m.get(key)
        if not isinstance(v, bytes) or len(v) != count * np.dtype(dtype).itemsize:
            raise DecodeError(f"transitions: field {key!r} does not hold {count} values of {dtype}")
        out[key] = np.frombuffer(v, dtype=dtype)
    out["obs"] = out["obs"].reshape(n, dim)
    out["next_obs"] = out["next_obs"].reshape(n, dim)
    if out["record"] is not None:
        out["record"] = clean_record(out["record"])
    return out


MAX_STEPS = 100_000


def _num_ok(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def clean_record(rec) -> dict:
    """A worker's part of an episode record, checked field by field (DecodeError if anything is off)."""
    if not isinstance(rec, dict):
        raise DecodeError("transitions: record is not a map")
    out = {}
    for key, ok in (("scenario", lambda v: isinstance(v, str) and len(v) <= 256),
                    ("seed", lambda v: isinstance(v, int) and not isinstance(v, bool)),
                    ("reward", _num_ok), ("epsilon", _num_ok), ("time_s", _num_ok),
                    ("length", lambda v: isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= MAX_STEPS),
                    ("outcome", lambda v: v in OUTCOMES), ("greedy", lambda v: isinstance(v, bool))):
        v = rec.get(key)
        if not ok(v):
            raise DecodeError(f"transitions: record field {key!r} is invalid ({v!r:.40})")
        out[key] = v
    traj, rewards = rec.get("trajectory", []), rec.get("rewards", [])
    if not (isinstance(traj, list) and len(traj) <= MAX_STEPS + 1 and
            all(isinstance(p, list) and len(p) == 4 and all(_num_ok(x) for x in p) for p in traj)):
        raise DecodeError("transitions: record field 'trajectory' is not a list of [t, x, y, yaw]")
    if not (isinstance(rewards, list) and len(rewards) <= MAX_STEPS and all(_num_ok(x) for x in rewards)):
        raise DecodeError("transitions: record field 'rewards' is not a list of numbers")
    reason = rec.get("reason")
    out.update(trajectory=traj, rewards=rewards, reason=reason if isinstance(reason, str) and len(reason) < 64 else None)
    return out


def encode_episode(rec: dict) -> bytes:
    """The dashboard's episode record: exactly the fields of :class:`rlnav.protocol.EpisodeRecord`, in order."""
    return pack({k: _finite(rec.get(k)) for k in EPISODE_FIELDS})


def encode_status(status: dict) -> bytes:
    return pack({**status, "stamp": time.time()})


def _finite(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
