"""Action encoding (Sec. 4.3.2) and the inference-only policy the live edge loads.

Action encoding: the actor outputs a in [-1, 1]^(2 + M) (tanh).

- lv = (a[0] + 1) / 2 x lv_max       in [0, lv_max]          (no reversing, as in TurtleBot3 DDPG)
- av = a[1] x av_max                  in [-av_max, av_max]
- AP: one output per AP, read by the learned strategy's handover rule (`HandoverRule`): each
  output is that AP's offset on its measured SNR (a learned cell individual offset, +-offset_db),
  and the robot leaves its serving AP only for an AP it can hear (SNR >= lambda) whose offset SNR
  beats the serving AP's by hysteresis_db (the A3 "neighbour better than serving + hysteresis"
  event a radio's handover runs). Policies without a rule in their meta (trained before it) and
  calls without the serving AP use the plain argmax(a[2:2+M]) ("M logits + argmax").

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

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from edge.ddpg import Actor, CheckpointError, DdpgConfig, load_checkpoint, save_policy
from edge.safety import SAFETY_DISTANCE_M, stop_needed
from edge.state import build_state, snr_slice, state_size
from edge.strategies import STRATEGIES, ap_distances_m, choose_ap


def action_size(n_aps: int) -> int:
    return 2 + n_aps


@dataclass(frozen=True)
class HandoverRule:
    """How the learned strategy turns the actor's M AP outputs into the AP (Sec. 4.3.2).

    The plain argmax of M outputs flips whenever two outputs cross, and a deterministic actor's
    outputs cross all the time when the critic gives them no gradient (39 handovers per trial and
    a 0.21 outage ratio on S2, docs/results/learned_ap.txt): the choice is noise. A radio never
    hands over like that. Its handover (3GPP's A3 event, Wi-Fi roaming) moves to a neighbour only
    when the neighbour's signal plus its offset beats the serving one's by a hysteresis margin, and
    the cell individual offsets are what mobility-optimisation learners tune. So the actor's output
    j is AP j's offset, `offset_db` x a_j dB, and from the serving AP c the robot moves to

        j* = argmax_j  snr_j + offset_db x a_j   over the APs it can hear (snr_j >= lambda),
             if that beats snr_c + offset_db x a_c + hysteresis_db; else it stays on c.

    With outputs at 0 and no hysteresis this is best-SNR (Eq. 8); the actor shifts each AP by up to
    offset_db either way, i.e. it can hold or leave any AP whose SNR is within 2 x offset_db of the
    other's: on the paper's floors (SNR <= 23 dB) that is every AP it can hear.

    In training, `choice_weight` weighs the reward's part that the AP choice decides (the SNR lost
    against the strongest AP; edge.reward.reward_terms): at Eq. 6's weight 1 it is ~0.2 per step
    against ~9 of progress, and the critic gave the AP outputs no usable gradient. That part is
    largest on the strongest AP, i.e. best-SNR is its optimum, so it cannot teach the one thing a
    learned choice can do better: leave the serving AP *before* it falls below lambda (the robot
    cannot be commanded in outage, so it stays there until its radio roams). `outage_weight` is a
    penalty per step on an AP in outage (Eq. 12) that does (not in the paper; 0 turns it off).
    """

    offset_db: float = 10.0  # an AP output of +-1 moves that AP's SNR by +-10 dB
    hysteresis_db: float = 2.0  # a typical Wi-Fi / LTE handover margin (2-3 dB)
    # Training: the weight of the reward's AP-choice part (edge.reward.reward_terms choice_weight);
    # the velocities' reward stays Eq. 6-10
    choice_weight: float = 10.0
    # Training: the reward's penalty per step on an AP in outage (about a fifth of a full-speed
    # step's progress, 9.2), so that a handover a few steps early on a slightly weaker AP
    # (choice_weight x 0.08 a step for 2 dB) pays for the outage ticks it saves
    outage_weight: float = 2.0
    # Training: the reward's cost per handover the learned strategy makes, on top of Eq. 10's Phi
    # (about 0.4 at kappa = 1). On S4 the learned choice ping-ponged between two APs 2.3 dB apart
    # every 3 ticks (23 handovers in a trial that timed out): 3 ticks on the weaker AP cost
    # choice_weight x 0.09 x 3 = 2.8, a handover only Phi. At 2 it met S4's learned AP target on
    # 3 of 3 seeds (from 1 of 3 at 0) but S2's on 1 of 3 (from 2 of 3; steps), so it is per
    # floor: None takes the scenario's `[reward] handover_weight` (S4 2, the others 0; the env
    # resolves it), `darwin train --handover-weight` sets it (docs/notes/2026-12-25-handover-cost.md).
    handover_weight: float | None = None

    def __post_init__(self) -> None:
        for name, v in (
            ("offset_db", self.offset_db),
            ("hysteresis_db", self.hysteresis_db),
            ("choice_weight", self.choice_weight),
            ("outage_weight", self.outage_weight),
            ("handover_weight", self.handover_weight),
        ):
            if v is None and name == "handover_weight":
                continue  # the scenario's
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 100.0:  # NaN too
                raise ValueError(f"handover rule: {name} must be a number in [0, 100], got {v!r}")

    def to_json(self) -> dict[str, float]:
        return {
            "offset_db": float(self.offset_db),
            "hysteresis_db": float(self.hysteresis_db),
            "choice_weight": float(self.choice_weight),
            "outage_weight": float(self.outage_weight),
            "handover_weight": float(self.handover_weight or 0.0),
        }

    def resolved(self, scenario_weight: float) -> HandoverRule:
        """This rule with the scenario's handover weight where it has none of its own."""
        if self.handover_weight is not None:
            return self
        return replace(self, handover_weight=float(scenario_weight))

    @classmethod
    def from_meta(cls, meta: dict[str, Any]) -> HandoverRule | None:
        """The rule a policy file records (`meta["ap_rule"]`); None for files from before it (the
        plain argmax they were trained with)."""
        d = meta.get("ap_rule")
        if d is None:
            return None
        keys = {"offset_db", "hysteresis_db", "choice_weight", "outage_weight", "handover_weight"}
        if not isinstance(d, dict) or not {"offset_db", "hysteresis_db"} <= set(d) or not set(d) <= keys:
            raise ValueError(
                f"ap_rule must be {{{', '.join(sorted(keys))}}} (offset_db, hysteresis_db required), got {d!r}"
            )
        # __post_init__ checks and names each value; a rule recorded without a weight trained at 1,
        # one recorded without an outage weight trained with none
        return cls(
            d["offset_db"],
            d["hysteresis_db"],
            d.get("choice_weight", 1.0),
            d.get("outage_weight", 0.0),
            d.get("handover_weight", 0.0),
        )

    def choose(self, ap_out: list[float], snr_db: list[float], serving: int, outage_db: float) -> int:
        """The AP for the next tick (pure; lists of M floats; `ap_out` already clipped to [-1, 1])."""
        off = self.offset_db
        best = serving
        best_score = snr_db[serving] + off * ap_out[serving] + self.hysteresis_db
        for j, s in enumerate(snr_db):
            if j != serving and s >= outage_db:  # an AP below lambda cannot be associated (Eq. 12)
                score = s + off * ap_out[j]
                if score > best_score:
                    best, best_score = j, score
        return best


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
    # the learned strategy's handover rule it was trained with (meta["ap_rule"]); None: a file from
    # before the rule, whose AP is the plain argmax of its outputs
    ap_rule: HandoverRule | None = None
    # the critic that trained the actor (edge.learner_sb3.critic_state), when the file has one: what
    # the live retrainer fine-tunes with (edge.learner.fine_tune). Not used to act.
    critic: dict[str, torch.Tensor] | None = None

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
        try:
            ap_rule = HandoverRule.from_meta(meta)
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: checkpoint meta: {exc}") from None
        if strategy not in STRATEGIES or cfg.act_dim != action_size(n_aps):
            raise CheckpointError(
                f"{path}: inconsistent checkpoint (strategy {strategy!r}, act_dim {cfg.act_dim})"
            )
        with_assoc = meta.get("state_assoc", False)
        if not isinstance(with_assoc, bool) or cfg.obs_dim != state_size(n_aps, with_assoc):
            raise CheckpointError(
                f"{path}: inconsistent checkpoint (obs_dim {cfg.obs_dim} for {n_aps} APs with "
                f"state_assoc {with_assoc!r}; expected {state_size(n_aps, bool(with_assoc))})"
            )
        actor = Actor(cfg.obs_dim, cfg.act_dim, cfg.hidden)
        try:
            actor.load_state_dict(ck["actor"])
        except (RuntimeError, KeyError) as exc:
            raise CheckpointError(f"{path}: actor weights do not fit: {exc}") from None
        actor.eval()
        return cls(actor, n_aps, lv_max, av_max, strategy, meta, ap_rule, ck.get("critic"))

    @classmethod
    def untrained(cls, meta: dict[str, Any], obs_dim: int, hidden: tuple[int, ...], seed: int = 0) -> Policy:
        """A freshly initialised actor (tests and benchmarks that need a policy file, not a trained
        one); `meta` is `edge.learner.policy_meta` of the env it is for."""
        torch.manual_seed(seed)
        actor = Actor(obs_dim, action_size(int(meta["n_aps"])), hidden)
        actor.eval()
        m = dict(meta)
        strategy = m.get("strategy", "learned")
        return cls(
            actor, m["n_aps"], m["lv_max_mps"], m["av_max_radps"], strategy, m, HandoverRule.from_meta(m)
        )

    def save(self, path: str | Path, *, seed: int = 0) -> None:
        """Write this policy as a policy file (atomic; what `Policy.load` reads back)."""
        save_policy(
            path, self.actor, self.meta, seed=seed, extra={"critic": self.critic} if self.critic else None
        )

    @property
    def obs_dim(self) -> int:
        return int(self.actor.net[0].in_features)

    @property
    def state_assoc(self) -> bool:
        """The state ends with the serving AP's one-hot (edge.state, with_assoc)."""
        return bool(self.meta.get("state_assoc", False))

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
            snr_db = obs[snr_slice(self.n_aps)]  # normalised SNR: the argmax is the same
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
    ap_rule: HandoverRule | None = None,
    serving_ap: int | None = None,
    outage_db: float = -math.inf,
) -> Decision:
    """Actor output in [-1, 1]^(2+M) -> the command sent: decode (Sec. 4.3.2), AP by `strategy`
    (closest by `ap_dist_m`, best by `snr_db` (Eq. 8), learned by the actor's AP outputs: through
    `ap_rule` from `serving_ap` (the AP the robot is on, lambda = `outage_db`) when both are given,
    else their argmax), then the edge's 25 cm safety stop on the laser scan the state was built
    from (Sec. 4.3.5). `laser_nearest_m`, if given, must be min(laser_m) (the env has it from the
    reward)."""
    a = np.asarray(action, dtype=np.float64)
    lv, av = _velocities(a, lv_max_mps, av_max_radps)
    if strategy == "learned" and ap_rule is not None and serving_ap is not None:
        snr = snr_db.tolist() if isinstance(snr_db, np.ndarray) else [float(x) for x in snr_db]
        ap = ap_rule.choose(_clipped_logits(a).tolist(), snr, int(serving_ap), outage_db)
    else:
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
    serving_ap: int | None = None,
    outage_db: float = -math.inf,
) -> Decision:
    """One robot's decision from what the edge has: the uplink's laser and camera (as received,
    float32), its odometry pose, the target, the last command sent, and each AP's SNR from the link
    states; for the learned strategy also the AP the robot is on (`serving_ap`) and lambda
    (`outage_db`), which the policy's handover rule reads. The env runs exactly these steps
    (docs/module3.md, "one code path")."""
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
        with_assoc=policy.state_assoc,
        serving_ap=serving_ap,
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
        ap_rule=policy.ap_rule,
        serving_ap=serving_ap,
        outage_db=outage_db,
    )
