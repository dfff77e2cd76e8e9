"""The serving policy's network and file format: `Actor`, `save_checkpoint`, `load_checkpoint`.

Every learner (`edge.learner`: stable-baselines3 TD3 / DDPG / SAC) writes its deterministic actor
as an `Actor`: Linear/ReLU layers then tanh, sizes as in the TurtleBot3 DDPG code the paper builds
on (3 x 500 by default for DDPG). Actions live in [-1, 1]^(2 + M); `edge.policy.decode_action` maps
them to (lv, av, AP). One actor serves every robot (parameter sharing).

A policy file (format darwin-ddpg/1, the name kept so that every file written so far still loads)
is a torch dict loaded with `weights_only=True`: "actor" (state dict), "config" (the actor's shape,
`DdpgConfig`), "meta" (`edge.learner.policy_meta`), "train_state" and optionally "learner".
`save_checkpoint` writes a temporary file in the same directory and `os.replace`s it, so an
interrupted save leaves the previous file intact; `load_checkpoint` refuses a missing, unreadable,
foreign, badly shaped or non-finite file with a one-line `CheckpointError`.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

CHECKPOINT_FORMAT = "darwin-ddpg/1"


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or of the wrong shape."""


@dataclass(frozen=True)
class DdpgConfig:
    """The actor's shape as a policy file records it under "config". Files written by the old
    hand-written DDPG also carry its training settings (actor_lr, tau, ...): `from_json` ignores
    them, so those files still load."""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (500, 500, 500)  # TurtleBot3 DDPG code
    seed: int = 0

    def __post_init__(self) -> None:
        sizes = (self.obs_dim, self.act_dim, *self.hidden)
        if not all(type(n) is int and n > 0 for n in sizes):
            raise ValueError(f"obs_dim, act_dim and hidden must be positive integers, got {sizes}")

    def to_json(self) -> dict[str, Any]:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.hidden),
            "seed": self.seed,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> DdpgConfig:
        d = dict(d)
        d["hidden"] = tuple(d.get("hidden", (500, 500, 500)))
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in known})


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


def actor_config(actor: Actor, seed: int = 0) -> DdpgConfig:
    """The shape record of `actor` (its Linear layers' sizes)."""
    sizes = [m for m in actor.net if isinstance(m, nn.Linear)]
    return DdpgConfig(
        obs_dim=sizes[0].in_features,
        act_dim=sizes[-1].out_features,
        hidden=tuple(m.out_features for m in sizes[:-1]),
        seed=seed,
    )


def save_policy(
    path: str | Path,
    actor: Actor,
    meta: dict[str, Any],
    *,
    seed: int = 0,
    train_state: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write a policy file (atomic): the actor, its shape, `meta` and the training counters."""
    save_checkpoint(
        {
            "format": CHECKPOINT_FORMAT,
            "config": actor_config(actor, seed).to_json(),
            "actor": actor.state_dict(),
            "train_state": dict(train_state or {"env_steps": 0, "updates": 0, "trials": 0, "history": []}),
            **(extra or {}),
            "meta": dict(meta),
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
