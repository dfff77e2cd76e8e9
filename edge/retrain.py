"""Background retraining in the twin (Sec. 4.2): RL fine-tuning of the serving policy on the
*detected* layout, then a guarded swap.

When Module 2 fires (or a safety stop asks for it), the edge hands the retrainer the twin instance's
boxes, the robot's odometry pose and target, and a budget in env steps. The retrainer works in a
background thread while the edge keeps serving with the weights it has; when a job ends, `poll()`
hands back a copy of the actor weights to serve, and the service loads them *between* ticks (the
swap is atomic with respect to inference). The edge never reads the true layout: the twin env is
built from the detected boxes only (`TwinInstance.as_boxes()`).

A job, in order:

1. **Where the robot will be.** Unless the edge holds the robot while it retrains, the robot keeps
   driving on the old weights: the serving actor is rolled out in the twin from the robot's pose
   for `predict_steps`, a pose every `predict_every`. The robot's pose and these are the job's
   *anchors*.
2. **RL in the twin** (`edge.learner.fine_tune`: TD3 by default, the actor and target actor start
   from the serving policy, the critic and target critic from the critic the policy file keeps
   beside it, the one that trained it; a file without one, or another algorithm's, gets a new
   critic and `critic_from_policy` = 0 in the swap event). A twin env on the detected layout whose trials
   start, with probability `local_share`, at an anchor (jittered by up to `jitter_m` and
   `jitter_yaw_rad`) and go to the robot's target, otherwise from a random start to a random
   target on the twin's floor (so that the rest of the floor is not forgotten); trials are capped
   at `train_max_steps`. The warm-up (`warmup_steps`) drives the serving actor plus Gaussian noise
   (`noise`), not random actions, so the critic first sees the policy's own states. Optionally
   (`planner_demos` > 0) the A* planner on the detected boxes warm-starts the replay buffer with
   pure-pursuit transitions from the anchors; the actor is still trained only by RL.
3. **Keep the best candidate.** Every `chunk_steps` env steps, once the actor has started to
   learn (after `critic_warmup_updates`; the actor handed back is always RL-trained), the current actor is scored by
   deterministic twin rollouts from the anchors to the target (`guard_score`); the best one is
   kept: first arriving from the robot's own pose, then by the swap rule (TD3's actor moves a lot between checkpoints: keeping the best one by
   evaluation matters, docs/module3.md). An attempt stops at the job's budget, or earlier once a
   candidate arrives from every anchor without a collision. When an attempt ends with no candidate
   that fixes the robot's route (one arriving from the robot's own pose, from more anchors than
   the serving actor, and from at least half of them), the job starts another: a fresh fine-tune
   from the serving policy with another seed, up to `attempts` in all (some seeds' actors drift
   off in the first actor updates and more steps do not bring them back; `try_again`). The budget
   is per attempt, so a job takes at most `attempts` x `budget_steps` env steps.
4. **The guarded swap.** The best candidate and the serving actor are compared on the same
   rollouts; the candidate is handed back only when it is not worse: no fewer arrivals, no more
   collisions, and on a tie no more distance left to the target. Otherwise the job hands back the
   serving weights (the swap is a no-op). `RetrainResult.guard` has both scores. The retrainer's
   copy of the serving policy keeps the critic that goes with the actor handed back (the job's,
   when its candidate won), so a later job fine-tunes from the critic that trained what is served.

The budget is in env steps, not seconds, so what a job does does not depend on the machine; its
wall time does (benchmarks/bench_retrain.py prints it). Nothing here imports zenoh; the service
publishes the events (retrain_start, retrain_end, swap). `edge.env`, `edge.learner` and
stable-baselines3 are imported lazily, in the worker (or `warm()`), so that the live edge starts
even where the training stack cannot be built (the job then fails with a clear error).

Here: the job, settings and result types and the `Retrainer` thread. The steps of a job (anchors,
job env, guard rollouts, swap rule) are in `edge.retrain_job`, the planner warm start in
`edge.retrain_plan`; their names stay importable from here.
"""

from __future__ import annotations

