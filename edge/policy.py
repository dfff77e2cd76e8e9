"""Action encoding (Sec. 4.3.2) and the inference-only policy the live edge loads.

Action encoding: the actor outputs a in [-1, 1]^(2 + M) (tanh).

- lv = (a[0] + 1) / 2 x lv_max       in [0, lv_max]          (no reversing, as in TurtleBot3 DDPG)
- av = a[1] x av_max                  in [-av_max, av_max]
- AP = argmax(a[2:2+M])               one output per AP ("M logits + argmax")

We chose M logits over one binned continuous index because an index orders the APs (AP2 would lie
"between" AP1 and AP3), which has no meaning; with logits DDPG's deterministic gradient moves each
AP's score independently. With the `closest` and `best` strategies the AP outputs are ignored.

One robot's decision, shared by the training env and the live edge (one code path):

    policy = Policy.load("scenarios/policies/s2.pt")
    d = decide(policy, laser_m=..., camera_m=..., x_m=..., y_m=..., yaw_rad=...,   # odometry pose
               target_x_m=..., target_y_m=..., prev_lv_mps=..., prev_av_radps=...,
               snr_db=..., ap_xy_m=..., map_diagonal_m=..., dt_s=...)
    send Command(d.lv_mps, d.av_radps, ap=d.ap_index)     # d.safety_stop says if 25 cm fired

`decide` = `edge.state.build_state` -> actor -> `command_from_action` (decode, AP strategy, 25 cm
safety stop). The env calls `build_state` and `command_from_action` itself (it batches the actor
over K robots and adds exploration noise in between), so both run the same functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from edge.ddpg import Actor, CheckpointError, DdpgConfig, load_checkpoint, save_policy
from edge.safety import SAFETY_DISTANCE_M, stop_needed
from edge.state import build_state
from edge.strategies import STRATEGIES, ap_distances_m, choose_ap


def action_size(n_aps: int) -> int:
    return 2 + n_aps


def decode_action(
    action: np.ndarray, lv_max_mps: float, av_max_radps: float
) -> tuple[float, float, np.ndarray]:
    """[-1, 1]^(2+M) -> (lv_mps, av_radps, ap_logits). Values outside [-1, 1] are clipped."""
    a = np.asarray(action, dtype=np.float64)
    lv, av = _velocities(a, lv_max_mps, av_max_radps)
    return lv, av, _clipped_logits(a)


def _velocities(a: np.ndarray, lv_max_mps: float, av_max_radps: float) -> tuple[float, float]:
    # np.clip(a, -1, 1) of the first two values in Python floats: the same values (min / max of
    # floats, NaN kept as np.minimum / np.maximum keep it)
    a0, a1 = a[:2].tolist()
    a0 = min(max(a0, -1.0), 1.0)
    a1 = min(max(a1, -1.0), 1.0)
    return (a0 + 1.0) * 0.5 * lv_max_mps, a1 * av_max_radps


def _clipped_logits(a: np.ndarray) -> np.ndarray:
    # np.clip(a[2:], -1, 1) without its Python wrapper (the same values)
    return np.minimum(np.maximum(a[2:], -1.0), 1.0)


def encode_action(
    lv_mps: float, av_radps: float, ap_index: int, n_aps: int, lv_max_mps: float, av_max_radps: float
) -> np.ndarray:
    """The inverse of `decode_action` (used by scripted baselines and tests)."""
    a = -np.ones(action_size(n_aps), dtype=np.float32)
    a[0] = 2.0 * lv_mps / lv_max_mps - 1.0
    a[1] = av_radps / av_max_radps
    a[2 + ap_index] = 1.0
    return np.clip(a, -1.0, 1.0)


@dataclass
class Policy:
    """A trained actor plus what is needed to turn its output into (lv, av, AP)."""

    actor: Actor
    n_aps: int
    lv_max_mps: float
    av_max_radps: float
    strategy: str
    meta: dict[str, Any]

    @classmethod
    def load(cls, path: str | Path) -> Policy:
        ck = load_checkpoint(path)
        cfg = DdpgConfig.from_json(ck["config"])
        meta = dict(ck.get("meta", {}))
        try:
            n_aps = int(meta["n_aps"])
            lv_max = float(meta["lv_max_mps"])
            av_max = float(meta["av_max_radps"])
            strategy = str(meta.get("strategy", "learned"))
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: checkpoint meta lacks {exc}") from None
        if strategy not in STRATEGIES or cfg.act_dim != action_size(n_aps):
            raise CheckpointError(
                f"{path}: inconsistent checkpoint (strategy {strategy!r}, act_dim {cfg.act_dim})"
            )
        actor = Actor(cfg.obs_dim, cfg.act_dim, cfg.hidden)
        try:
            actor.load_state_dict(ck["actor"])
        except (RuntimeError, KeyError) as exc:
            raise CheckpointError(f"{path}: actor weights do not fit: {exc}") from None
        actor.eval()
        return cls(actor, n_aps, lv_max, av_max, strategy, meta)

    @classmethod
    def untrained(cls, meta: dict[str, Any], obs_dim: int, hidden: tuple[int, ...], seed: int = 0) -> Policy:
        """A freshly initialised actor (tests and benchmarks that need a policy file, not a trained
        one); `meta` is `edge.learner.policy_meta` of the env it is for."""
        torch.manual_seed(seed)
        actor = Actor(obs_dim, action_size(int(meta["n_aps"])), hidden)
        actor.eval()
        m = dict(meta)
        return cls(actor, m["n_aps"], m["lv_max_mps"], m["av_max_radps"], m.get("strategy", "learned"), m)

    def save(self, path: str | Path, *, seed: int = 0) -> None:
        """Write this policy as a policy file (atomic; what `Policy.load` reads back)."""
        save_policy(path, self.actor, self.meta, seed=seed)

    @property
    def obs_dim(self) -> int:
        return int(self.actor.net[0].in_features)

    @torch.no_grad()
    def raw(self, obs: np.ndarray) -> np.ndarray:
        return self.actor(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()

    def act(
        self,
        obs: np.ndarray,
        *,
        snr_db: np.ndarray | None = None,
        ap_dist_m: np.ndarray | None = None,
        strategy: str | None = None,
    ) -> tuple[float, float, int]:
        """One robot's state (Sec. 4.3.1) -> (lv_mps, av_radps, ap_index).

        `strategy` defaults to the one the policy was trained with; `best` needs `snr_db`
        (falls back to the SNR entries of the state), `closest` needs `ap_dist_m`.
        """
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"state must have shape ({self.obs_dim},), got {obs.shape}")
        lv, av, logits = decode_action(self.raw(obs), self.lv_max_mps, self.av_max_radps)
        strat = strategy or self.strategy
        if snr_db is None:
            snr_db = obs[-self.n_aps :]  # normalised SNR: the argmax is the same
        if ap_dist_m is None:
            if strat == "closest":
                raise ValueError("the closest strategy needs ap_dist_m")
            ap_dist_m = np.zeros(self.n_aps)
        return lv, av, choose_ap(strat, snr_db=snr_db, dist_m=ap_dist_m, ap_logits=logits)


@dataclass(frozen=True)
class Decision:
    """What the edge sends one robot for the next tick, and why."""

    lv_mps: float
    av_radps: float
    ap_index: int
    safety_stop: bool  # the 25 cm stop set lv to 0 (the turn is kept: turning moves no centre)
    proposed_lv_mps: float  # the actor's own velocities, before the safety stop
    proposed_av_radps: float


_new = object.__new__
_set = object.__setattr__


def new_decision(
    lv_mps: float,
    av_radps: float,
    ap_index: int,
    safety_stop: bool,
    proposed_lv_mps: float,
    proposed_av_radps: float,
) -> Decision:
    """What Decision(...) builds (the same fields in the same order, so it compares and pickles the
    same), without the frozen dataclass's one object.__setattr__ per field: one per robot-step."""
    d = _new(Decision)
    _set(
        d,
        "__dict__",
        {
            "lv_mps": lv_mps,
            "av_radps": av_radps,
            "ap_index": ap_index,
            "safety_stop": safety_stop,
            "proposed_lv_mps": proposed_lv_mps,
            "proposed_av_radps": proposed_av_radps,
        },
    )
    return d


