"""Module 3's one learner: DDPG, TD3 or SAC (stable-baselines3) on the DARWIN env, and the policy
file the edge serves.

    from edge.learner import LearnerConfig, make_learner, fine_tune, load_learner

    cfg = LearnerConfig(algo="td3", seed=0)                 # validated at construction (ValueError)
    lr = make_learner(lambda: DarwinEnv(scenario), cfg)      # env, env factory, or DarwinParallelEnv
    lr.learn(40_000, eval_every=2_500, checkpoint="runs/s2.ckpt", policy_out="runs/s2.pt")
    lr.evaluate(trials=20, seed=1000)                        # the `darwin eval` summary (dict)
    lr.evaluate(trials=40, seed=500, targets="cover")       # what selection scores
    policy = lr.export_policy(meta)                          # edge.policy.Policy (the serving actor)
    lr.write_policy("runs/s2.pt", meta)                      # what `darwin up` / the edge load
    lr.save("runs/s2.ckpt"); lr = load_learner("runs/s2.ckpt", env_factory)   # atomic; resumable
    new = fine_tune("scenarios/policies/s2.pt", twin_env_factory, steps=3_000)  # the live retrainer

- `LearnerConfig` (frozen): algo ddpg | td3 | sac, net_arch, lr, batch_size, buffer_size,
  learning_starts, train_max_steps (the trial cap while training: 400, not Sec. 5.2's 2,000, see
  docs/notes/2026-12-22-learner.md), noise (exploration sigma in action units, 0.1; 0 = none,
  TD3's default in stable-baselines3), noise_kind (ou | normal) and ou_theta, gamma, tau,
  reward_scale, device auto | cpu | cuda, seed. `LearnerConfig.paper_ddpg()` is Sec. 5.2's DDPG:
  3 x 500 ReLU, Adam 1e-4.
- `Learner.learn(steps, ...)` runs `steps` more env steps (robot-steps), evaluates every
  `eval_every` steps on held-out trials (seed `eval_seed`, the scenario's starts, targets that
  cover the floor evenly: `edge.training.cover_targets`, corners and wall edges included), keeps
  the best actor by (success, -collisions, -mean steps), saves the resumable checkpoint
  atomically after each evaluation and writes the best actor to `policy_out`.
  `stop_event` (threading.Event) ends it between steps; `progress=True` shows a tqdm bar from the
  resumed position; `on_eval(row)` sees each evaluation.
- The served policy is always `edge.policy.Policy` (format darwin-ddpg/1: the actor as
  `edge.ddpg.Actor`, Linear/ReLU then tanh): TD3's and DDPG's `actor.mu` and SAC's
  `latent_pi` + `mu` (its deterministic action, tanh of the mean) map onto it layer by layer, so the
  edge's one inference path is unchanged whatever trained it.
- Multi-robot parameter sharing: given a `DarwinParallelEnv` of K robots, the learner trains on
  `RobotsVecEnv`, a stable-baselines3 VecEnv whose K entries are the robots (one actor, one buffer);
  a robot that arrives or collides is respawned alone (`DarwinParallelEnv.respawn`).

Nothing here assumes the CPU: the networks live on `device`; exporting copies the actor to the CPU.
The stable-baselines3 side (env adapters, model building, actor copies) is `edge.learner_sb3`.
"""

from __future__ import annotations

import io
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from edge.ddpg import CheckpointError, save_checkpoint, save_policy
from edge.env import DarwinEnv, DarwinParallelEnv
from edge.learner_sb3 import (  # noqa: F401 - the stable-baselines3 side, re-exported
    DEVICES,
    EnvFactory,
    EnvLike,
    _actor_linears,
    _algo_class,
    _build_model,
    _core,
    _robots_vec_env_class,
    _target_actor_linears,
    _TrainEnv,
    _vec_env,
    actor_from_model,
    critic_state,
    load_actor_into_model,
    load_critic_into_model,
    quiet,
    resolve_device,
)
from edge.policy import Policy

ALGOS = ("ddpg", "td3", "sac")
NOISE_KINDS = ("normal", "ou")
LEARNER_FORMAT = "darwin-learner/1"


