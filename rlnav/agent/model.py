"""The model file: one msgpack document that says what it is and carries the weights (numpy only).

Layout (``.rlnav``; docs/agents.md has the full field list), the envelope a training checkpoint
shares (:func:`seal`, :func:`unseal`)::

    {"format": "rlnav-model", "format_version": 1, "sha256": <hex of body>, "body": <bin>}

``body`` is itself a msgpack map: ``agent`` ("dqn" | "qlearning"), ``encoding`` (the
:class:`~rlnav.agent.encoding.EncodingConfig` fields), ``actions`` (name and (v, w) table),
``profile`` (the robot profile it was trained on), ``reward``, ``network`` (hidden sizes, activation,
dueling, input scale), ``params`` (name -> {shape, float32 little-endian bytes}) for DQN or ``qtable``
(int16 state keys and float32 values) for Q-learning, ``training`` (the training configuration),
``seed``, ``code_version``, ``created`` (unix seconds) and ``metrics`` (what training measured).

The very same bytes travel on ``rlnav/trainer/weights``. Loading checks the envelope, the digest (so a
truncated or altered file is refused, never half-loaded), then that every field fits every other (the
network's layer shapes against the encoding's size and the action count); any failure raises
:class:`ModelError` with a message that names the problem. ``python -m rlnav.agent.model FILE`` prints
what a file holds.
"""

from __future__ import annotations

import functools
import hashlib
import math
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np

from rlnav import __version__
from rlnav.messages import MAX_MODEL_BYTES
from rlnav.agent.actions import ActionSet
from rlnav.agent.encoding import EncodingConfig, Encoder
from rlnav.agent.reward import RewardConfig
from rlnav.profile import RobotProfile

LEARNING_CODE = ("rlnav/agent", "services/trainer", "rlnav/sim/env.py", "rlnav/sim/world.py")
FORMAT = "rlnav-model"
FORMAT_VERSION = 1
AGENTS = ("dqn", "qlearning")


class ModelError(ValueError):
    """A model file (or checkpoint) that cannot be used as it is; the message says why."""


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """``rlnav <version>`` plus the git commit when run from a checkout (``.dirty`` when the code that
    learns and simulates differs from that commit); once per process, as the loaded code is fixed."""
    here = Path(__file__).resolve().parents[2]
    if not (here / ".git").exists():     # an installed package: site-packages, maybe inside another repo
        return f"rlnav {__version__}"
    try:
        sha = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=2).stdout.strip()
        if sha:
            dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", *LEARNING_CODE], cwd=here,
                                   capture_output=True, timeout=5).returncode == 1
            sha += ".dirty" if dirty else ""
    except (OSError, subprocess.SubprocessError):
        sha = ""
    return f"rlnav {__version__}" + (f"+g{sha}" if sha else "")


@dataclass
class NetworkSpec:
    """The Q-network: ``hidden`` fully connected ReLU layers (paper, Fig. 3: 64-128-32), then either one
    linear output per action or, ``dueling``, a value and an advantage head on the last hidden layer."""
    hidden: tuple[int, ...] = (64, 128, 32)
    activation: str = "relu"
    dueling: bool = False

    def to_dict(self) -> dict:
        return {"hidden": list(self.hidden), "activation": self.activation, "dueling": self.dueling}

    @classmethod
    def from_dict(cls, d: dict) -> "NetworkSpec":
        return cls(hidden=tuple(int(h) for h in d["hidden"]), activation=str(d.get("activation", "relu")),
                   dueling=bool(d.get("dueling", False)))

    def shapes(self, n_in: int, n_out: int) -> dict[str, tuple[int, ...]]:
        """Parameter name -> shape (torch's Linear layout: weight is (out, in))."""
        out, prev = {}, n_in
        for i, h in enumerate(self.hidden):
            out[f"fc{i}.weight"], out[f"fc{i}.bias"] = (h, prev), (h,)
            prev = h
        if self.dueling:
            out["value.weight"], out["value.bias"] = (1, prev), (1,)
            out["advantage.weight"], out["advantage.bias"] = (n_out, prev), (n_out,)
        else:
            out["out.weight"], out["out.bias"] = (n_out, prev), (n_out,)
        return out


