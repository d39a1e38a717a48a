"""Tabular Q-learning over the same discretised state (the paper's first agent). numpy only.

The table maps a state's integer bin indices (:meth:`Encoder.key`) to one Q-value per action; a state
never seen reads zeros. The update, one transition at a time::

    target  = r + discount * (1 - done) * max_a' Q[s'][a']
    Q[s][a] += q_alpha * (target - Q[s][a])

``discount`` is gamma^k of a k-step transition, as in DQN. ``q_replay > 0`` also replays that many
stored transitions per step (a speed-up over plain Q-learning; 0 in the paper's configuration).
"""

from __future__ import annotations

import numpy as np

from rlnav.agent.encoding import Encoder
from rlnav.agent.replay import Batch


class QTable:
    def __init__(self, encoder: Encoder, n_actions: int, alpha: float):
        self.encoder = encoder
        self.n_actions = n_actions
        self.alpha = alpha
        self.table: dict[bytes, np.ndarray] = {}
        self.updates = 0

    def values(self, obs: np.ndarray) -> np.ndarray | None:
        return self.table.get(self.encoder.key(obs))

    def act(self, obs: np.ndarray) -> int:
        q = self.values(obs)
        return 0 if q is None else int(np.argmax(q))

    def _row(self, key: bytes) -> np.ndarray:
        row = self.table.get(key)
        if row is None:
            row = self.table[key] = np.zeros(self.n_actions, dtype=np.float32)
        return row

    def update_one(self, obs, action, reward, next_obs, done, discount) -> float:
        row = self._row(self.encoder.key(obs))
        nxt = self.table.get(self.encoder.key(next_obs))
        boot = 0.0 if (done or nxt is None) else float(nxt.max())
        td = float(reward) + float(discount) * boot - float(row[action])
        row[action] += self.alpha * td
        self.updates += 1
        return td

    def update(self, b: Batch) -> tuple[float, np.ndarray]:
        """Each transition of a replayed batch in turn; returns (mean squared TD error, |TD error|)."""
        td = np.array([self.update_one(*row) for row in zip(b.obs, b.action, b.reward, b.next_obs, b.done,
                                                              b.discount)])
        return float(np.mean(td ** 2)) if len(td) else 0.0, np.abs(td)

    # ------------------------------------------------------------ model file / checkpoints

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        dim = self.encoder.cfg.dim
        if not self.table:
            return np.zeros((0, dim), np.int16), np.zeros((0, self.n_actions), np.float32)
        keys = np.stack([np.frombuffer(k, dtype=np.int16) for k in self.table])
        vals = np.stack(list(self.table.values())).astype(np.float32)
        return keys, vals

    def load_arrays(self, keys: np.ndarray, vals: np.ndarray) -> None:
        if keys.shape[1:] != (self.encoder.cfg.dim,) or vals.shape != (len(keys), self.n_actions):
            raise ValueError("Q-table shapes do not fit this configuration")
        self.table = {k.astype(np.int16).tobytes(): v.astype(np.float32).copy() for k, v in zip(keys, vals)}