@dataclass(frozen=True)
class LearnerConfig:
    """How one learner is built. Defaults: stable-baselines3's TD3 (lr 1e-3, batch 256, warm-up
    100, policy delay 2, target smoothing 0.2) with [256, 256] nets, Ornstein-Uhlenbeck
    exploration noise (sigma 0.1, theta 0.15) and training trials capped at 400 steps
    (docs/module3.md, "Learner"). Without noise a deterministic actor that settles on turning in
    place never tries anything else (docs/notes/2026-12-22-seeds.md); with independent Gaussian
    noise one parked at a shelf, its forward proposal zeroed by the safety stop, rarely turns for
    long enough to get free (docs/notes/2026-12-22-ou-noise.md)."""

    algo: str = "td3"
    net_arch: tuple[int, ...] = (256, 256)
    lr: float = 1e-3
    batch_size: int = 256
    buffer_size: int = 200_000
    learning_starts: int = 100
    train_max_steps: int = 400
    noise: float = 0.1  # exploration sigma in action units (ddpg / td3; sac ignores it)
    # The exploration noise's process (ddpg / td3): "normal", independent Gaussian draws each step;
    # "ou", Ornstein-Uhlenbeck (DDPG's, Lillicrap et al. 2016: x += theta (0 - x) + sigma N(0, 1)
    # per step, reset with each trial), whose draws stay correlated for about 1 / theta steps, so
    # a robot parked at a shelf turns for long enough to get free.
    noise_kind: str = "ou"
    ou_theta: float = 0.15
    # The sigma of the M AP outputs (ddpg / td3) when it differs from `noise`; None: `noise`. The
    # learned strategy's rule (edge.policy.HandoverRule) moves an AP's SNR by 10 dB per unit of
    # output against a 2 dB hysteresis, so noise 0.1 on these outputs (OU std 0.19, 2.7 dB between
    # two APs) triggers handovers the actor did not choose, each a 2-tick blind link
    ap_noise: float | None = None
    gamma: float = 0.99
    tau: float = 0.005
    reward_scale: float = 1.0  # the critic learns Q of reward x scale (the env's reward is unchanged)
    device: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "net_arch", tuple(int(h) for h in self.net_arch))
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; allowed: {', '.join(ALGOS)}")
        if self.noise_kind not in NOISE_KINDS:
            raise ValueError(f"unknown noise_kind {self.noise_kind!r}; allowed: {', '.join(NOISE_KINDS)}")
        if self.device not in DEVICES:
            raise ValueError(f"unknown device {self.device!r}; allowed: {', '.join(DEVICES)}")
        if not self.net_arch or any(h < 1 or h > 100_000 for h in self.net_arch):
            raise ValueError(f"net_arch must be 1 or more layer widths in 1..100000, got {self.net_arch}")
        checks = (
            ("lr", self.lr, 1e-8, 1.0),
            ("batch_size", self.batch_size, 1, 1_000_000),
            ("buffer_size", self.buffer_size, 1, 100_000_000),
            ("learning_starts", self.learning_starts, 0, 100_000_000),
            ("train_max_steps", self.train_max_steps, 1, 10_000_000),
            ("noise", self.noise, 0.0, 2.0),
            ("ou_theta", self.ou_theta, 1e-3, 1.0),
            ("gamma", self.gamma, 0.0, 1.0),
            ("tau", self.tau, 1e-6, 1.0),
            ("reward_scale", self.reward_scale, 1e-6, 1e6),
            ("seed", self.seed, 0, 2**32 - 1),
        ) + ((("ap_noise", self.ap_noise, 0.0, 2.0),) if self.ap_noise is not None else ())
        for name, v, lo, hi in checks:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
            if not lo <= v <= hi:
                raise ValueError(f"{name} must be in [{lo:g}, {hi:g}], got {v!r}")

    @classmethod
    def paper_ddpg(cls, **changes: Any) -> LearnerConfig:
        """Sec. 5.2's DDPG: 3 x 500 ReLU, Adam 1e-4 (TurtleBot3 DDPG code), exploration noise 0.1
        (OU unless `noise_kind` says otherwise)."""
        return cls(**{"algo": "ddpg", "net_arch": (500, 500, 500), "lr": 1e-4, "noise": 0.1, **changes})

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["net_arch"] = list(self.net_arch)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> LearnerConfig:
        known = set(cls.__dataclass_fields__)
        # checkpoints from before noise_kind explored with Gaussian noise: resume them so
        d = {"noise_kind": "normal", **dict(d)}
        return cls(**{k: v for k, v in d.items() if k in known})


