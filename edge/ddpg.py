"""DDPG (Lillicrap et al., 2016) in torch, CPU only: actor, critic, replay buffer, agent, checkpoint.

Sizes follow the TurtleBot3 DDPG code the paper builds on (3 hidden layers of 500 ReLU units) and
Sec. 5.2 (Adam, learning rate 1e-4). The loop shape follows CleanRL's ddpg_continuous_action.py:
random warm-up, then actor + Gaussian noise clipped to the bounds; the buffer stores `terminated`
(not `done`), so a truncated trial still bootstraps; soft (Polyak) target updates.

Actions live in [-1, 1]^(2 + M) (the actor ends in tanh); `edge.env.decode_action` maps them to
(lv, av, AP). One actor serves every robot (parameter sharing).

Checkpoints are plain torch state dicts plus a JSON-safe config, loaded with `weights_only=True`;
`save_checkpoint` writes a temporary file in the same directory and `os.replace`s it, so an
interrupted save leaves the previous file intact.

This is the old hand-written learner, kept for callers that still build a `DdpgAgent` (the live
retrainer's fallback, the experiments); training goes through `edge.learner` (stable-baselines3),
which learns where this one did not (docs/module3.md, "Why the old learner did not learn"). The
checkpoint format and `Actor` stay: they are the serving policy every learner writes.
"""

from __future__ import annotations

import copy
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

CHECKPOINT_FORMAT = "darwin-ddpg/1"


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or of the wrong shape."""


@dataclass(frozen=True)
class DdpgConfig:
    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (500, 500, 500)  # TurtleBot3 DDPG code
    actor_lr: float = 1e-4  # Sec. 5.2
    critic_lr: float = 1e-4  # Sec. 5.2
    gamma: float = 0.99
    tau: float = 0.005  # Polyak factor (CleanRL default)
    batch_size: int = 128
    buffer_size: int = 300_000
    learning_starts: int = 2_000  # random warm-up steps before the actor acts
    exploration_noise: float = 0.2  # Gaussian sigma in action units ([-1, 1])
    # env steps per gradient update: 1 as CleanRL and the TurtleBot3 code; 4 would make the full
    # 100 x 2,000 run ~4x shorter but learns less per trial (docs/module3.md, "Training wall time")
    update_every: int = 1
    # The critic learns Q of reward x reward_scale. Table 3's terms reach -200 / +100 per step, which
    # puts Q in the thousands; scaling only conditions the regression (the argmax over actions is
    # unchanged), the env's reward stays verbatim.
    reward_scale: float = 1.0
    # With demonstrations (edge.training.demonstrate): the actor loss adds bc_weight x the MSE to
    # the demonstrated actions on a demo minibatch, and the Q term is divided by mean |Q| so the two
    # are on one scale (DDPG + BC loss, Nair et al. 2018; the normalisation of TD3+BC, Fujimoto and
    # Gu 2021). 0 = plain DDPG. It keeps fine-tuning from forgetting the demonstrations.
    bc_weight: float = 0.0
    # accepted for old checkpoints and callers; the update is plain fp32 autograd
    update_dtype: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        sizes = (self.obs_dim, self.act_dim, *self.hidden)
        if not all(type(n) is int and n > 0 for n in sizes):
            raise ValueError(f"obs_dim, act_dim and hidden must be positive integers, got {sizes}")

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> DdpgConfig:
        d = dict(d)
        d["hidden"] = tuple(d.get("hidden", (500, 500, 500)))
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in known})


def make_adam(params: list[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam with torch's fused CPU kernel (one pass over param, grad and both moments: about 3x
    the default per-tensor loop on 1.1 M parameters); the foreach kernel where fused is missing."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


def load_adam_state(opt: torch.optim.Adam, state: dict[str, Any]) -> None:
    """Load an optimizer state dict but keep this optimizer's kernel choice: a saved param group
    carries its own `fused` / `foreach` flags (None in checkpoints written before the fused
    kernel), and load_state_dict would restore them."""
    flags = [(g.get("fused"), g.get("foreach")) for g in opt.param_groups]
    opt.load_state_dict(state)
    for g, (fused, foreach) in zip(opt.param_groups, flags, strict=True):
        g["fused"], g["foreach"] = fused, foreach


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    last = n_in
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ReLU()]
        last = h
    layers.append(nn.Linear(last, n_out))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp(obs_dim, hidden, act_dim)
        # small final layer, as in Lillicrap et al. (Sec. 7), so early actions sit near the centre
        last = self.net[-1]
        assert isinstance(last, nn.Linear)
        nn.init.uniform_(last.weight, -3e-3, 3e-3)
        nn.init.uniform_(last.bias, -3e-3, 3e-3)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class Critic(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp(obs_dim + act_dim, hidden, 1)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)


class ReplayBuffer:
    """A fixed-size ring of float32 transitions; `terminated` is stored, not `done`."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int):
        self.capacity = int(capacity)
        self.obs = np.zeros((self.capacity, obs_dim), dtype=np.float32)
        self.act = np.zeros((self.capacity, act_dim), dtype=np.float32)
        self.rew = np.zeros(self.capacity, dtype=np.float32)
        self.next_obs = np.zeros((self.capacity, obs_dim), dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=np.float32)
        # torch views of the same memory: a minibatch is one index_select per array, straight
        # into torch, with no numpy gather and no copy in between
        self._views = tuple(
            torch.from_numpy(a) for a in (self.obs, self.act, self.rew, self.next_obs, self.terminated)
        )
        self.size = 0
        self._i = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self, obs: np.ndarray, act: np.ndarray, rew: float, next_obs: np.ndarray, terminated: bool
    ) -> None:
        i = self._i
        self.obs[i] = obs
        self.act[i] = act
        self.rew[i] = rew
        self.next_obs[i] = next_obs
        self.terminated[i] = float(terminated)
        self._i = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        """(obs, act, rew, next_obs, terminated) of `batch_size` transitions drawn uniformly with
        replacement by `rng` (the same draws as before the torch views: seeded runs are unchanged)."""
        if self.size == 0:
            raise ValueError("cannot sample a minibatch from an empty replay buffer")
        idx = torch.from_numpy(rng.integers(0, self.size, size=batch_size))
        return tuple(torch.index_select(v, 0, idx) for v in self._views)


