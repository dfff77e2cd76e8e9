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

Update speed (issue #6, docs/module3.md "Training wall time"): the update's forward and backward
passes are written out (`ManualMlp`, no autograd in the update), feature-major (a column per sample:
the layout oneDNN's AMX matmuls run fastest in), with the hidden layers in bfloat16 where the CPU
has AMX-BF16 (`DdpgConfig.update_dtype`): bf16 shadows of the fp32 master weights, cast once per
pass; fp32 Adam (torch's fused CPU kernel) and fp32 output layers (Q reaches thousands; bf16 keeps 8
mantissa bits). Only the gradients the update needs are computed (not the critic's weights in the
actor loss, nor the inputs of the first layers); the Polyak update is one `torch._foreach_lerp_`.
Inference (`act`, `edge.policy.Policy`) stays the plain fp32 nn.Module.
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
    # Precision of the update's hidden layers: "auto" = bfloat16 where the CPU runs it natively
    # (AMX-BF16 through oneDNN: the 3 x 500 matmuls ~3x faster than fp32) and the layers are wide
    # (BF16_MIN_WIDTH), else float32; "float32" / "bfloat16" force one.
    # Weights, Adam and the output layers stay fp32 either way; acting is always fp32.
    update_dtype: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.update_dtype not in UPDATE_DTYPES:
            raise ValueError(f"update_dtype {self.update_dtype!r} is not one of {', '.join(UPDATE_DTYPES)}")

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


UPDATE_DTYPES = ("auto", "float32", "bfloat16")


def bf16_is_native() -> bool:
    """True where oneDNN runs bfloat16 matmuls in hardware (AMX tiles, AVX512-BF16); elsewhere
    torch emulates bf16 and it is slower than fp32."""
    try:
        return bool(torch.cpu._is_amx_tile_supported()) and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # an older torch or a build without oneDNN
        return False


# "auto" picks bf16 only for layers this wide: at 64 units the casts cost more than the matmuls
# save (measured with the autocast update: 30 seeded trials of a 2 x 64 net took 11.7 s in bf16,
# 7.4 s in fp32); it also keeps the seeded learning test of tests/test_training.py in fp32.
BF16_MIN_WIDTH = 256


def resolve_update_dtype(name: str, hidden: tuple[int, ...] = ()) -> torch.dtype:
    """The dtype of the update's matmuls for DdpgConfig.update_dtype `name` and layer widths."""
    if name == "auto":
        wide = max(hidden, default=0) >= BF16_MIN_WIDTH
        return torch.bfloat16 if wide and bf16_is_native() else torch.float32
    if name not in UPDATE_DTYPES:
        raise ValueError(f"update_dtype {name!r} is not one of {', '.join(UPDATE_DTYPES)}")
    return torch.bfloat16 if name == "bfloat16" else torch.float32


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


class ManualMlp:
    """Forward and backward of one `mlp()` network written out, for the update (issue #6).

    Why not autograd + autocast: on the 3 x 500 update they cost about as much as the matmuls
    (docs/module3.md, "Training wall time"): autocast casts every weight at every use and
    backward casts the gradients back, and autograd runs the graph op by op, including gradients
    nobody needs (the critic's weights in the actor loss, the first layer's input). Here the hidden
    layers compute in `dtype` from shadow copies of the fp32 master weights, cast once per forward
    pass (never cached across passes: whatever wrote the masters, an optimizer step, the Polyak
    lerp, a retraining swap, the pass sees it); the output layer computes in fp32 from the master
    weights (Q reaches the thousands, bf16 keeps 8 mantissa bits). Gradients land in fp32 buffers
    that Adam reads as `.grad`. `tests/test_ddpg.py` checks it against plain fp32 autograd.
    """

    def __init__(self, net: nn.Sequential, dtype: torch.dtype):
        self.net = net
        linears = [m for m in net if isinstance(m, nn.Linear)]
        self.params = [p for layer in linears for p in (layer.weight, layer.bias)]
        self.head_w, self.head_b = linears[-1].weight.detach(), linears[-1].bias.detach()
        self.n_hidden = len(linears) - 1
        self.dtype = dtype
        self.masters = [p.detach() for p in self.params[:-2]]  # hidden layers: w1, b1, w2, b2, ...
        # fp32: the masters themselves; bf16: copies cast by every forward()
        fp32 = dtype == torch.float32
        self.shadows = self.masters if fp32 else [torch.empty_like(m, dtype=dtype) for m in self.masters]
        self.grads = [torch.zeros_like(p) for p in self.params]

    def forward(self, x_t: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Inputs as columns, `x_t` (n_in, batch) -> (output (n_out, batch) in fp32, the
        activations [x_t, h1_t, ..., hL_t] in `dtype` that backward() needs).

        Feature-major on purpose: oneDNN packs the right-hand operand of each matmul for AMX at
        every call, so W @ h_t (a 500 x 128 activation packed) runs in ~80 us where h @ W.T (the
        500 x 500 weight packed) takes ~130 us (1 thread, bf16, batch 128)."""
        if self.shadows is not self.masters:
            torch._foreach_copy_(self.shadows, self.masters)
        h = x_t.to(self.dtype).contiguous()
        acts = [h]
        for i in range(self.n_hidden):
            h = torch.addmm(self.shadows[2 * i + 1].unsqueeze(1), self.shadows[2 * i], h).relu_()
            acts.append(h)
        return torch.addmm(self.head_b.unsqueeze(1), self.head_w, h.float()), acts

    def backward(
        self,
        acts: list[torch.Tensor],
        d_out_t: torch.Tensor,
        *,
        weight_grads: bool,
        input_rows: slice | None = None,
    ) -> torch.Tensor | None:
        """Backpropagate d_out_t = dLoss/d(output) (n_out, batch), fp32. With `weight_grads` the
        parameter gradients go to self.grads; returns dLoss/d(input)[input_rows] (fp32, rows are
        input features; None without input_rows)."""
        if weight_grads:
            torch.mm(d_out_t, acts[-1].float().t(), out=self.grads[-2])
            torch.sum(d_out_t, 1, out=self.grads[-1])
        d = torch.mm(self.head_w.t(), d_out_t).to(self.dtype)
        d_in = None
        for i in range(self.n_hidden - 1, -1, -1):
            d = torch.ops.aten.threshold_backward(d, acts[i + 1], 0)  # ReLU: zero where h = 0
            if weight_grads:
                self.grads[2 * i].copy_(torch.mm(d, acts[i].t()))
                torch.sum(d, 1, dtype=torch.float32, out=self.grads[2 * i + 1])
            if i > 0:
                d = torch.mm(self.shadows[2 * i].t(), d)
            elif input_rows is not None:
                d_in = torch.mm(self.shadows[0][:, input_rows].t(), d).float()
        return d_in

    def step(self, opt: torch.optim.Optimizer) -> None:
        for p, g in zip(self.params, self.grads, strict=True):
            p.grad = g
        opt.step()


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
        self.update_dtype = resolve_update_dtype(config.update_dtype, config.hidden)
        self._kernels: dict[str, ManualMlp] = {}  # the update's hand-written passes, by network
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
    def _manual(self, name: str) -> ManualMlp:
        """The hand-written kernel of network `name` ("actor", "critic_target", ...)."""
        net = getattr(self, name).net
        kernel = self._kernels.get(name)
        if kernel is None or kernel.net is not net:  # built once; rebuilt if the module was replaced
            kernel = self._kernels[name] = ManualMlp(net, self.update_dtype)
        return kernel

    @torch.no_grad()
    def update(self, actor: bool = True) -> dict[str, float]:
        """One DDPG step on a minibatch; `actor=False` fits the critic only (a warm-up after
        behaviour cloning, so a random critic does not drag a demonstrated actor away).

        Order as in Lillicrap et al. (Alg. 1) and CleanRL: the critic steps first, the actor's
        gradient then goes through the updated critic, then both targets move by tau. Forward and
        backward are written out (`ManualMlp`); `tests/test_ddpg.py` checks them against autograd."""
        c = self.config
        b = c.batch_size
        obs, act, rew, nxt, term = self.buffer.sample(b, self.rng)
        actor_k, critic_k = self._manual("actor"), self._manual("critic")

        # critic: y = r + gamma (1 - terminated) Q'(s', mu'(s')), loss = mean (Q(s, a) - y)^2;
        # every pass is feature-major (ManualMlp.forward): a row per feature, a column per sample
        nxt_t = nxt.t()
        a_next_t = torch.tanh(self._manual("actor_target").forward(nxt_t)[0])
        q_next = self._manual("critic_target").forward(torch.cat([nxt_t, a_next_t]))[0][0]
        y = c.reward_scale * rew + c.gamma * (1.0 - term) * q_next
        q_out, q_acts = critic_k.forward(torch.cat([obs, act], dim=1).t())
        td = q_out[0] - y
        critic_loss = td.square().mean()
        critic_k.backward(q_acts, (2.0 / b) * td.unsqueeze(0), weight_grads=True)
        critic_k.step(self.critic_opt)

        # actor: loss = -mean Q(s, mu(s)) through the updated critic (+ the BC term with demos)
        use_bc = c.bc_weight > 0.0 and self.demo_obs is not None and self.demo_act is not None
        actor_in = obs
        if use_bc:
            assert self.demo_obs is not None and self.demo_act is not None
            idx = torch.from_numpy(self.rng.integers(0, self.demo_obs.shape[0], size=b))
            demo_act_t = torch.index_select(self.demo_act, 0, idx).t()
            actor_in = torch.cat([obs, torch.index_select(self.demo_obs, 0, idx)])  # one pass for both
        z_t, a_acts = actor_k.forward(actor_in.t())
        pi_all_t = torch.tanh(z_t)
        pi_t = pi_all_t[:, :b]
        qpi_out, qpi_acts = critic_k.forward(torch.cat([obs.t(), pi_t]))
        q_pi = qpi_out[0]
        if use_bc:
            # DDPG + BC (Nair et al. 2018) with Q divided by mean |Q| (TD3+BC); the divisor is a constant
            q_scale = q_pi.abs().mean().clamp_min(1e-6)
            demo_pi_t = pi_all_t[:, b:]
            bc = (demo_pi_t - demo_act_t).square().mean()
            actor_loss = -q_pi.mean() / q_scale + c.bc_weight * bc
            d_q = -1.0 / (b * float(q_scale))
        else:
            actor_loss = -q_pi.mean()
            d_q = -1.0 / b
        if actor:
            # the critic's input gradient only: its weight gradients of this loss are not needed
            d_pi_t = critic_k.backward(
                qpi_acts, torch.full((1, b), d_q), weight_grads=False, input_rows=slice(c.obs_dim, None)
            )
            assert d_pi_t is not None
            if use_bc:
                d_demo_t = (2.0 * c.bc_weight / demo_pi_t.numel()) * (demo_pi_t - demo_act_t)
                d_pi_t = torch.cat([d_pi_t, d_demo_t], dim=1)
            actor_k.backward(a_acts, d_pi_t * (1.0 - pi_all_t.square()), weight_grads=True)  # tanh'
            actor_k.step(self.actor_opt)

        torch._foreach_lerp_(self._target_params, self._online_params, c.tau)  # Polyak
        self.state.updates += 1
        return {
            "critic_loss": float(critic_loss),
            "actor_loss": float(actor_loss),
            "q_mean": float(q_out.mean()),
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
    return ck
