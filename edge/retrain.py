"""Background retraining in the twin (Sec. 4.2): train the live policy on the *detected* layout.

When Module 2 fires (or a safety stop asks for it), the edge hands the retrainer the twin instance's
boxes, the robot's current pose and target, and the number of trials (one after a trigger, a few
after a safety stop). The retrainer works in a background thread on its own DDPG agent (actor +
critic), inside an `edge.env.DarwinEnv` built from those boxes, while the edge keeps serving
commands with the weights it has. When a job ends, `poll()` hands back a copy of the actor weights
to serve; the service loads them into its inference policy *between* ticks, so a tick never sees
half-new weights (the swap is atomic with respect to inference).

A job, in order (decided by measurement, S2 with shelf D moved across r0's route to (1.0, 0.0);
numbers in docs/edge.md, "Retraining and the swap"):

1. **Where the robot will be.** The current actor is rolled out in the twin from the robot's pose
   for `predict_steps`: the robot keeps driving on the old weights while the job runs, so the new
   actor must work from there (with the shipped policy it parks in front of the moved shelf).
2. **Demonstrations on the detected layout** (DDPG from demonstrations, Vecerik et al. 2017): the
   A* planner of `edge.training` on the detected boxes drives pure pursuit from the robot's pose,
   from the predicted poses and from jittered starts around them to the robot's target, each once
   as planned and once with Gaussian noise on the executed (lv, av) while the label stays the
   planner's (DART, Laskey et al. 2017: the clone sees how to recover). The planner keeps 0.10 m
   more than `PLAN_CLEARANCE_M` from the detected boxes (with 0.26 m, pure pursuit cut D's corner
   and the 25 cm safety stop held it there for good) and avoids, at 10x cost per metre, floor where
   the AP the robot is likely associated with (the best AP within 0.15 m) reads below lambda + 0.5
   dB: a robot entering such a cell on that AP is in outage, no command can move it to the other AP
   (docs/architecture.md, known limits), and it stays there. Every transition goes to the replay
   buffer; the arrived demonstrations *replace* the checkpoint's demonstrations as the BC anchor:
   those were driven on the old layout and point straight through where the shelf now is (BC on a
   30 % share of them alongside the new ones: 0.3-0.6 arrivals instead of 0.8-1.0).
3. **Behaviour cloning** of the current actor onto those demonstrations (`bc_steps` Adam steps),
   on (lv, av) only unless the AP strategy is `learned`: with "best"/"closest" the AP outputs are
   never used and the planner's AP labels flip at SNR ties (fitting them too: 0.53 arrivals, on
   (lv, av) only: 0.78, both over 3 seeds x 12 starts).
4. **The DDPG trial(s)** of Sec. 4.2 (`edge.training.train_trials`), the first from the robot's
   pose. A checkpoint exported for inference has no replay buffer, and DDPG's default warm-up
   (`learning_starts` = 2,000 random steps) would make a one-trial retrain a random walk that never
   updates: the agent learns from the first batch and keeps its buffer across jobs. Its first
   `CRITIC_WARMUP_UPDATES` updates fit the critic alone (an actor-only checkpoint gets a fresh
   critic): a critic that has not seen this floor's transitions points the actor's gradient
   anywhere. Measured with the shipped behaviour-cloned policy, one trial of actor updates took it
   from 3/3 arrivals to 0/3 whatever the actor learning rate (1e-4, 1e-5) or BC weight (1, 5).
5. **The guarded swap.** The new and the current actor each drive the twin from the robot's pose
   and the predicted poses (deterministic, at most `rollout_max_steps`); the new one is handed
   back only when it is not worse: no fewer arrivals, no more collisions, and (on a tie) no more
   distance left to the target. Otherwise the job hands back the current weights (the swap is a
   no-op) and the agent's actor returns to them. `RetrainResult.guard` has both scores.

Nothing here imports zenoh; the service publishes the events (retrain_start, retrain_end, swap).
`edge.env` (and through it `twin.world`) is imported lazily, inside the worker, so that the live
edge starts even where the training stack cannot be built (the job then fails with a clear error).
"""

from __future__ import annotations

import copy
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from twin.scenario import Box, Point2D, Pose2D, Scenario

log = logging.getLogger("darwin.edge.retrain")

