"""The steps of a retraining job (`edge.retrain`'s module docstring), as plain functions of a twin
env core: where the serving actor takes the robot (`predict_poses`), the job's training env
(`_JobEnv`), the actor's slowed start (`slow_actor`), the guard's rollouts (`guard_score`) and the
swap rule (`not_worse`). Tests and benchmarks call them too. `edge.env` and `edge.training` are
imported lazily, as in `edge.retrain`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from twin.scenario import Point2D, Pose2D

if TYPE_CHECKING:
    from edge.retrain import RetrainSettings


def slow_actor(model: Any, hold_updates: int, scale: float) -> None:
    """A stable-baselines3 model's actor learns at `scale` x its learning rate, and not at all for
    the first `hold_updates` gradient updates (its critic learns meanwhile). The learning-rate
    schedule is re-applied by every `train()` call, so this is applied right after it."""
    if not hasattr(model, "actor") or (hold_updates <= 0 and scale == 1.0):
        return
    plain = model._update_learning_rate

    def update_learning_rate(optimizers: Any) -> None:
        plain(optimizers)
        factor = 0.0 if model._n_updates < hold_updates else scale
        for g in model.actor.optimizer.param_groups:
            g["lr"] *= factor

    model._update_learning_rate = update_learning_rate


def _job_env_class() -> type:
    from edge.env import DarwinEnv

    class JobEnv(DarwinEnv):
        """The job's training env: the twin on the detected layout, whose trials start near the
        robot (an anchor, jittered) and go to its target with probability `local_share`."""

        def __init__(self, sc, layout, cfg, rid, anchors, target, st, rng) -> None:
            super().__init__(sc, layout, cfg, robot_id=rid)
            self._anchors, self._target, self._st, self._rng = list(anchors), target, st, rng

        def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
            if options is None and self._anchors and self._rng.random() < self._st.local_share:
                st, rng = self._st, self._rng
                for _ in range(20):
                    a = self._anchors[int(rng.integers(len(self._anchors)))]
                    p = Pose2D(
                        a.x_m + rng.uniform(-st.jitter_m, st.jitter_m),
                        a.y_m + rng.uniform(-st.jitter_m, st.jitter_m),
                        a.yaw_rad + rng.uniform(-st.jitter_yaw_rad, st.jitter_yaw_rad),
                    )
                    if _free(self, p, 0.2):
                        options = {"start": p, "target": self._target}
                        break
            return super().reset(seed=seed, options=options)

    return JobEnv


def _JobEnv(*args: Any) -> Any:  # noqa: N802 - a class built lazily (edge.env imports gymnasium)
    return _job_env_class()(*args)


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


# The robot's own pose is scored from itself and from copies moved by up to these (per axis, and in
# yaw): a demo run swapped in a candidate that arrived from the exact trigger pose, while r0, held
# 0.07 rad off it, stalled; the same actor arrives 0 of 5 from there. Of 16 handed candidates
# 15 arrived from 8 of 8 such copies, one (5 of 5 from its anchors) from 4 of 8
# (docs/notes/2026-12-25-retrain-retries.md).
OWN_JITTER_M = 0.05
OWN_JITTER_RAD = 0.1


def jittered_poses(pose: Pose2D, n: int, seed: int) -> list[Pose2D]:
    """`n` copies of `pose` moved uniformly by up to OWN_JITTER_M per axis and OWN_JITTER_RAD in yaw."""
    rng = np.random.default_rng(seed)
    return [
        Pose2D(
            pose.x_m + rng.uniform(-OWN_JITTER_M, OWN_JITTER_M),
            pose.y_m + rng.uniform(-OWN_JITTER_M, OWN_JITTER_M),
            pose.yaw_rad + rng.uniform(-OWN_JITTER_RAD, OWN_JITTER_RAD),
        )
        for _ in range(n)
    ]


def _rollout(
    core: Any, act: Callable[[np.ndarray], np.ndarray], rid: str, start: Pose2D, target: Point2D, seed: int
) -> tuple[bool, bool, float]:
    """One deterministic twin rollout: arrived, collided, distance left (m; 0 on arrival)."""
    from edge.training import run_trial

    watch = _StallWatch(rid, target)
    stats = run_trial(
        core, act, seed=seed, options=_trip(rid, start, target), stop_event=watch.stop, on_step=watch
    )
    s = stats[rid]
    p = watch.last.get("pose", {"x_m": start.x_m, "y_m": start.y_m})
    left_m = 0.0 if s.arrived else math.hypot(p["x_m"] - target.x_m, p["y_m"] - target.y_m)
    return bool(s.arrived), bool(s.collided), left_m


def guard_score(
    core: Any,
    act: Callable[[np.ndarray], np.ndarray],
    rid: str,
    starts: list[Pose2D],
    target: Point2D,
    seed: int,
    own_copies: int = 0,
) -> dict[str, float]:
    """`act` from each start to `target` in the twin: arrivals, collisions, mean distance left (m),
    and `own_arrived`, the share of rollouts arriving from the robot's own pose (the first start)
    and from `own_copies` jittered copies of it (jittered_poses; those clear of the boxes, _free). Arrivals, collisions and the
    distance left count the starts only, so that they compare with the serving actor's as before."""
    arrived = collided = 0
    own = 0
    left_m = 0.0
    for k, s in enumerate(starts):
        a, c, left = _rollout(core, act, rid, s, target, seed + k)
        arrived, collided, left_m = arrived + a, collided + c, left_m + left
        own += int(a and k == 0)
    # a copy moved within the clearance of a box (a robot standing close to a shelf) is left out:
    # it would test the box, not the candidate
    copies = [c for c in jittered_poses(starts[0], own_copies, seed) if _free(core, c)] if starts else []
    for j, s in enumerate(copies):
        own += int(_rollout(core, act, rid, s, target, seed + len(starts) + j)[0])
    n = max(len(starts), 1)
    return {
        "arrived": float(arrived),
        "collided": float(collided),
        "left_m": left_m / n,
        "rollouts": float(n),
        "own_arrived": own / (1 + len(copies)) if starts else 0.0,
        "own_rollouts": float(1 + len(copies)) if starts else 0.0,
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


def _score_key(s: dict[str, float]) -> tuple[float, float, float, float]:
    """Candidates during a job: arriving from the robot's own pose first (where it stands while it
    is held, try_again), then more arrivals, fewer collisions, less distance left."""
    return (s["own_arrived"], s["arrived"], -s["collided"], -s["left_m"])


def perfect(s: dict[str, float]) -> bool:
    """A candidate that arrives from every anchor and every copy of the robot's own pose, without
    a collision (the job can stop)."""
    return bool(s) and s["arrived"] == s["rollouts"] and s["collided"] == 0 and s["own_arrived"] == 1.0


# A retry's learner seed: the job's seed plus this times the attempt, far from the next jobs' seeds
# (the edge's seed plus their tick)
RETRY_SEED_STRIDE = 1_000_003


def try_again(best: dict[str, float], current: dict[str, float]) -> bool:
    """Another attempt (RetrainSettings.attempts): the best candidate so far is not perfect and
    does not arrive from the robot's own pose (anchor 0) and each of its jittered copies, or
    arrives from no more anchors than the serving actor, or from fewer than half of them (a
    candidate that still fails from most anchors is no fix). Measured from the failed demo run's trigger pose (benchmarks/bench_retrain.py
    --start 0.11 0.29 -0.07, 2,000 env steps): 5 of 8 seeds gave a candidate arriving 5 of 5, the
    other 3 gave 0-1 of 5 at every checkpoint, a trajectory that more steps did not mend; a fresh
    fine-tune from the serving policy did. The own pose: a demo run swapped in a 3-of-5 candidate
    and r0, held where the trigger found it, then stalled until the stall watch retrained; another
    swapped one arriving from the exact pose, and r0 stalled 0.07 rad off it (OWN_JITTER_RAD)
    (docs/notes/2026-12-25-retrain-retries.md)."""
    if not best or not current:
        return False  # no anchors: nothing to judge a retry by
    if perfect(best):
        return False
    if best["own_arrived"] < 1.0:
        return True
    return best["arrived"] <= current["arrived"] or best["arrived"] < 0.5 * best["rollouts"]


GUARD_LEFT_TOLERANCE_M = 0.05  # on equal arrivals and collisions: "not worse" within 5 cm left


def not_worse(new: dict[str, float], current: dict[str, float]) -> bool:
    """The swap rule: no fewer arrivals, no more collisions, and on a tie no more distance left."""
    if new["arrived"] < current["arrived"] or new["collided"] > current["collided"]:
        return False
    if new["arrived"] > current["arrived"] or new["collided"] < current["collided"]:
        return True
    return new["left_m"] <= current["left_m"] + GUARD_LEFT_TOLERANCE_M