def command_from_action(
    action: np.ndarray,
    *,
    strategy: str,
    snr_db: np.ndarray,
    ap_dist_m: np.ndarray,
    laser_m: np.ndarray,
    lv_max_mps: float,
    av_max_radps: float,
    dt_s: float,
    safety_distance_m: float = SAFETY_DISTANCE_M,
    laser_nearest_m: float | None = None,
) -> Decision:
    """Actor output in [-1, 1]^(2+M) -> the command sent: decode (Sec. 4.3.2), AP by `strategy`
    (closest by `ap_dist_m`, best by `snr_db` (Eq. 8), learned by the actor's logits), then the
    edge's 25 cm safety stop on the laser scan the state was built from (Sec. 4.3.5).
    `laser_nearest_m`, if given, must be min(laser_m) (the env has it from the reward)."""
    a = np.asarray(action, dtype=np.float64)
    lv, av = _velocities(a, lv_max_mps, av_max_radps)
    # the logits only matter to the learned strategy (edge.strategies.choose_ap)
    logits = _clipped_logits(a) if strategy == "learned" else a
    ap = choose_ap(strategy, snr_db=np.asarray(snr_db), dist_m=np.asarray(ap_dist_m), ap_logits=logits)
    if stop_needed(laser_m, lv, av, dt_s, safety_distance_m, nearest_m=laser_nearest_m):
        # stop the centre, keep the turn: a robot stopped facing a wall must be able to turn away
        # (with (0, 0) a deterministic policy proposing the same action froze there for good)
        return new_decision(0.0, av, ap, True, lv, av)
    return new_decision(lv, av, ap, False, lv, av)