TRIGGER_TRIALS = 1  # Sec. 4.2: "the policy is updated for one trial" after a trigger
SAFETY_STOP_TRIALS = 3  # Sec. 4.2: a safety stop trains "for a few trials" in the twin
CRITIC_WARMUP_UPDATES = 200  # critic-only updates before a retrainer first moves the actor


@dataclass(frozen=True)
class RetrainJob:
    """What to train: the detected layout, where the robot is and where it goes, how long."""

    cause: str  # "trigger" or "safety_stop"
    tick: int  # the tick the job was asked for (trigger tick or safety-stop tick)
    layout: tuple[Box, ...]
    trials: int = TRIGGER_TRIALS
    robot_id: str = ""
    start: Pose2D | None = None  # first trial starts here (the robot's odometry pose), if free
    target: Point2D | None = None
    max_steps: int | None = None  # per trial; None: the scenario's (Sec. 5.2: 2,000)


@dataclass(frozen=True)
class RetrainSettings:
    """How a job prepares, trains and decides (module docstring; measured values in docs/edge.md)."""

    demos: bool = True  # planner demonstrations on the detected layout + behaviour cloning
    predict_steps: int = 60  # the current actor's rollout from the robot's pose (6 s of sim time)
    predict_every: int = 15  # a predicted pose every this many of its steps
    demo_jitter: int = 12  # extra demonstration starts, spread over the robot's and predicted poses
    jitter_m: float = 0.2  # their offset from those poses, at most, per axis
    jitter_yaw_rad: float = 0.8
    dart_noise: float = 0.3  # sigma on the executed (lv, av) of each demonstration's noisy copy
    bc_steps: int = 400
    bc_lr: float = 1e-3  # as edge.training.demonstrate
    planner_inflate_m: float = 0.10  # on top of edge.training.PLAN_CLEARANCE_M around detected boxes
    rf_margin_db: float = 0.5  # floor where the likely AP reads below lambda + this is avoided...
    rf_reach_m: float = 0.15  # ...the likely AP being the best one within this distance
    rf_risk_cost: float = 10.0  # extra cost per metre of such floor (A*: 1 per metre elsewhere)
    guard: bool = True  # swap only a new actor that is not worse than the current one
    rollout_max_steps: int = 400  # demonstrations, prediction and guard rollouts (40 s)


@dataclass
class RetrainResult:
    job: RetrainJob
    ok: bool
    actor_state: dict[str, torch.Tensor] | None  # weights to serve (a private copy), when ok
    trials_done: int = 0
    env_steps: int = 0  # the agent's total (it carries over between jobs)
    updates: int = 0  # gradient updates made by this job
    wall_s: float = 0.0  # the whole job: env build on the detected layout + training + guard
    setup_s: float = 0.0  # of which building the env (world, RF map with the detected boxes)
    error: str = ""
    rows: list[dict[str, Any]] = field(default_factory=list)
    # "new" (the retrained actor is handed back) or "current" (the guard kept the serving one)
    winner: str = "new"
    # numbers for the swap event (EdgeEvent.values): demonstrations, guard scores, phase times
    guard: dict[str, float] = field(default_factory=dict)


class RetrainError(RuntimeError):
    """Retraining cannot be set up (no trainable checkpoint, layout unusable)."""


def _fine_tune_agent(checkpoint: Path, seed: int, buffer_size: int = 100_000) -> tuple[Any, bool]:
    """A DdpgAgent from a checkpoint (`DdpgAgent.load`: weights, optimisers, demonstrations for
    the BC anchor), set up to learn at once; returns (agent, had_critic)."""
    from edge.ddpg import DdpgAgent, DdpgConfig, load_checkpoint

    ck = load_checkpoint(checkpoint)
    base = DdpgConfig.from_json(ck["config"])
    agent = DdpgAgent.load(
        checkpoint,
        seed=seed,
        learning_starts=base.batch_size,
        buffer_size=min(base.buffer_size, buffer_size),
    )
    # warm-up already behind us: the actor acts (with exploration noise) from the first step
    agent.state.env_steps = max(agent.state.env_steps, base.batch_size)
    return agent, "critic" in ck