@dataclass
class TrainState:
    """Counters that a resumed run continues from."""

    env_steps: int = 0
    updates: int = 0
    trials: int = 0
    history: list[dict[str, float]] = field(default_factory=list)


class DdpgAgent:
    def __init__(self, config: DdpgConfig):
        self.config = config
        torch.manual_seed(config.seed)
        self.rng = np.random.default_rng(config.seed)
        self.actor = Actor(config.obs_dim, config.act_dim, config.hidden)
        self.critic = Critic(config.obs_dim, config.act_dim, config.hidden)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)
        for p in list(self.actor_target.parameters()) + list(self.critic_target.parameters()):
            p.requires_grad_(False)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        # (online, target) parameter lists for the one-call Polyak update
        self._online_params = self.actor_params + self.critic_params
        self._target_params = list(self.actor_target.parameters()) + list(self.critic_target.parameters())
        self.actor_opt = make_adam(self.actor_params, config.actor_lr)
        self.critic_opt = make_adam(self.critic_params, config.critic_lr)
        self.update_dtype = torch.float32
        self.buffer = ReplayBuffer(config.obs_dim, config.act_dim, config.buffer_size)
        self.state = TrainState()
        self.demo_obs: torch.Tensor | None = None  # (N, obs_dim) demonstrated states
        self.demo_act: torch.Tensor | None = None  # (N, act_dim) demonstrated actions

    def set_demonstrations(self, obs: np.ndarray, act: np.ndarray) -> None:
        """Keep demonstrated (state, action) pairs for the BC term of the actor loss."""
        o = np.asarray(obs, dtype=np.float32).reshape(-1, self.config.obs_dim)
        a = np.asarray(act, dtype=np.float32).reshape(-1, self.config.act_dim)
        if o.shape[0] != a.shape[0] or o.shape[0] == 0:
            raise ValueError(
                f"demonstrations need as many states as actions (>0), got {o.shape[0]}, {a.shape[0]}"
            )
        self.demo_obs, self.demo_act = torch.from_numpy(o.copy()), torch.from_numpy(a.copy())

    # -- acting ---------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actor output in [-1, 1]^act_dim; `obs` may be (obs_dim,) or (N, obs_dim)."""
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        return self.actor(x).numpy()

    def explore(self, obs: np.ndarray) -> np.ndarray:
        """Uniform random during the warm-up, then actor + Gaussian noise clipped to [-1, 1]."""
        shape = np.shape(obs)[:-1] + (self.config.act_dim,)
        if self.state.env_steps < self.config.learning_starts:
            return self.rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)
        a = self.act(obs) + self.rng.normal(0.0, self.config.exploration_noise, size=shape)
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    # -- learning -------------------------------------------------------------------------------
    def update(self, actor: bool = True) -> dict[str, float]:
        """One DDPG step on a minibatch; `actor=False` fits the critic only (a warm-up after
        behaviour cloning, so a random critic does not drag a demonstrated actor away).

        Order as in Lillicrap et al. (Alg. 1) and CleanRL: the critic steps first, the actor's
        gradient then goes through the updated critic, then both targets move by tau."""
        c = self.config
        b = c.batch_size
        obs, act, rew, nxt, term = self.buffer.sample(b, self.rng)
        with torch.no_grad():  # y = r + gamma (1 - terminated) Q'(s', mu'(s'))
            y = c.reward_scale * rew + c.gamma * (1.0 - term) * self.critic_target(
                nxt, self.actor_target(nxt)
            )
        q = self.critic(obs, act)
        critic_loss = (q - y).square().mean()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        use_bc = c.bc_weight > 0.0 and self.demo_obs is not None and self.demo_act is not None
        q_pi = self.critic(obs, self.actor(obs))
        if use_bc:
            # DDPG + BC (Nair et al. 2018) with Q divided by mean |Q| (TD3+BC)
            assert self.demo_obs is not None and self.demo_act is not None
            idx = torch.from_numpy(self.rng.integers(0, self.demo_obs.shape[0], size=b))
            demo_pi = self.actor(torch.index_select(self.demo_obs, 0, idx))
            bc = (demo_pi - torch.index_select(self.demo_act, 0, idx)).square().mean()
            actor_loss = -q_pi.mean() / q_pi.detach().abs().mean().clamp_min(1e-6) + c.bc_weight * bc
        else:
            actor_loss = -q_pi.mean()
        if actor:
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._online_params, c.tau)  # Polyak
        self.state.updates += 1
        return {
            "critic_loss": float(critic_loss.detach()),
            "actor_loss": float(actor_loss.detach()),
            "q_mean": float(q.detach().mean()),
        }

    def ready(self) -> bool:
        return len(self.buffer) >= max(self.config.batch_size, self.config.learning_starts)

    def due(self) -> bool:
        """An update is due on this env step (after the warm-up, every `update_every` steps)."""
        return self.ready() and self.state.env_steps % max(1, self.config.update_every) == 0

    # -- checkpoints ----------------------------------------------------------------------------
    def checkpoint(self, meta: dict[str, Any] | None = None) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_json(),
            # what update_dtype resolved to on the machine that trained ("auto" depends on the CPU)
            "update_dtype": str(self.update_dtype).removeprefix("torch."),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "train_state": {
                "env_steps": self.state.env_steps,
                "updates": self.state.updates,
                "trials": self.state.trials,
                "history": list(self.state.history),
            },
            "demos": None if self.demo_obs is None else {"obs": self.demo_obs, "act": self.demo_act},
            "meta": dict(meta or {}),
        }

    def save(self, path: str | Path, meta: dict[str, Any] | None = None) -> None:
        save_checkpoint(self.checkpoint(meta), path)

    @classmethod
    def load(cls, path: str | Path, *, seed: int | None = None, **overrides: Any) -> DdpgAgent:
        """Resume from a full checkpoint (or start fine-tuning from a policy-only one); `overrides`
        replace training settings (update_every, exploration_noise, ...), never the network shape."""
        ck = load_checkpoint(path)
        cfg = DdpgConfig.from_json(ck["config"])
        bad = set(overrides) & {"obs_dim", "act_dim", "hidden"}
        if bad:
            raise ValueError(f"cannot override the network shape ({sorted(bad)}) when loading {path}")
        changes = dict(overrides)
        if seed is not None:
            changes["seed"] = seed
        if changes:
            cfg = DdpgConfig.from_json({**cfg.to_json(), **changes})
        agent = cls(cfg)
        try:
            agent.actor.load_state_dict(ck["actor"])
            agent.actor_target.load_state_dict(ck.get("actor_target", ck["actor"]))
            if "critic" in ck:
                agent.critic.load_state_dict(ck["critic"])
                agent.critic_target.load_state_dict(ck.get("critic_target", ck["critic"]))
            if "actor_opt" in ck:
                load_adam_state(agent.actor_opt, ck["actor_opt"])
                load_adam_state(agent.critic_opt, ck["critic_opt"])
        except (RuntimeError, KeyError, ValueError) as exc:
            raise CheckpointError(f"{path}: checkpoint does not fit the network: {exc}") from None
        demos = ck.get("demos")
        if isinstance(demos, dict) and "obs" in demos and "act" in demos:
            agent.set_demonstrations(demos["obs"].numpy(), demos["act"].numpy())
        ts = ck.get("train_state", {})
        agent.state = TrainState(
            env_steps=int(ts.get("env_steps", 0)),
            updates=int(ts.get("updates", 0)),
            trials=int(ts.get("trials", 0)),
            history=list(ts.get("history", [])),
        )
        # a fine-tuned agent has an empty buffer: skip the random warm-up, its actor already acts
        agent.state.env_steps = max(agent.state.env_steps, cfg.learning_starts)
        return agent

    def export_policy(self, path: str | Path, meta: dict[str, Any] | None = None) -> None:
        """Write the actor only (about 2 MB for 3 x 500) and the demonstrations if any: what the demo
        ships and the edge loads."""
        save_checkpoint(
            {
                "format": CHECKPOINT_FORMAT,
                "config": self.config.to_json(),
                "update_dtype": str(self.update_dtype).removeprefix("torch."),
                "actor": self.actor.state_dict(),
                "train_state": {
                    "env_steps": self.state.env_steps,
                    "updates": self.state.updates,
                    "trials": self.state.trials,
                    "history": [],
                },
                # the demonstrations (~0.7 MB for 2,000 pairs) keep fine-tuning from this file
                # anchored by the BC term (bc_weight); Policy.load ignores them
                "demos": None if self.demo_obs is None else {"obs": self.demo_obs, "act": self.demo_act},
                "meta": dict(meta or {}),
            },
            path,
        )


def save_checkpoint(obj: dict[str, Any], path: str | Path) -> None:
    """Atomic save: write a temporary file next to `path`, fsync it, then os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600; a checkpoint is meant to be shared
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT or "actor" not in ck:
        raise CheckpointError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint")
    try:
        DdpgConfig.from_json(ck["config"])
    except (TypeError, KeyError, ValueError) as exc:
        raise CheckpointError(f"{path}: bad config in checkpoint: {exc}") from None
    for part in ("actor", "critic", "actor_target", "critic_target"):
        weights = ck.get(part)
        if weights is None:
            continue
        if not isinstance(weights, dict):
            raise CheckpointError(f"{path}: {part} is not a state dict")
        for k, v in weights.items():
            if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all()):
                raise CheckpointError(f"{path}: non-finite weights in {part}.{k}")
    return ck