# -- the learner -----------------------------------------------------------------------------------


def policy_meta(env: EnvLike) -> dict[str, Any]:
    """What a policy file records about the env it was trained in (edge.policy.Policy reads it)."""
    core = _core(env)
    return {
        "n_aps": core.n_aps,
        "ap_ids": [a.id for a in core.scenario.aps],
        "lv_max_mps": core.lv_max_mps,
        "av_max_radps": core.av_max_radps,
        "strategy": core.strategy,
        "omega": core.omega,
        "kappa": core.kappa,
        "outage_db": core.outage_db,
        "ap_rule": None if core.ap_rule is None else core.ap_rule.to_json(),  # edge.policy.HandoverRule
        "state_assoc": core.state_assoc,  # the serving AP's one-hot ends the state (edge.state)
        "scenario": core.scenario.name,
        "dt_s": core.dt_s,
    }


def _better(a: dict[str, Any], b: dict[str, Any] | None) -> bool:
    """Selection order: success rate, then fewer collisions, then fewer mean steps."""
    if b is None:
        return True
    key = lambda s: (s["success_rate"], -s["collisions"], -s["avg_steps"])  # noqa: E731
    return key(a) > key(b)


@dataclass
class LearnState:
    """What a resumed run continues from besides the model."""

    evals: list[dict[str, Any]] = field(default_factory=list)
    best: dict[str, Any] | None = None  # the best evaluation's summary (+ "env_steps")
    best_actor: dict[str, torch.Tensor] | None = None
    # the critic when the best actor was kept: the policy file carries it, so that the live
    # retrainer fine-tunes with the critic that trained the actor (edge.retrain)
    best_critic: dict[str, torch.Tensor] | None = None
    wall_s: float = 0.0