import copy
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from edge.records import SAFETY_BUDGET_STEPS, TRIGGER_BUDGET_STEPS  # noqa: F401 - the budgets, Sec. 4.2
from edge.retrain_job import (  # noqa: F401 - re-exported
    GUARD_LEFT_TOLERANCE_M,
    GUARD_STALL_PROGRESS_M,
    GUARD_STALL_STEPS,
    RETRY_SEED_STRIDE,
    _act_fn,
    _fingerprint,
    _free,
    _job_env_class,
    _JobEnv,
    _score_key,
    _StallWatch,
    _trip,
    guard_score,
    not_worse,
    perfect,
    predict_poses,
    slow_actor,
    try_again,
)
from edge.retrain_plan import MAX_PLAN_CELLS, LayoutPlanner, outage_risk, planner_warm_start  # noqa: F401
from twin.scenario import Box, Point2D, Pose2D, Scenario

log = logging.getLogger("darwin.edge.retrain")


@dataclass(frozen=True)
class RetrainJob:
    """What to train: the detected layout, where the robot is and where it goes, how long."""

    cause: str  # "trigger" or "safety_stop"
    tick: int  # the tick the job was asked for (trigger tick or safety-stop tick)
    layout: tuple[Box, ...]
    budget_steps: int = TRIGGER_BUDGET_STEPS  # env steps of RL in the twin, at most
    robot_id: str = ""
    start: Pose2D | None = None  # the robot's odometry pose when the job was asked for
    target: Point2D | None = None
    max_steps: int | None = None  # per training trial; None: settings.train_max_steps


@dataclass(frozen=True)
class RetrainSettings:
    """How a job trains and decides (module docstring)."""

    algo: str = "td3"  # edge.learner: ddpg | td3 | sac
    lr: float = 1e-3  # stable-baselines3 TD3's default (edge.learner.LearnerConfig)
    batch_size: int = 256
    warmup_steps: int = 200  # the serving actor (+ noise) drives before the first update
    # the first updates fit the new critic alone (the actor's learning rate is held at 0), then the
    # actor learns at `actor_lr_scale` x `lr` (1e-4, Sec. 5.2's DDPG rate). A critic fit on a few
    # thousand twin transitions points the actor's gradient anywhere: measured on S2 with D at the
    # demo's (1.0, 0.6) and a policy arriving from 5 of 5 anchors, 300 critic-only updates then
    # lr 1e-3 gave candidates with 0 of 5, lr 1e-4 1 of 5; 1,000 critic-only updates then lr 1e-4
    # gave 5 of 5 (benchmarks/bench_retrain.py). A policy that drives is adjusted, not relearnt.
    critic_warmup_updates: int = 1_000
    actor_lr_scale: float = 0.1
    noise: float = 0.1  # exploration sigma, action units
    # Gaussian, not darwin train's Ornstein-Uhlenbeck: the guard and time-to-swap were measured
    # with it (benchmarks/bench_retrain.py), and a fine-tune from a policy that drives needs small
    # independent perturbations, not the long turns that free a learner parked at a shelf.
    noise_kind: str = "normal"
    chunk_steps: int = 250  # a candidate is scored every this many env steps
    stop_when_perfect: bool = True  # end early once a candidate arrives from every anchor
    # fresh fine-tunes from the serving policy (another seed each), each of up to the job's budget,
    # while no candidate fixes the route: arriving from the robot's own pose, more arrivals than the
    # serving actor, from at least half of the anchors (edge.retrain_job.try_again)
    attempts: int = 3
    local_share: float = 0.75  # training trials from an anchor to the robot's target (else random)
    jitter_m: float = 0.25  # such a trial's start: an anchor moved by up to this, per axis...
    jitter_yaw_rad: float = 0.8  # ...and turned by up to this
    train_max_steps: int = 400  # training trial cap (edge.learner's default)
    predict_steps: int = 60  # the serving actor's rollout from the robot's pose (6 s of sim time)
    predict_every: int = 15  # an anchor every this many of its steps
    # the robot's own pose is scored from itself and this many jittered copies (a few cm, 0.1 rad:
    # edge.retrain_job.jittered_poses); try_again and perfect ask that they all arrive
    own_copies: int = 4
    guard: bool = True  # swap only a candidate that is not worse than the serving actor
    rollout_max_steps: int = 400  # prediction and scoring rollouts (40 s)
    planner_demos: int = 0  # planner warm-start: pure-pursuit demonstrations per anchor, in the buffer
    # the warm-start planner keeps this much more than edge.training.PLAN_CLEARANCE_M from detected
    # boxes and avoids floor where the robot's likely AP reads below lambda + rf_margin_db
    planner_inflate_m: float = 0.10
    rf_margin_db: float = 0.5
    rf_reach_m: float = 0.15
    rf_risk_cost: float = 10.0

    def __post_init__(self) -> None:
        if self.chunk_steps < 1 or self.warmup_steps < 0 or self.train_max_steps < 1 or self.attempts < 1:
            raise ValueError("chunk_steps, train_max_steps and attempts must be >= 1, warmup_steps >= 0")
        if self.own_copies < 0:
            raise ValueError(f"own_copies must be >= 0, got {self.own_copies}")
        if not 0.0 <= self.local_share <= 1.0:
            raise ValueError(f"local_share {self.local_share} outside [0, 1]")


