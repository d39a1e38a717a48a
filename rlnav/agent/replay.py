"""Experience replay (numpy, no torch): a ring buffer, its prioritized variant, and n-step returns.

- :class:`ReplayBuffer`: uniform sampling (the paper's replay memory ``D`` of capacity ``N``, Sect. 2.3).
- :class:`PrioritizedReplay`: proportional prioritized replay (Schaul et al. 2016, alpha 0.6, beta
  annealed from 0.4 to 1) on a sum tree; sampling and priority updates are vectorised over the batch.
- :class:`NStep`: turns a stream of one-step transitions of one actor into n-step ones
  ``(s_t, a_t, r_t + g r_t+1 + ... + g^(k-1) r_t+k-1, s_t+k, done, g^k)`` with ``k <= n``, cut at the
  episode's end; each transition carries its own discount so one buffer serves every n.
"""

from __future__ import annotations

import collections
from typing import NamedTuple

import numpy as np


class Batch(NamedTuple):
    """A minibatch of stored transitions, arrays of one row per transition."""
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray          # the k-step return
    next_obs: np.ndarray
    done: np.ndarray            # 1: terminal, no bootstrap
    discount: np.ndarray        # gamma^k of the bootstrap
    weight: np.ndarray          # importance-sampling weight (1 without prioritized replay)
    index: np.ndarray           # where in the buffer (prioritized replay's update)


def committed_zeros(shape, dtype) -> np.ndarray:
    """Zeros written now: ``np.zeros`` leaves the pages to the kernel until first written, so a buffer
    would grow the process as it fills, long after its start."""
    a = np.empty(shape, dtype=dtype)
    a.fill(0)
    return a


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, seed: int = 0):
        self.capacity = int(capacity)
        self.obs = committed_zeros((self.capacity, obs_dim), np.float32)
        self.next_obs = committed_zeros((self.capacity, obs_dim), np.float32)
        self.action = committed_zeros(self.capacity, np.int64)
        self.reward = committed_zeros(self.capacity, np.float32)
        self.done = committed_zeros(self.capacity, np.float32)        # 1: terminal, no bootstrap
        self.discount = committed_zeros(self.capacity, np.float32)    # gamma^k of the bootstrap
        self.pos = 0
        self.size = 0
        self.added = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, done, discount) -> int:
        i = self.pos
        self.obs[i], self.action[i], self.reward[i] = obs, action, reward
        self.next_obs[i], self.done[i], self.discount[i] = next_obs, float(done), discount
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.added += 1
        return i

    def _batch(self, idx: np.ndarray, weight: np.ndarray | None = None) -> Batch:
        return Batch(self.obs[idx], self.action[idx], self.reward[idx], self.next_obs[idx], self.done[idx],
                     self.discount[idx], np.ones(len(idx), dtype=np.float32) if weight is None else weight, idx)

    def sample(self, n: int) -> Batch:
        return self._batch(self.rng.integers(0, self.size, n))

    def update_priorities(self, idx, td_error) -> None:
        """Uniform replay has no priorities (see :class:`PrioritizedReplay`)."""

    # checkpointing
    def state_dict(self) -> dict:
        n = self.size
        return {"obs": self.obs[:n].copy(), "next_obs": self.next_obs[:n].copy(), "action": self.action[:n].copy(),
                "reward": self.reward[:n].copy(), "done": self.done[:n].copy(),
                "discount": self.discount[:n].copy(), "pos": self.pos, "size": n, "added": self.added}

    def load_state_dict(self, d: dict) -> None:
        n = int(d["size"])
        if n > self.capacity or d["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError("replay buffer in the checkpoint does not fit this configuration")
        for k in ("obs", "next_obs", "action", "reward", "done", "discount"):
            getattr(self, k)[:n] = d[k]
        self.pos, self.size, self.added = int(d["pos"]), n, int(d["added"])


class PrioritizedReplay(ReplayBuffer):
    def __init__(self, capacity: int, obs_dim: int, seed: int = 0, alpha: float = 0.6, beta: float = 0.4,
                 eps: float = 1e-3):
        super().__init__(capacity, obs_dim, seed)
        self.alpha, self.beta, self.eps = alpha, beta, eps
        self.leaves = 1
        while self.leaves < self.capacity:
            self.leaves *= 2
        self.tree = committed_zeros(2 * self.leaves, np.float64)   # tree[1] is the total; leaves at [leaves, 2 leaves)
        self.max_priority = 1.0

    def _set(self, idx: np.ndarray, p: np.ndarray) -> None:
        j = np.asarray(idx) + self.leaves
        self.tree[j] = p
        j = np.unique(j // 2)
        while j[0] >= 1:
            self.tree[j] = self.tree[2 * j] + self.tree[2 * j + 1]
            if j[0] == 1:
                break
            j = np.unique(j // 2)

    def add(self, *a) -> int:
        i = super().add(*a)
        self._set(np.array([i]), np.array([self.max_priority ** self.alpha]))
        return i

    def sample(self, n: int) -> Batch:
        total = self.tree[1]
        u = (np.arange(n) + self.rng.random(n)) * (total / n)       # stratified
        j = np.ones(n, dtype=np.int64)
        while j[0] < self.leaves:
            left = self.tree[2 * j]
            go_right = u > left
            u = np.where(go_right, u - left, u)
            j = 2 * j + go_right
        idx = np.minimum(j - self.leaves, self.size - 1)
        p = self.tree[idx + self.leaves] / total
        w = (self.size * np.maximum(p, 1e-12)) ** (-self.beta)
        return self._batch(idx, (w / w.max()).astype(np.float32))

    def update_priorities(self, idx, td_error) -> None:
        p = np.abs(np.asarray(td_error, dtype=np.float64)) + self.eps
        self.max_priority = max(self.max_priority, float(p.max()))
        self._set(np.asarray(idx), p ** self.alpha)

    def state_dict(self) -> dict:
        d = super().state_dict()
        d["priorities"] = self.tree[self.leaves:self.leaves + self.size].copy()
        d["max_priority"] = self.max_priority
        return d

    def load_state_dict(self, d: dict) -> None:
        super().load_state_dict(d)
        if self.size:
            self._set(np.arange(self.size), d.get("priorities", np.ones(self.size)))
        self.max_priority = float(d.get("max_priority", 1.0))


class NStep:
    """n-step accumulation for one actor's ordered stream of transitions."""

    def __init__(self, n: int, gamma: float):
        self.n, self.gamma = int(n), float(gamma)
        self.q: collections.deque = collections.deque()

    def push(self, obs, action, reward, next_obs, terminated: bool, ended: bool) -> list[tuple]:
        """Add a one-step transition; returns the n-step transitions now complete. ``ended``: the
        episode ended here (terminated or truncated), so everything pending is flushed."""
        self.q.append((obs, action, reward))
        out = []
        if len(self.q) == self.n and not ended:
            out.append(self._emit(next_obs, False, len(self.q)))
            self.q.popleft()
        if ended:
            while self.q:
                out.append(self._emit(next_obs, terminated, len(self.q)))
                self.q.popleft()
        return out

    def _emit(self, next_obs, terminated, k) -> tuple:
        ret, g = 0.0, 1.0
        for i in range(k):
            ret += g * self.q[i][2]
            g *= self.gamma
        obs, action, _ = self.q[0]
        return obs, action, ret, next_obs, terminated, g

    def clear(self) -> None:
        self.q.clear()