class Learner:
    """One stable-baselines3 model on one DARWIN env (see the module docstring)."""

    def __init__(
        self,
        env: EnvLike | EnvFactory,
        cfg: LearnerConfig,
        *,
        _model: Any = None,
        warm_with_actor: bool = False,
    ):
        self.cfg = cfg
        self._factory: EnvFactory | None = (
            env if callable(env) and not isinstance(env, (DarwinEnv, DarwinParallelEnv)) else None
        )
        self.env: EnvLike = self._factory() if self._factory is not None else env  # type: ignore[assignment]
        core = _core(self.env)
        self.obs_dim, self.act_dim = int(core.obs_dim), int(core.act_dim)
        self.meta = policy_meta(self.env)
        self.vec_env = _vec_env(self.env, cfg)
        self.model = _model if _model is not None else _build_model(self.vec_env, cfg, warm_with_actor)
        if _model is not None:
            self.model.set_env(self.vec_env)
        self.state = LearnState()
        self.critic_source = "new"  # fine_tune: where its critic came from
        self._eval_env: EnvLike | None = None

    # -- counters ---------------------------------------------------------------------------------
    @property
    def env_steps(self) -> int:
        return int(self.model.num_timesteps)

    @property
    def updates(self) -> int:
        return int(getattr(self.model, "_n_updates", 0))

    # -- acting and evaluating --------------------------------------------------------------------
    def export_policy(self, meta: dict[str, Any] | None = None, *, best: bool = False) -> Policy:
        """The serving policy (edge.policy.Policy): the current actor, or with `best` the best one
        kept by evaluation (the current one if there was no evaluation yet)."""
        actor = actor_from_model(self.model, self.cfg.algo, self.obs_dim, self.act_dim, self.cfg.net_arch)
        if best and self.state.best_actor is not None:
            actor.load_state_dict(self.state.best_actor)
        m = {**self.meta, "wall_s": self.state.wall_s, **(meta or {})}
        return Policy(
            actor, int(m["n_aps"]), float(m["lv_max_mps"]), float(m["av_max_radps"]), str(m["strategy"]), m
        )

    def write_policy(
        self, path: str | Path, meta: dict[str, Any] | None = None, *, best: bool = True
    ) -> None:
        """Write the serving policy file (format darwin-ddpg/1, atomic) the edge and `darwin up` load."""
        pol = self.export_policy(meta, best=best)
        trained = {
            "env_steps": self.env_steps,
            "updates": self.updates,
            "trials": self._episodes(),
            "history": [],
        }
        critic: dict[str, torch.Tensor] | None = critic_state(self.model)
        if best and self.state.best is not None:
            trained["env_steps"] = int(self.state.best.get("env_steps", self.env_steps))
        if best and self.state.best_actor is not None:
            # the best actor's own critic; none from a checkpoint saved before critics were kept
            # (the current critic belongs to another actor)
            critic = self.state.best_critic
        save_policy(
            path,
            pol.actor,
            pol.meta,
            seed=self.cfg.seed,
            train_state=trained,
            extra={"learner": self.cfg.to_json(), "critic": critic},
        )

    def _episodes(self) -> int:
        return int(getattr(self.model, "_episode_num", 0))

    def evaluate(
        self,
        trials: int = 20,
        seed: int = 1000,
        *,
        env: EnvLike | None = None,
        max_steps: int | None = None,
        best: bool = False,
        targets: str = "random",
    ) -> dict[str, Any]:
        """`edge.training.evaluate` of the serving policy (deterministic) on `trials` trials from
        the scenario's starts to targets over the floor (seed `seed`; `darwin eval` uses 1000):
        `targets` "random" draws them as `darwin eval` does (`eval_targets`), "cover" spreads
        them evenly over it (`cover_targets`, what selection uses by default), "detour" and
        "mixed" (`edge.training.TARGET_SETS`) ask for detours around boxes. Runs on a separate env (built
        by the factory) so that training's trial goes on; `max_steps` caps each trial (default:
        the env's). Returns {"summary", "trials"}."""
        from edge.training import evaluate, target_trials

        ev = env or self._evaluation_env()
        core = _core(ev)
        old = core.max_steps
        if max_steps is not None:
            core.max_steps = int(max_steps)
        try:
            opts = target_trials(targets, core, trials, seed)
            return evaluate(self.export_policy(best=best), ev, trials, seed=seed, options_list=opts)
        finally:
            core.max_steps = old
            if ev is self.env:  # the training env was reset by the evaluation: start a new trial
                self.model._last_obs = self.vec_env.reset()
                self.model._last_episode_starts = np.ones((self.vec_env.num_envs,), dtype=bool)

    def _evaluation_env(self) -> EnvLike:
        if self._eval_env is None:
            self._eval_env = self._factory() if self._factory is not None else self.env
        return self._eval_env

    # -- learning ---------------------------------------------------------------------------------
    def learn(
        self,
        steps: int,
        *,
        eval_every: int = 2_500,
        eval_trials: int = 40,
        eval_seed: int = 500,
        eval_max_steps: int | None = 400,
        select_targets: str = "cover",
        patience: int | None = None,
        checkpoint: str | Path | None = None,
        policy_out: str | Path | None = None,
        meta: dict[str, Any] | None = None,
        progress: bool = False,
        total: int | None = None,
        stop_event: threading.Event | None = None,
        on_eval: Callable[[dict[str, Any]], None] | None = None,
    ) -> list[dict[str, Any]]:
        """Run `steps` more env steps (all robots' steps count). Every `eval_every` steps (and at
        the end): evaluate, keep the best actor, save `checkpoint` and write `policy_out` (the best
        actor). With `patience`, stop once the best evaluation is 100% success with 0 collisions
        and `patience` later evaluations did not beat it. `total` is the progress bar's end (the
        whole run's steps when resuming). The evaluations score `eval_trials` trials of the target
        set `select_targets` (edge.training.TARGET_SETS: cover, or mixed with detours). Returns
        this call's evaluation rows."""
        from stable_baselines3.common.callbacks import BaseCallback

        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        me = self
        rows: list[dict[str, Any]] = []
        end = self.env_steps + int(steps)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=total or end, initial=self.env_steps, desc="train", unit="step", dynamic_ncols=True
            )
        t0 = time.perf_counter()
        wall0 = self.state.wall_s
        next_eval = [self.env_steps + eval_every if eval_every > 0 else math.inf]
        stale = [0]

        def do_eval() -> bool:
            me.state.wall_s = wall0 + time.perf_counter() - t0
            res = me.evaluate(eval_trials, eval_seed, max_steps=eval_max_steps, targets=select_targets)[
                "summary"
            ]
            row = {
                "env_steps": me.env_steps,
                "updates": me.updates,
                "episodes": me._episodes(),
                "wall_s": me.state.wall_s,
                **res,
                "train_return": _recent_return(me.model),
            }
            improved = _better(res, me.state.best)
            if improved:
                me.state.best = {**res, "env_steps": me.env_steps}
                me.state.best_actor = {
                    k: v.clone()
                    for k, v in actor_from_model(
                        me.model, me.cfg.algo, me.obs_dim, me.act_dim, me.cfg.net_arch
                    )
                    .state_dict()
                    .items()
                }
                me.state.best_critic = critic_state(me.model)
                stale[0] = 0
            else:
                stale[0] += 1
            row["best"] = improved
            me.state.evals.append(row)
            rows.append(row)
            if policy_out is not None:
                me.write_policy(policy_out, meta)
            if checkpoint is not None:
                me.save(checkpoint, meta)
            if on_eval is not None:
                on_eval(row)
            if bar is not None:
                bar.set_postfix(
                    ok=f"{res['success_rate']:.2f}",
                    best=f"{me.state.best['success_rate']:.2f}",
                    steps=f"{res['avg_steps']:.0f}",
                )
            b = me.state.best
            done = b["success_rate"] >= 1.0 and b["collisions"] == 0
            return not (patience is not None and done and stale[0] >= patience)

        class _Hook(BaseCallback):
            def _on_step(self) -> bool:
                n = me.env_steps
                if bar is not None:
                    bar.update(n - bar.n)
                if stop_event is not None and stop_event.is_set():
                    return False
                if n >= next_eval[0]:
                    next_eval[0] += eval_every
                    return do_eval()
                return True

        try:
            if steps > 0:
                self.model.learn(
                    end - self.env_steps, callback=_Hook(), reset_num_timesteps=False, progress_bar=False
                )
            stopped = stop_event is not None and stop_event.is_set()
            if not stopped and (not rows or rows[-1]["env_steps"] != self.env_steps) and eval_every > 0:
                do_eval()
        finally:
            self.state.wall_s = wall0 + time.perf_counter() - t0
            if bar is not None:
                bar.close()
        return rows

    # -- checkpoints ------------------------------------------------------------------------------
    def save(self, path: str | Path, meta: dict[str, Any] | None = None) -> None:
        """The resumable checkpoint, atomically: the model (networks, optimisers, counters), the
        replay buffer's filled part, the evaluations and the best actor."""
        buf = io.BytesIO()
        rb = self.model.replay_buffer
        self.model.save(buf, exclude=["replay_buffer"])
        n = rb.buffer_size if rb.full else rb.pos
        fields = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
        save_checkpoint(
            {
                "format": LEARNER_FORMAT,
                "config": self.cfg.to_json(),
                "model_zip": buf.getvalue(),
                "num_timesteps": self.env_steps,
                "buffer": {
                    k: torch.from_numpy(np.array(getattr(rb, k)[:n]))
                    for k in fields
                    if getattr(rb, k, None) is not None
                },
                "buffer_pos": int(rb.pos),
                "buffer_full": bool(rb.full),
                "state": {"evals": self.state.evals, "best": self.state.best, "wall_s": self.state.wall_s},
                "best_actor": self.state.best_actor,
                "best_critic": self.state.best_critic,
                "meta": {**self.meta, **(meta or {})},
            },
            path,
        )