class NumpyQNet:
    """The Q-network's forward pass in numpy (what a robot runs; no torch)."""

    def __init__(self, spec: NetworkSpec, params: dict[str, np.ndarray], scale: np.ndarray):
        if spec.activation != "relu":
            raise ModelError(f"network: activation {spec.activation!r} is not supported (relu only)")
        self.spec = spec
        self.scale = np.asarray(scale, dtype=np.float32)
        self.layers = [(np.ascontiguousarray(params[f"fc{i}.weight"].T), params[f"fc{i}.bias"])
                       for i in range(len(spec.hidden))]
        if spec.dueling:
            self.value = (np.ascontiguousarray(params["value.weight"].T), params["value.bias"])
            self.adv = (np.ascontiguousarray(params["advantage.weight"].T), params["advantage.bias"])
        else:
            self.out = (np.ascontiguousarray(params["out.weight"].T), params["out.bias"])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Q-values, (A,) for one observation or (B, A) for a batch."""
        h = np.asarray(obs, dtype=np.float32) * self.scale
        for W, b in self.layers:
            h = h @ W + b
            np.maximum(h, 0.0, out=h)
        if self.spec.dueling:
            v = h @ self.value[0] + self.value[1]
            a = h @ self.adv[0] + self.adv[1]
            return v + a - a.mean(axis=-1, keepdims=True)
        return h @ self.out[0] + self.out[1]


@dataclass
class ModelFile:
    agent: str
    encoding: EncodingConfig
    actions: ActionSet
    profile: RobotProfile
    reward: RewardConfig = field(default_factory=RewardConfig)
    network: NetworkSpec | None = None
    params: dict[str, np.ndarray] | None = None          # dqn
    qkeys: np.ndarray | None = None                      # qlearning: (K, dim) int16 bin indices
    qvalues: np.ndarray | None = None                    # qlearning: (K, A) float32
    training: dict = field(default_factory=dict)
    seed: int = 0
    code_version: str = ""
    created: float = 0.0
    metrics: dict = field(default_factory=dict)
    dt: float = 0.1                                      # s, control period it was trained at
    onnx: bytes | None = field(default=None, repr=False, compare=False)  # the ONNX graph it was read from, run as is

    # ------------------------------------------------------------ checks

    def validate(self) -> "ModelFile":
        if self.agent not in AGENTS:
            raise ModelError(f"model: unknown agent {self.agent!r} (known: {', '.join(AGENTS)})")
        n_in, n_out = self.encoding.dim, len(self.actions)
        if self.agent == "dqn":
            if self.network is None or self.params is None:
                raise ModelError("model: a dqn model needs 'network' and 'params'")
            want = self.network.shapes(n_in, n_out)
            missing = sorted(set(want) - set(self.params))
            extra = sorted(set(self.params) - set(want))
            if missing or extra:
                raise ModelError(f"model: parameters do not match the network {self._net_words()}: "
                                 f"missing {missing}, unexpected {extra}")
            for name, shape in want.items():
                got = tuple(self.params[name].shape)
                if got != shape:
                    raise ModelError(f"model: parameter {name} has shape {list(got)} but the network "
                                     f"{self._net_words()} needs {list(shape)}")
                if not np.all(np.isfinite(self.params[name])):
                    raise ModelError(f"model: parameter {name} holds non-finite values")
        else:
            if self.qkeys is None or self.qvalues is None:
                raise ModelError("model: a qlearning model needs 'qtable'")
            if self.qkeys.ndim != 2 or self.qkeys.shape[1] != n_in:
                raise ModelError(f"model: Q-table keys have shape {list(self.qkeys.shape)}, the encoding "
                                 f"has {n_in} values")
            if self.qvalues.shape != (len(self.qkeys), n_out):
                raise ModelError(f"model: Q-table values have shape {list(self.qvalues.shape)}, need "
                                 f"[{len(self.qkeys)}, {n_out}] ({n_out} actions)")
        return self

    def _net_words(self) -> str:
        return (f"({self.encoding.dim} inputs, hidden {list(self.network.hidden)}, {len(self.actions)} "
                f"actions{', dueling' if self.network.dueling else ''})")

    # ------------------------------------------------------------ (de)serialisation

    def body(self) -> dict:
        d = {"agent": self.agent, "encoding": self.encoding.to_dict(), "state_names": self.encoding.names(),
             "actions": self.actions.to_dict(), "profile": self.profile.to_dict(),
             "reward": self.reward.to_dict(), "dt": self.dt, "training": self.training, "seed": int(self.seed),
             "code_version": self.code_version or code_version(), "created": self.created or time.time(),
             "metrics": self.metrics}
        if self.agent == "dqn":
            d["network"] = {**self.network.to_dict(), "input_scale": Encoder(self.encoding).scale.tolist()}
            d["params"] = {k: {"shape": list(v.shape), "data": np.ascontiguousarray(v, "<f4").tobytes()}
                           for k, v in self.params.items()}
        else:
            d["qtable"] = {"keys": np.ascontiguousarray(self.qkeys, "<i2").tobytes(),
                           "values": np.ascontiguousarray(self.qvalues, "<f4").tobytes(),
                           "states": int(len(self.qkeys))}
        return d

    def to_bytes(self) -> bytes:
        self.validate()
        return seal(FORMAT, FORMAT_VERSION, msgpack.packb(_plain(self.body()), use_bin_type=True))

    def save(self, path) -> None:
        from rlnav.runtime import atomic_write
        atomic_write(path, self.to_bytes())

    @classmethod
    def from_bytes(cls, data: bytes, where: str = "model") -> "ModelFile":
        try:
            return cls._from_bytes(data)
        except ModelError as e:
            raise ModelError(f"{where}: {e}") from None
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
            raise ModelError(f"{where}: malformed model file ({type(e).__name__}: {e})") from None

    @classmethod
    def _from_bytes(cls, data: bytes) -> "ModelFile":
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise ModelError("expected bytes")
        if len(data) > MAX_MODEL_BYTES:
            raise ModelError(f"{len(data)} bytes is more than a model may be ({MAX_MODEL_BYTES})")
        return cls.from_body(msgpack.unpackb(unseal(bytes(data), FORMAT, FORMAT_VERSION, "model file"), raw=False))

    @classmethod
    def from_body(cls, b: dict) -> "ModelFile":
        """The model of a file's body (the map :meth:`body` writes), checked; ModelError otherwise."""
        enc = EncodingConfig.from_dict(b["encoding"])
        m = cls(agent=b["agent"], encoding=enc, actions=ActionSet.from_dict(b["actions"]),
                profile=RobotProfile.from_dict(b["profile"]), reward=RewardConfig.from_dict(b["reward"]),
                training=b.get("training", {}), seed=int(b.get("seed", 0)),
                code_version=str(b.get("code_version", "")), created=float(b.get("created", 0.0)),
                metrics=b.get("metrics", {}), dt=float(b.get("dt", 0.1)))
        if m.agent == "dqn":
            m.network = NetworkSpec.from_dict(b["network"])
            m.params = {}
            for k, v in b["params"].items():
                shape = tuple(int(s) for s in v["shape"])
                a = np.frombuffer(v["data"], dtype="<f4")
                if a.size != math.prod(shape):
                    raise ModelError(f"parameter {k}: {a.size} values for shape {list(shape)}")
                m.params[k] = a.reshape(shape).astype(np.float32)
        elif m.agent == "qlearning":
            q = b["qtable"]
            keys = np.frombuffer(q["keys"], dtype="<i2")
            vals = np.frombuffer(q["values"], dtype="<f4")
            n = int(q["states"])
            if keys.size != n * enc.dim or vals.size != n * len(m.actions):
                raise ModelError(f"Q-table of {n} states does not match its data "
                                 f"({keys.size} key values, {vals.size} Q-values)")
            m.qkeys = keys.reshape(n, enc.dim).astype(np.int16)
            m.qvalues = vals.reshape(n, len(m.actions)).astype(np.float32)
        return m.validate()

    @classmethod
    def load(cls, path) -> "ModelFile":
        return cls.from_bytes(read_file(path), str(path))

    # ------------------------------------------------------------ use

    def qnet(self) -> NumpyQNet:
        return NumpyQNet(self.network, self.params, Encoder(self.encoding).scale)

    def describe(self) -> str:
        e, a = self.encoding, self.actions
        lines = [f"agent       {self.agent}",
                 f"state       {e.dim} values: {', '.join(e.names())}",
                 f"encoding    lookahead {e.lookahead} m, angle {e.angle_resolution} rad, path distance "
                 f"{e.distance_resolution} m, {e.sectors} sectors to {e.range_max} m (Table 1), "
                 f"quantise={e.quantise}, goal={e.goal_features}, motion={e.motion_features}, path={e.path_features}",
                 f"actions     {a.name}: " + ", ".join(f"({v:g} m/s, {w:g} rad/s)" for v, w in a.table),
                 f"profile     {self.profile.name} (max {self.profile.max_v} m/s, {self.profile.max_w} rad/s)",
                 f"period      {self.dt} s"]
        if self.agent == "dqn":
            lines.append(f"network     {e.dim}-{'-'.join(map(str, self.network.hidden))}-{len(a)} "
                         f"{self.network.activation}{' dueling' if self.network.dueling else ''}")
        else:
            lines.append(f"q-table     {len(self.qkeys)} states")
        lines += [f"seed        {self.seed}", f"code        {self.code_version}",
                  f"created     {time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(self.created))} UTC",
                  f"training    {self.training}", f"metrics     {self.metrics}"]
        return "\n".join(lines)