@dataclass
class RetrainResult:
    job: RetrainJob
    ok: bool
    actor_state: dict[str, torch.Tensor] | None  # weights to serve (a private copy), when ok
    trials_done: int = 0  # training trials (episodes) in the twin
    env_steps: int = 0  # env steps of RL in the twin (warm-up included)
    updates: int = 0  # gradient updates made by this job
    wall_s: float = 0.0  # the whole job: env build on the detected layout + training + guard
    setup_s: float = 0.0  # of which building the envs (world, RF map with the detected boxes)
    error: str = ""
    rows: list[dict[str, Any]] = field(default_factory=list)  # one per scored candidate
    # "new" (the retrained actor is handed back) or "current" (the guard kept the serving one)
    winner: str = "new"
    # numbers for the swap event (EdgeEvent.values): guard scores, budget, phase times
    guard: dict[str, float] = field(default_factory=dict)


class RetrainError(RuntimeError):
    """Retraining cannot be set up (no trainable checkpoint, layout unusable)."""


class Retrainer:
    """One retraining job at a time in a background thread; at most one more job waits.

    A job asked for while one runs replaces any waiting job (the newest twin instance is the one
    worth training on). `poll()` returns finished results; `close()` stops and joins the worker.
    The retrainer assumes the service serves every result it hands back (it tracks them as the
    serving actor the next job starts from and the guard compares against).
    """

    def __init__(
        self,
        scenario: Scenario,
        checkpoint: str | Path,
        *,
        seed: int = 0,
        strategy: str | None = None,
        env_overrides: dict[str, Any] | None = None,
        settings: RetrainSettings | None = None,
    ):
        self.scenario = scenario
        self.checkpoint = Path(checkpoint)
        self.seed = int(seed)
        self.strategy = strategy
        self.env_overrides = dict(env_overrides or {})
        self.settings = settings or RetrainSettings()
        self._serving: Any = None  # edge.policy.Policy: what the edge serves now (a private copy)
        self._load_lock = threading.Lock()
        self.last_setup_s = 0.0  # building the envs of the last job (twin layout, RF map)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._running: RetrainJob | None = None
        self._waiting: RetrainJob | None = None
        self._done: list[RetrainResult] = []
        self.jobs_started = 0
        self.jobs_finished = 0

    # -- control ----------------------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        with self._lock:
            return self._running is not None or self._waiting is not None

    @property
    def running(self) -> RetrainJob | None:
        with self._lock:
            return self._running

    def submit(self, job: RetrainJob) -> str:
        """Start `job` now ("started"), or queue it behind the running one ("queued"/"replaced")."""
        if job.budget_steps < 1:
            raise ValueError(f"a retrain job needs a budget of at least one env step, got {job.budget_steps}")
        with self._lock:
            if self._stop.is_set():
                return "closed"
            if self._running is not None:
                status = "replaced" if self._waiting is not None else "queued"
                self._waiting = job
                return status
            self._running = job
            self.jobs_started += 1
        self._thread = threading.Thread(target=self._work, name="darwin-retrain", daemon=True)
        self._thread.start()
        return "started"

    def poll(self) -> list[RetrainResult]:
        """Finished jobs since the last poll (the caller swaps weights in between ticks)."""
        with self._lock:
            out, self._done = self._done, []
            return out

    def close(self, timeout_s: float = 10.0) -> None:
        self._stop.set()
        t = self._thread
        if t is not None and t.is_alive():
            t.join(timeout_s)

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until no job runs or waits (tests, benchmarks); True if idle."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self.busy:
                return True
            time.sleep(0.01)
        return not self.busy

    def warm(self, *, block: bool = False) -> None:
        """Load the serving policy and import the training stack (torch, stable-baselines3) before
        the first job, so that the first retrain after a trigger does not also pay for them."""

        def work() -> None:
            self._serving_policy()
            import stable_baselines3  # noqa: F401

            import edge.learner  # noqa: F401

        if block:
            work()
            return

        def quiet() -> None:
            try:
                work()
            except Exception as exc:  # noqa: BLE001 - the first job reports the same error
                log.warning("retrainer warm-up failed: %s", exc)

        threading.Thread(target=quiet, name="darwin-retrain-warm", daemon=True).start()

    def serving_state(self) -> dict[str, torch.Tensor] | None:
        """The actor weights the retrainer believes the edge serves (tests); None before loading."""
        if self._serving is None:
            return None
        return copy.deepcopy(self._serving.actor.state_dict())

    def _serving_policy(self) -> Any:
        from edge.policy import Policy

        with self._load_lock:
            if self._serving is None:
                self._serving = Policy.load(self.checkpoint)
            return self._serving

    # -- the worker -------------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._lock:
                job = self._running
            if job is None:
                return
            result = self._run(job)
            with self._lock:
                self._done.append(result)
                self.jobs_finished += 1
                if self._waiting is not None and not self._stop.is_set():
                    self._running, self._waiting = self._waiting, None
                    self.jobs_started += 1
                else:
                    self._running = None
                    self._waiting = None
                    return

    def _run(self, job: RetrainJob) -> RetrainResult:
        t0 = time.perf_counter()
        try:
            serving = self._serving_policy()
            load_s = time.perf_counter() - t0
            handed, handed_critic, out = self._train(job, serving)
            out.guard["load_s"] = load_s
        except Exception as exc:  # noqa: BLE001 - a failed retrain must never take the edge down
            log.warning("retrain (%s at tick %d) failed: %s", job.cause, job.tick, exc)
            return RetrainResult(
                job, False, None, wall_s=time.perf_counter() - t0, error=f"{type(exc).__name__}: {exc}"
            )
        state = {k: v.detach().clone() for k, v in handed.state_dict().items()}
        self._serving = copy.deepcopy(self._serving)
        self._serving.actor.load_state_dict(state)
        # the critic that trained the actor served now: the next job fine-tunes from it
        self._serving.critic = handed_critic
        out.actor_state = state
        out.wall_s = time.perf_counter() - t0
        out.setup_s = self.last_setup_s
        return out

    def _train(
        self, job: RetrainJob, serving: Any
    ) -> tuple[torch.nn.Module, dict[str, torch.Tensor] | None, RetrainResult]:
        """One job from `serving` (module docstring). Returns the actor to hand back, the critic
        that goes with it (the job's when its candidate wins, else the serving one's) and the
        result (without weights and times)."""
        from edge.env import DarwinEnv, EnvConfig
        from edge.learner import LearnerConfig, fine_tune
        from edge.learner_sb3 import critic_state

        st = self.settings
        t_setup = time.perf_counter()
        sc = self.scenario
        rid = job.robot_id if job.robot_id in {r.id for r in sc.robots} else sc.robots[0].id
        # the state the served actor reads (with or without the serving AP), whatever the strategy
        kw = {"strategy": self.strategy or serving.strategy, "state_assoc": serving.state_assoc}
        cfg = EnvConfig(**{**kw, **self.env_overrides})
        short = DarwinEnv(sc, tuple(job.layout), replace(cfg, max_steps=st.rollout_max_steps), robot_id=rid)
        self.last_setup_s = time.perf_counter() - t_setup
        spec = next(r for r in sc.robots if r.id == rid)
        target = job.target if job.target is not None else spec.target
        start = job.start if job.start is not None and _free(short, job.start) else None
        values: dict[str, float] = {"setup_s": self.last_setup_s, "budget_steps": float(job.budget_steps)}
        serving_act = _act_fn(serving.actor)
        anchors = [start] if start is not None else []
        if start is not None and st.predict_steps > 0:
            t = time.perf_counter()
            anchors += predict_poses(short.core, serving_act, rid, start, target, st, job.tick)
            values["predict_s"] = time.perf_counter() - t
        values["anchors"] = float(len(anchors))

        def score(act: Callable[[np.ndarray], np.ndarray]) -> dict[str, float]:
            if not anchors:
                return {}
            return guard_score(short.core, act, rid, anchors, target, job.tick, own_copies=st.own_copies)

        t = time.perf_counter()
        current = score(serving_act)
        values["score_s"] = score0_s = time.perf_counter() - t
        best_actor: torch.nn.Module | None = None
        best_critic: dict[str, torch.Tensor] | None = None
        best: dict[str, float] = {}
        rows: list[dict[str, Any]] = []
        env_steps = updates = trials = attempts = 0
        values["learner_s"] = 0.0
        t_train = time.perf_counter()
        for attempt in range(st.attempts):
            if self._stop.is_set() or (attempt and not try_again(best, current)):
                break
            attempts += 1
            # attempt 0 draws what a job drew before retries existed; a retry another trajectory
            rng = np.random.default_rng([self.seed, max(job.tick, 0), *([attempt] if attempt else [])])

            def factory(rng: np.random.Generator = rng) -> Any:
                t = time.perf_counter()
                env = _JobEnv(sc, tuple(job.layout), cfg, rid, anchors, target, st, rng)
                self.last_setup_s += time.perf_counter() - t
                return env

            lcfg = LearnerConfig(
                algo=st.algo,
                lr=st.lr,
                batch_size=st.batch_size,
                buffer_size=max(job.budget_steps + 1_000, 2_000),
                learning_starts=st.warmup_steps,
                train_max_steps=job.max_steps or st.train_max_steps,
                noise=st.noise,
                noise_kind=st.noise_kind,
                device="cpu",
                seed=(self.seed + max(job.tick, 0) + RETRY_SEED_STRIDE * attempt) % 2**32,
            )
            t = time.perf_counter()
            learner = fine_tune(serving, factory, 0, lcfg, eval_every=0)
            slow_actor(learner.model, st.critic_warmup_updates, st.actor_lr_scale)
            values["critic_from_policy"] = float(learner.critic_source == "policy file")
            if st.planner_demos > 0 and anchors:
                values.update(
                    planner_warm_start(short.core, learner, rid, anchors, target, st, rng, job.tick)
                )
            values["learner_s"] += time.perf_counter() - t
            try:
                while learner.env_steps < job.budget_steps and not self._stop.is_set():
                    learner.learn(
                        min(st.chunk_steps, job.budget_steps - learner.env_steps),
                        eval_every=0,
                        stop_event=self._stop,
                    )
                    if learner.updates <= st.critic_warmup_updates:
                        continue  # the actor has not moved yet: nothing RL-trained to score
                    cand = learner.export_policy().actor
                    t = time.perf_counter()
                    s = score(_act_fn(cand))
                    values["score_s"] += time.perf_counter() - t
                    rows.append(
                        {"attempt": attempt, "env_steps": learner.env_steps, "updates": learner.updates, **s}
                    )
                    if best_actor is None or (s and _score_key(s) > _score_key(best)):
                        best_actor, best, best_critic = cand, s, critic_state(learner.model)
                    if st.stop_when_perfect and perfect(s):
                        break
            finally:
                env_steps += learner.env_steps
                updates += learner.updates
                trials += int(getattr(learner.model, "_episode_num", 0))
                learner.vec_env.close()
        # RL alone: neither the candidates' scoring nor the attempts' learner setup
        values["train_s"] = (
            time.perf_counter() - t_train - (values["score_s"] - score0_s) - values["learner_s"]
        )
        values["setup_s"] = self.last_setup_s  # both twin envs
        values["env_steps"] = float(env_steps)
        values["updates"] = float(updates)
        values["attempts"] = float(attempts)
        winner = "new"
        handed: torch.nn.Module = best_actor if best_actor is not None else serving.actor
        handed_critic = best_critic
        if best_actor is None:
            winner, handed_critic = "current", serving.critic  # stopped before any training
        elif st.guard and anchors:
            values.update({f"new_{k}": v for k, v in best.items()})
            values.update({f"current_{k}": v for k, v in current.items()})
            if not not_worse(best, current):
                winner, handed, handed_critic = "current", serving.actor, serving.critic
        values["new_won"] = float(winner == "new")
        values["serving_fp"] = _fingerprint(serving.actor)  # which weights were compared (logs, tests)
        values["handed_fp"] = _fingerprint(handed)
        log.info(
            "retrain (%s at tick %d, robot %s at %s): %s actor kept; %s",
            job.cause,
            job.tick,
            rid,
            "none" if start is None else f"({start.x_m:.2f}, {start.y_m:.2f}, {start.yaw_rad:.2f})",
            winner,
            ", ".join(f"{k}={v:.3g}" for k, v in values.items()),
        )
        res = RetrainResult(
            job,
            True,
            None,
            trials_done=trials,
            env_steps=env_steps,
            updates=updates,
            rows=rows,
            winner=winner,
            guard=values,
        )
        return handed, handed_critic, res