def _recent_return(model: Any) -> float:
    buf = getattr(model, "ep_info_buffer", None) or []
    return float(np.mean([e["r"] for e in buf])) if buf else math.nan


def make_learner(env: EnvLike | EnvFactory, cfg: LearnerConfig | None = None) -> Learner:
    """A new learner (random weights) on `env`: a DarwinEnv, a DarwinParallelEnv (K robots share
    the actor) or a factory of either (preferred: evaluation then runs on a second instance)."""
    return Learner(env, cfg or LearnerConfig())


def load_learner(path: str | Path, env: EnvLike | EnvFactory, **changes: Any) -> Learner:
    """Resume from a `Learner.save` checkpoint on `env`; `changes` replace LearnerConfig fields
    that do not change the network (device, ...). A bad file is a CheckpointError naming it."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a corrupt file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(ck, dict) or ck.get("format") != LEARNER_FORMAT:
        raise CheckpointError(
            f"{path}: not a {LEARNER_FORMAT} checkpoint (a policy file is fine-tuned with fine_tune)"
        )
    try:
        cfg = LearnerConfig.from_json(ck["config"])
        bad = {"algo", "net_arch"} & {k for k, v in changes.items() if getattr(cfg, k) != v}
        if bad:
            raise ValueError(f"cannot change {sorted(bad)} of a saved learner")
        cfg = replace(cfg, **changes)
        _check_finite(ck.get("best_actor") or {}, path)
        _check_finite(ck.get("best_critic") or {}, path)
        lr = Learner(env, cfg)
        model = quiet(
            _algo_class(cfg.algo).load(
                io.BytesIO(ck["model_zip"]), env=lr.vec_env, device=resolve_device(cfg.device)
            )
        )
        for p in model.policy.parameters():
            if not torch.isfinite(p).all():
                raise CheckpointError(f"{path}: non-finite weights in the model")
        lr.model = model
        rb = model.replay_buffer
        for k, v in ck["buffer"].items():
            getattr(rb, k)[: v.shape[0]] = v.numpy()
        rb.pos, rb.full = int(ck["buffer_pos"]), bool(ck["buffer_full"])
        model.num_timesteps = int(ck["num_timesteps"])
    except CheckpointError:
        raise
    except Exception as exc:  # noqa: BLE001 - a file that does not fit is one line naming it
        raise CheckpointError(f"{path}: checkpoint does not fit ({type(exc).__name__}: {exc})") from None
    st = ck.get("state") or {}
    lr.state = LearnState(
        list(st.get("evals", [])),
        st.get("best"),
        ck.get("best_actor"),
        ck.get("best_critic"),
        float(st.get("wall_s", 0.0)),
    )
    return lr


def _check_finite(tensors: dict[str, torch.Tensor], path: str | Path) -> None:
    for k, v in tensors.items():
        if isinstance(v, torch.Tensor) and v.is_floating_point() and not torch.isfinite(v).all():
            raise CheckpointError(f"{path}: non-finite weights in {k}")


def fine_tune(
    policy: Policy | str | Path,
    env: EnvLike | EnvFactory,
    steps: int,
    cfg: LearnerConfig | None = None,
    **learn_kw: Any,
) -> Learner:
    """RL fine-tuning of a serving policy (the live retrainer): a learner whose actor (and target
    actor) start from `policy`'s weights, whose warm-up of `cfg.learning_starts` steps drives that
    actor (+ noise) instead of random actions, then `steps` env steps of `cfg.algo`. `learn_kw`
    go to `Learner.learn` (eval_every, stop_event, ...). The caller compares and swaps:
    `learner.export_policy(best=True)` is the candidate."""
    pol = policy if isinstance(policy, Policy) else Policy.load(policy)
    hidden = tuple(m.out_features for m in pol.actor.net if isinstance(m, torch.nn.Linear))[:-1]
    base = cfg or LearnerConfig(net_arch=hidden, learning_starts=500, noise=0.1, noise_kind="normal")
    if base.net_arch != hidden:
        base = replace(base, net_arch=hidden)
    lr = Learner(env, base, warm_with_actor=True)
    if lr.obs_dim != pol.obs_dim or lr.act_dim != int(pol.actor.net[-1].out_features):
        raise ValueError(f"policy expects {pol.obs_dim} state values; the env gives {lr.obs_dim}")
    load_actor_into_model(lr.model, base.algo, pol.actor)
    # the critic that trained the actor, when the file has one of this algorithm's shape: a new
    # critic fit on a few thousand twin transitions points the actor's gradient anywhere and the
    # candidates fall apart within a few hundred updates (benchmarks/bench_retrain.py)
    lr.critic_source = "new"
    if pol.critic is not None:
        why = load_critic_into_model(lr.model, pol.critic)
        lr.critic_source = "policy file" if not why else f"new ({why})"
    lr.meta = {**lr.meta, **{k: v for k, v in pol.meta.items() if k not in lr.meta}}
    lr.learn(steps, **learn_kw)
    return lr