def read_file(path) -> bytes:
    p = Path(path)
    try:
        return p.read_bytes()
    except OSError as e:
        raise ModelError(f"{p}: cannot read: {e.strerror or e}") from None


def seal(fmt: str, version: int, body: bytes) -> bytes:
    """The envelope of every rlnav file (a model, a checkpoint): what it is, which version of it, and
    the sha256 of its msgpack ``body``, so a truncated or altered file is refused, never half-read."""
    return msgpack.packb({"format": fmt, "format_version": version, "sha256": hashlib.sha256(body).hexdigest(),
                          "body": body}, use_bin_type=True)


def unseal(data: bytes, fmt: str, version: int, what: str) -> bytes:
    """The body of :func:`seal`'s envelope; ModelError (naming ``what``) for anything else."""
    try:
        env = msgpack.unpackb(data, raw=False)
    except Exception as e:
        raise ModelError(f"not a {what} (truncated or not msgpack: {type(e).__name__})") from None
    if not isinstance(env, dict) or env.get("format") != fmt:
        raise ModelError(f"not an rlnav {what} (format field is not {fmt!r})")
    if env.get("format_version") != version:
        raise ModelError(f"{what} format version {env.get('format_version')!r}; this code reads {version}")
    body = env.get("body")
    if not isinstance(body, bytes) or hashlib.sha256(body).hexdigest() != env.get("sha256"):
        raise ModelError(f"the {what}'s body does not match its sha256 digest (truncated or altered)")
    return body


def _plain(o):
    """Tuples to lists, numpy scalars to Python, so msgpack packs it."""
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, float) and math.isinf(o):
        return None
    return o


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        try:
            print(ModelFile.load(arg).describe())
        except ModelError as err:
            print(f"refused: {err}", file=sys.stderr)
            sys.exit(1)