class Retrainer:
    """One retraining job at a time in a background thread; at most one more job waits.

    A job asked for while one runs replaces any waiting job (the newest twin instance is the one
    worth training on). `poll()` returns finished results; `close()` stops and joins the worker.
    The retrainer assumes the service serves every result it hands back (it tracks them as the
    current actor the guard compares against).
    """

    def __init__(
        self,
        scenario: Scenario,
        checkpoint: str | Path,
        *,
        seed: int = 0,
        strategy: str | None = None,
        env_overrides: dict[str, Any] | None = None,
        critic_warmup_updates: int = CRITIC_WARMUP_UPDATES,
        settings: RetrainSettings | None = None,
    ):
        self.scenario = scenario
        self.checkpoint = Path(checkpoint)
        self.seed = int(seed)
        self.strategy = strategy
        self.env_overrides = dict(env_overrides or {})
        self.settings = settings or RetrainSettings()
        self._agent: Any = None
        self._agent_lock = threading.Lock()
        self._had_critic = True
        self._serving: dict[str, torch.Tensor] | None = None  # the actor the edge serves now
        self.critic_warmup_updates = int(critic_warmup_updates)
        self.critic_only_updates = 0  # updates counted against the critic warm-up
        self.last_setup_s = 0.0  # building the env of the last job (twin layout, RF map)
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
        if job.trials < 1:
            raise ValueError(f"a retrain job needs at least one trial, got {job.trials}")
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

    def started_jobs(self) -> RetrainJob | None:
        """The job running now (a queued job starts as soon as the previous one ends)."""
        return self.running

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
            agent = self._ensure_agent()  # waits for `warm()` if it is still loading
            agent_s = time.perf_counter() - t0
            before = int(agent.state.updates)
            rows, winner, guard = self._train(job, agent)
            guard["agent_s"] = agent_s
        except Exception as exc:  # noqa: BLE001 - a failed retrain must never take the edge down
            log.warning("retrain (%s at tick %d) failed: %s", job.cause, job.tick, exc)
            return RetrainResult(
                job, False, None, wall_s=time.perf_counter() - t0, error=f"{type(exc).__name__}: {exc}"
            )
        state = {k: v.detach().clone() for k, v in agent.actor.state_dict().items()}
        self._serving = {k: v.clone() for k, v in state.items()}
        return RetrainResult(
            job,
            True,
            state,
            trials_done=len({r["trial"] for r in rows}),
            env_steps=int(agent.state.env_steps),
            updates=int(agent.state.updates) - before,
            wall_s=time.perf_counter() - t0,
            setup_s=self.last_setup_s,
            rows=rows,
            winner=winner,
            guard=guard,
        )

    def _train(self, job: RetrainJob, agent: Any) -> tuple[list[dict[str, Any]], str, dict[str, float]]:
        """One job on `agent`: predict, demonstrate, clone, train, guard (module docstring).
        Returns the trial rows, the winner ("new" / "current") and the numbers for the event."""
        from edge.env import DarwinEnv, EnvConfig
        from edge.training import train_trials

        st = self.settings
        t_setup = time.perf_counter()
        sc = self.scenario
        rid = job.robot_id if job.robot_id in {r.id for r in sc.robots} else sc.robots[0].id
        cfg = EnvConfig(strategy=self.strategy, max_steps=job.max_steps, **self.env_overrides)
        env = DarwinEnv(sc, tuple(job.layout), cfg, robot_id=rid)
        # demonstrations, prediction and guard: on the same twin, in shorter rollouts
        short = DarwinEnv(sc, tuple(job.layout), replace(cfg, max_steps=st.rollout_max_steps), robot_id=rid)
        self.last_setup_s = time.perf_counter() - t_setup
        spec = next(r for r in sc.robots if r.id == rid)
        target = job.target if job.target is not None else spec.target
        start = job.start if job.start is not None and _free(env, job.start) else None
        values: dict[str, float] = {"setup_s": self.last_setup_s}
        rng = np.random.default_rng([self.seed, max(job.tick, 0)])
        serving = copy.deepcopy(agent.actor)  # the actor the edge serves while this job runs
        if self._serving is not None:
            serving.load_state_dict(self._serving)
        serving.eval()
        guard_starts = [start] if start is not None else []
        if start is not None:
            t = time.perf_counter()
            guard_starts += predict_poses(short.core, _act_fn(serving), rid, start, target, st, job.tick)
            values["predict_s"] = time.perf_counter() - t
        if st.demos and guard_starts and not self._stop.is_set():
            t = time.perf_counter()
            demo = demonstrate_on_layout(short.core, agent, rid, guard_starts, target, st, rng, job.tick)
            values.update(demo)
            values["demo_s"] = time.perf_counter() - t
            if demo["demo_pairs"] > 0 and st.bc_steps > 0:
                t = time.perf_counter()
                values["bc_loss"] = clone_demonstrations(
                    agent, st, fit_ap=short.core.strategy == "learned", seed=self.seed + job.tick
                )
                values["bc_s"] = time.perf_counter() - t

        def options_fn(k: int, _rng: Any) -> dict[str, Any] | None:
            if k == 0 and start is not None:
                return {"starts": {rid: start}, "targets": {rid: target}}
            return None

        t = time.perf_counter()
        rows = train_trials(
            agent,
            env,
            job.trials,
            seed=self.seed + job.tick,
            stop_event=self._stop,
            options_fn=options_fn,
        )
        values["trial_s"] = time.perf_counter() - t
        winner = "new"
        if st.guard and guard_starts and not self._stop.is_set():
            t = time.perf_counter()
            new = guard_score(short.core, _act_fn(agent.actor), rid, guard_starts, target, job.tick)
            cur = guard_score(short.core, _act_fn(serving), rid, guard_starts, target, job.tick)
            values.update({f"new_{k}": v for k, v in new.items()})
            values.update({f"current_{k}": v for k, v in cur.items()})
            values["guard_s"] = time.perf_counter() - t
            if not not_worse(new, cur):
                winner = "current"
                # the agent goes on from the serving actor; the critic and buffer keep what they learnt
                agent.actor.load_state_dict(serving.state_dict())
                agent.actor_target.load_state_dict(serving.state_dict())
        values["new_won"] = float(winner == "new")
        values["serving_fp"] = _fingerprint(serving)  # which weights were compared (logs, tests)
        values["handed_fp"] = _fingerprint(agent.actor)
        log.info(
            "retrain (%s at tick %d, robot %s at %s): %s actor kept; %s",
            job.cause,
            job.tick,
            rid,
            "none" if start is None else f"({start.x_m:.2f}, {start.y_m:.2f}, {start.yaw_rad:.2f})",
            winner,
            ", ".join(f"{k}={v:.3g}" for k, v in values.items()),
        )
        return rows, winner, values

    def _ensure_agent(self) -> Any:
        with self._agent_lock:
            if self._agent is None:
                agent, self._had_critic = _fine_tune_agent(self.checkpoint, self.seed)
                n = self.critic_warmup_updates
                log.info(
                    "%s: %s; the first %d retraining updates fit the critic alone",
                    self.checkpoint,
                    "critic loaded" if self._had_critic else "no critic (actor-only export), a fresh one",
                    n,
                )
                if n > 0:
                    # A critic that has not seen this floor's transitions (a fresh one, or one fit
                    # only on demonstrations) points the actor's gradient anywhere: measured on S2,
                    # one trial of actor updates took the shipped policy from 3/3 to 0/3 arrivals.
                    plain_update = agent.update

                    def update(actor: bool = True) -> dict[str, float]:
                        self.critic_only_updates += 1
                        return plain_update(actor=actor and self.critic_only_updates > n)

                    agent.update = update
                self._agent = agent
                if self._serving is None:
                    self._serving = {k: v.detach().clone() for k, v in agent.actor.state_dict().items()}
            return self._agent

    def warm(self, *, block: bool = False) -> None:
        """Load the agent (checkpoint, optimisers, buffer) before the first job, so that the first
        retrain after a trigger does not also pay for it. In a background thread unless `block`."""
        if block:
            self._ensure_agent()
            return

        def work() -> None:
            try:
                self._ensure_agent()
            except Exception as exc:  # noqa: BLE001 - the first job reports the same error
                log.warning("retrainer warm-up failed: %s", exc)

        threading.Thread(target=work, name="darwin-retrain-warm", daemon=True).start()

    def copy_actor_state(self) -> dict[str, torch.Tensor] | None:
        """The retrainer's current actor weights (tests); None before the first job."""
        if self._agent is None:
            return None
        return copy.deepcopy(self._agent.actor.state_dict())


