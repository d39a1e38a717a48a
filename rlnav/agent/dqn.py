"""DQN (paper, Sect. 2.3: experience replay and a target network), plus Double, dueling and the
weights of prioritized replay as switches of :class:`~rlnav.agent.config.Algorithm`. torch, training only.

The update, top to bottom (:meth:`DQN.update`, then :meth:`DQN.update_target`)::

    q      = Q(s)[a]                                    # online network
    a'     = argmax_a' Q(s')        if double           # Double DQN: online net chooses ...
           = argmax_a' Q^(s')       otherwise
    target = r + discount * (1 - done) * Q^(s')[a']     # ... target net values (Bellman target, step 7)
    loss   = mean(weight * (target - q)^2)              # step 8 (Huber if configured; weight: PER)
    every target_update updates: Q^ <- Q                # step 9 (or Polyak with tau < 1)

``discount`` is gamma^k of the stored k-step transition (:class:`~rlnav.agent.replay.NStep`).
Acting never touches torch: :meth:`DQN.numpy_params` copies the weights into the numpy network the
actors and the planner run (:class:`~rlnav.agent.model.NumpyQNet`).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from rlnav.agent.config import Algorithm
from rlnav.agent.model import ModelError, NetworkSpec
from rlnav.agent.replay import Batch


class QNetwork(nn.Module):
    """64-128-32 ReLU (paper, Fig. 3) then one output per action, or dueling value/advantage heads.
    The input is multiplied by the encoder's ``scale`` first (part of the network, stored with it)."""

    def __init__(self, n_in: int, n_out: int, spec: NetworkSpec, scale: np.ndarray):
        super().__init__()
        self.spec = spec
        self.register_buffer("scale", torch.as_tensor(np.asarray(scale, dtype=np.float32)))
        layers, prev = [], n_in
        for h in spec.hidden:
            layers.append(nn.Linear(prev, h))
            prev = h
        self.fc = nn.ModuleList(layers)
        if spec.dueling:
            self.value = nn.Linear(prev, 1)
            self.advantage = nn.Linear(prev, n_out)
        else:
            self.out = nn.Linear(prev, n_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x * self.scale
        for layer in self.fc:
            h = F.relu(layer(h))
        if self.spec.dueling:
            a = self.advantage(h)
            return self.value(h) + a - a.mean(dim=-1, keepdim=True)
        return self.out(h)

    def named_numpy(self) -> dict[str, np.ndarray]:
        """Parameters under the model file's names (fc0.weight, ..., out.weight or value/advantage)."""
        out = {}
        for name, p in self.named_parameters():
            if name.startswith("fc."):
                i, kind = name[3:].split(".")
                name = f"fc{i}.{kind}"
            out[name] = p.detach().cpu().numpy().astype(np.float32).copy()
        return out

    def load_numpy(self, params: dict[str, np.ndarray]) -> None:
        sd = {}
        for name, v in params.items():
            if name.startswith("fc") and name[2].isdigit():
                i, kind = name[2:].split(".")
                name = f"fc.{i}.{kind}"
            sd[name] = torch.as_tensor(np.asarray(v, dtype=np.float32))
        sd["scale"] = self.scale
        self.load_state_dict(sd)


class DQN:
    """The learner's side of DQN: the online and target networks, the optimiser and the update."""

    def __init__(self, cfg: Algorithm, n_in: int, n_out: int, scale: np.ndarray, seed: int = 0):
        self.cfg = cfg
        torch.manual_seed(seed)
        self.spec = NetworkSpec(hidden=tuple(cfg.hidden), dueling=cfg.dueling)
        self.q = QNetwork(n_in, n_out, self.spec, scale)
        self.target = QNetwork(n_in, n_out, self.spec, scale)
        self.target.load_state_dict(self.q.state_dict())
        self.target.requires_grad_(False)
        try:
            self.opt = torch.optim.Adam(self.q.parameters(), lr=cfg.lr, fused=True)
        except (RuntimeError, TypeError):
            self.opt = torch.optim.Adam(self.q.parameters(), lr=cfg.lr)
        self.updates = 0
        self.n_in, self.n_out = n_in, n_out

    def update(self, b: Batch) -> tuple[float, np.ndarray]:
        """One gradient step on a batch from the replay; returns (loss, |TD error|)."""
        obs = torch.from_numpy(b.obs)
        act = torch.from_numpy(b.action)
        rew = torch.from_numpy(b.reward)
        nxt = torch.from_numpy(b.next_obs)
        notdone = 1.0 - torch.from_numpy(b.done)
        disc = torch.from_numpy(b.discount)
        w = torch.from_numpy(b.weight)
        with torch.no_grad():
            q_next_target = self.target(nxt)
            if self.cfg.double:
                a_next = self.q(nxt).argmax(dim=1, keepdim=True)
            else:
                a_next = q_next_target.argmax(dim=1, keepdim=True)
            target = rew + disc * notdone * q_next_target.gather(1, a_next).squeeze(1)
        q = self.q(obs).gather(1, act.unsqueeze(1)).squeeze(1)
        td = target - q
        per = F.smooth_l1_loss(q, target, reduction="none") if self.cfg.huber else td.pow(2)
        loss = (w * per).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.q.parameters(), self.cfg.grad_clip)
        self.opt.step()
        self.updates += 1
        return loss.item(), td.detach().abs().numpy()

    def update_target(self) -> None:
        """After an update: every ``target_update`` updates copy Q into Q^ (step 9), or with ``tau`` < 1
        move Q^ that far toward Q (Polyak averaging)."""
        if self.cfg.tau < 1.0:
            with torch.no_grad():
                for p, tp in zip(self.q.parameters(), self.target.parameters()):
                    tp.lerp_(p, self.cfg.tau)
        elif self.updates % self.cfg.target_update == 0:
            self.target.load_state_dict(self.q.state_dict())

    def numpy_params(self) -> dict[str, np.ndarray]:
        return self.q.named_numpy()

    # ------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict:
        return {"q": self.q.named_numpy(), "target": self.target.named_numpy(),
                "opt": self.opt.state_dict(), "updates": self.updates}

    def load_state_dict(self, d: dict) -> None:
        """Refuses (ModelError) a checkpoint whose networks do not fit this configuration."""
        want = self.spec.shapes(self.n_in, self.n_out)
        for part in ("q", "target"):
            got = {k: tuple(np.shape(v)) for k, v in d[part].items()}
            if got != want:
                raise ModelError(f"checkpoint: the {part} network has layers {got}, the configured network "
                                 f"({self.n_in} inputs, hidden {list(self.spec.hidden)}, {self.n_out} actions"
                                 f"{', dueling' if self.spec.dueling else ''}) needs {want}")
        self.q.load_numpy(d["q"])
        self.target.load_numpy(d["target"])
        self.opt.load_state_dict(d["opt"])
        self.updates = int(d["updates"])