def decide(
    policy: Policy,
    *,
    laser_m: np.ndarray,
    camera_m: np.ndarray,
    x_m: float,
    y_m: float,
    yaw_rad: float,
    target_x_m: float,
    target_y_m: float,
    prev_lv_mps: float,
    prev_av_radps: float,
    snr_db: np.ndarray,
    ap_xy_m: np.ndarray,
    map_diagonal_m: float,
    dt_s: float,
    strategy: str | None = None,
) -> Decision:
    """One robot's decision from what the edge has: the uplink's laser and camera (as received,
    float32), its odometry pose, the target, the last command sent, and each AP's SNR from the link
    states. The env runs exactly these steps (docs/module3.md, "one code path")."""
    obs = build_state(
        laser_m=laser_m,
        camera_m=camera_m,
        x_m=x_m,
        y_m=y_m,
        yaw_rad=yaw_rad,
        target_x_m=target_x_m,
        target_y_m=target_y_m,
        prev_lv_mps=prev_lv_mps,
        prev_av_radps=prev_av_radps,
        snr_db=snr_db,
        lv_max_mps=policy.lv_max_mps,
        av_max_radps=policy.av_max_radps,
        map_diagonal_m=map_diagonal_m,
    )
    if obs.shape != (policy.obs_dim,):
        raise ValueError(f"state has {obs.shape[0]} values; the policy expects {policy.obs_dim}")
    return command_from_action(
        policy.raw(obs),
        strategy=strategy or policy.strategy,
        snr_db=snr_db,
        ap_dist_m=ap_distances_m(x_m, y_m, ap_xy_m),
        laser_m=laser_m,
        lv_max_mps=policy.lv_max_mps,
        av_max_radps=policy.av_max_radps,
        dt_s=dt_s,
    )