def _free(env: Any, start: Pose2D, clearance_m: float = 0.15) -> bool:
    """A live pose is a usable trial start if it lies on the map and clear of every detected box."""
    core = getattr(env, "core", env)
    sc = core.scenario
    if not sc.map.contains(start.x_m, start.y_m, clearance_m):
        return False
    for b in core.layout:
        dx = max(b.x_min_m - start.x_m, 0.0, start.x_m - b.x_max_m)
        dy = max(b.y_min_m - start.y_m, 0.0, start.y_m - b.y_max_m)
        if math.hypot(dx, dy) < clearance_m:
            return False
    return True


def _fingerprint(actor: torch.nn.Module) -> float:
    """A number that tells two actors' weights apart (the sum of |w| of the first layer)."""
    with torch.no_grad():
        return float(next(actor.parameters()).abs().sum())


def _act_fn(actor: torch.nn.Module) -> Callable[[np.ndarray], np.ndarray]:
    """Deterministic actor output for a (N, obs_dim) batch, as `edge.policy.Policy.raw`."""

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return actor(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()

    return act


# ---------------------------------------------------------------------------------------------
# The steps of a job, as plain functions of a twin env core (tests and benchmarks call them too)


def predict_poses(
    core: Any,
    act: Callable[[np.ndarray], np.ndarray],
    rid: str,
    start: Pose2D,
    target: Point2D,
    settings: RetrainSettings,
    seed: int,
) -> list[Pose2D]:
    """Where `act` takes the robot from `start` in the twin: a pose every `predict_every` steps
    for `predict_steps` (the robot drives on the serving weights while a job runs)."""
    from edge.training import run_trial

    poses: list[Pose2D] = []
    stop = threading.Event()  # ends the rollout after predict_steps

    def on_step(info: dict[str, Any]) -> None:
        i = info[rid]
        if i["steps"] % settings.predict_every == 0 and not (i["arrived"] or i["collided"]):
            p = i["odom_pose"]
            poses.append(Pose2D(p["x_m"], p["y_m"], p["yaw_rad"]))
        if i["steps"] >= settings.predict_steps:
            stop.set()

    run_trial(core, act, seed=seed, options=_trip(rid, start, target), stop_event=stop, on_step=on_step)
    return [p for p in poses if _free(core, p)]


def _trip(rid: str, start: Pose2D, target: Point2D) -> dict[str, Any]:
    return {"starts": {rid: start}, "targets": {rid: target}}


MAX_PLAN_CELLS = 20_000  # the demonstration planner's grid, at most (S2 at 5 cm: 6,000)


class LayoutPlanner:
    """`edge.training`'s A* on the detected layout, with more room around boxes and a cost on floor
    where the robot's likely AP is in outage (module docstring, step 2)."""

    def __init__(self, core: Any, settings: RetrainSettings):
        from edge.training import GRID_CELL_M, occupancy

        m = settings.planner_inflate_m
        grown = tuple(
            Box(b.id, b.cx_m, b.cy_m, b.w_m + 2 * m, b.h_m + 2 * m, b.height_m) for b in core.layout
        )
        fm = core.scenario.map
        area_m2 = (fm.x_max_m - fm.x_min_m) * (fm.y_max_m - fm.y_min_m)
        # occupancy() holds (segments x cells) arrays: 5 cm cells on the 50 x 30 m warehouse would
        # be 600k cells x 164 segments (GBs) inside the live edge; coarser cells there instead
        self.cell_m = max(GRID_CELL_M, math.sqrt(area_m2 / MAX_PLAN_CELLS))
        self.free, self.xs, self.ys = occupancy(core.scenario, grown, self.cell_m)
        snr = np.array([[core.radio.mean_snr_db(x, y) for y in self.ys] for x in self.xs])  # (nx, ny, M)
        self.cost = 1.0 + settings.rf_risk_cost * outage_risk(
            snr, core.outage_db + settings.rf_margin_db, settings.rf_reach_m, self.cell_m
        )

    def plan(self, start: Pose2D, target: Point2D) -> np.ndarray | None:
        """Waypoints (N, 2) from `start` to `target`, or None when the grid has no path."""
        from edge.training import astar, nearest_free

        try:
            s = nearest_free(self.free, self.xs, self.ys, start.x_m, start.y_m)
            t = nearest_free(self.free, self.xs, self.ys, target.x_m, target.y_m)
        except ValueError:
            return None
        cells = astar(self.free, self.cost, s, t, self.cell_m)
        if cells is None:
            return None
        return np.array([[self.xs[i], self.ys[j]] for i, j in cells] + [[target.x_m, target.y_m]])


def outage_risk(snr_db: np.ndarray, threshold_db: float, reach_m: float, cell_m: float) -> np.ndarray:
    """(nx, ny) cells of the planner's grid where the AP the robot is likely associated with (the
    best one at some cell within `reach_m`, best-SNR allocation, Eq. 8) reads below `threshold_db`.
    A robot that drives into such a cell on that AP is in outage and cannot be switched."""
    n = int(round(reach_m / cell_m))
    best = snr_db.argmax(axis=-1)
    risk = snr_db.max(axis=-1) < threshold_db
    nx, ny = best.shape
    for ap in range(snr_db.shape[-1]):
        padded = np.pad(best == ap, n)
        near = np.zeros_like(risk)
        for dx in range(2 * n + 1):
            for dy in range(2 * n + 1):
                near |= padded[dx : dx + nx, dy : dy + ny]
        risk |= near & (snr_db[..., ap] < threshold_db)
    return risk


def demonstrate_on_layout(
    core: Any,
    agent: Any,
    rid: str,
    anchors: list[Pose2D],
    target: Point2D,
    settings: RetrainSettings,
    rng: np.random.Generator,
    seed: int,
) -> dict[str, float]:
    """Planner demonstrations to `target` from `anchors` and jittered starts around them, each once
    as planned and once with DART noise; every transition into `agent`'s buffer, the arrived
    demonstrations' (state, action) pairs become its demonstrations (the BC anchor)."""
    from edge.policy import encode_action
    from edge.training import pursuit_command

    planner = LayoutPlanner(core, settings)
    starts = list(anchors)
    per_anchor = max(1, settings.demo_jitter // max(len(anchors), 1))
    for a in anchors:
        for _ in range(per_anchor):
            p = Pose2D(
                a.x_m + rng.uniform(-settings.jitter_m, settings.jitter_m),
                a.y_m + rng.uniform(-settings.jitter_m, settings.jitter_m),
                a.yaw_rad + rng.uniform(-settings.jitter_yaw_rad, settings.jitter_yaw_rad),
            )
            if _free(core, p, 0.2):
                starts.append(p)
    obs_keep: list[np.ndarray] = []
    act_keep: list[np.ndarray] = []
    trials = arrived = 0
    noisy = np.zeros(core.action_space(rid).shape, dtype=np.float32)
    noisy[:2] = settings.dart_noise  # only (lv, av): the AP output is the planner's best-SNR pick
    for k, s in enumerate(starts):
        path = planner.plan(s, target)
        if path is None:
            continue
        for sigma in (None, noisy) if settings.dart_noise > 0 else (None,):
            obs, _ = core.reset(seed=seed + 2 * k + (sigma is not None), options=_trip(rid, s, target))
            idx = 0
            pairs: list[tuple[np.ndarray, np.ndarray]] = []
            info: dict[str, Any] = {}
            watch = _StallWatch(rid, target)  # a demonstration stuck in an outage is over
            while core.agents and not watch.stop.is_set():
                r = core.robot(rid)
                p = r.odom_pose  # as the edge would: the planner drives on odometry
                lv, av, idx = pursuit_command(
                    path, idx, p.x_m, p.y_m, p.yaw_rad, core.lv_max_mps, core.av_max_radps
                )
                label = encode_action(
                    lv, av, int(np.argmax(r.snr_db)), core.n_aps, core.lv_max_mps, core.av_max_radps
                )
                executed = label if sigma is None else np.clip(label + rng.normal(0.0, sigma), -1.0, 1.0)
                executed = executed.astype(np.float32)
                nxt, rew, term, _trunc, info = core.step({rid: executed})
                agent.buffer.add(obs[rid], executed, rew[rid], nxt[rid], term[rid])
                if info[rid]["decided"]:  # only actions that reached the robot teach the actor
                    pairs.append((obs[rid], label))
                watch(info)
                obs = nxt
            trials += 1
            if info and info[rid]["arrived"]:
                arrived += 1
                obs_keep += [o for o, _ in pairs]
                act_keep += [a for _, a in pairs]
    if obs_keep:
        agent.set_demonstrations(np.stack(obs_keep), np.stack(act_keep))
    return {"demo_trials": float(trials), "demo_arrived": float(arrived), "demo_pairs": float(len(obs_keep))}


def clone_demonstrations(agent: Any, settings: RetrainSettings, *, fit_ap: bool, seed: int) -> float:
    """Fit `agent`'s actor to its demonstrations (MSE on minibatches, Adam), then copy it to the
    target actor. Only (lv, av) unless `fit_ap`. Returns the last minibatch's loss."""
    x, y = agent.demo_obs, agent.demo_act
    cols = slice(None) if fit_ap else slice(0, 2)
    opt = torch.optim.Adam(agent.actor.parameters(), lr=settings.bc_lr)
    gen = torch.Generator().manual_seed(seed)
    loss = torch.zeros(())
    for _ in range(settings.bc_steps):
        idx = torch.randint(0, x.shape[0], (min(agent.config.batch_size, x.shape[0]),), generator=gen)
        loss = torch.nn.functional.mse_loss(agent.actor(x[idx])[:, cols], y[idx][:, cols])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    agent.actor_target.load_state_dict(agent.actor.state_dict())
    return float(loss.detach())


def guard_score(
    core: Any,
    act: Callable[[np.ndarray], np.ndarray],
    rid: str,
    starts: list[Pose2D],
    target: Point2D,
    seed: int,
) -> dict[str, float]:
    """`act` from each start to `target` in the twin: arrivals, collisions, mean distance left (m)."""
    from edge.training import run_trial

    arrived = collided = 0
    left_m = 0.0
    for k, s in enumerate(starts):
        watch = _StallWatch(rid, target)
        stats, _ = run_trial(
            core, act, seed=seed + k, options=_trip(rid, s, target), stop_event=watch.stop, on_step=watch
        )
        last = watch.last
        arrived += int(stats[rid].arrived)
        collided += int(stats[rid].collided)
        p = last.get("pose", {"x_m": s.x_m, "y_m": s.y_m})
        left_m += 0.0 if stats[rid].arrived else math.hypot(p["x_m"] - target.x_m, p["y_m"] - target.y_m)
    n = max(len(starts), 1)
    return {
        "arrived": float(arrived),
        "collided": float(collided),
        "left_m": left_m / n,
        "rollouts": float(n),
    }


GUARD_STALL_STEPS = 100  # a guard rollout ends when the robot got no closer than...
GUARD_STALL_PROGRESS_M = 0.05  # ...this to its target over that many steps (parked at a shelf)


class _StallWatch:
    """`run_trial` callback: keeps the last step's info and stops a rollout that makes no progress."""

    def __init__(self, rid: str, target: Point2D):
        self.rid, self.target = rid, target
        self.stop = threading.Event()
        self.last: dict[str, Any] = {}
        self.best_m = math.inf
        self.best_step = 0

    def __call__(self, info: dict[str, Any]) -> None:
        i = self.last = info[self.rid]
        d = math.hypot(i["pose"]["x_m"] - self.target.x_m, i["pose"]["y_m"] - self.target.y_m)
        if d < self.best_m - GUARD_STALL_PROGRESS_M:
            self.best_m, self.best_step = d, i["steps"]
        elif i["steps"] - self.best_step >= GUARD_STALL_STEPS:
            self.stop.set()


GUARD_LEFT_TOLERANCE_M = 0.05  # on equal arrivals and collisions: "not worse" within 5 cm left


def not_worse(new: dict[str, float], current: dict[str, float]) -> bool:
    """The swap rule: no fewer arrivals, no more collisions, and on a tie no more distance left."""
    if new["arrived"] < current["arrived"] or new["collided"] > current["collided"]:
        return False
    if new["arrived"] > current["arrived"] or new["collided"] < current["collided"]:
        return True
    return new["left_m"] <= current["left_m"] + GUARD_LEFT_TOLERANCE_M
