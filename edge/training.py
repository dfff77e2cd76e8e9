"""Evaluation loops shared by `darwin eval`, the experiments and the retrainer.

Training is `edge.learner` (stable-baselines3). Here: `run_trial` (one trial of every robot under
an action function; one shared actor acts for each robot), `evaluate` / `eval_targets` /
`cover_targets` / `summarise` (what `darwin eval` prints) and `make_env`. The A* planner is `edge.planner`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from edge.env import DarwinEnv, DarwinParallelEnv, EnvConfig
from edge.learner import policy_meta
from edge.policy import Policy
from twin.scenario import Box, Point2D, Pose2D, Scenario

ActFn = Callable[[np.ndarray], np.ndarray]  # (N, obs_dim) -> (N, act_dim) in [-1, 1]


def set_torch_threads(n: int = 1) -> None:
    """One thread by default: the env steps on one core, and with 2 threads the 3 x 500 update
    gains ~1.5x on an idle 2-core machine but stalls (10x slower) whenever the other core is busy,
    as OpenMP's barrier waits for a descheduled thread (benchmarks/bench_train.py)."""
    torch.set_num_threads(n)


def _core(env: DarwinEnv | DarwinParallelEnv) -> DarwinParallelEnv:
    return env.core if isinstance(env, DarwinEnv) else env


def untrained_policy(
    env: DarwinEnv | DarwinParallelEnv, seed: int = 0, hidden: tuple[int, ...] = (500, 500, 500)
) -> Policy:
    """A freshly initialised policy for `env` (tests and benchmarks that need a policy file)."""
    core = _core(env)
    return Policy.untrained(policy_meta(core), core.obs_dim, hidden, seed)


@dataclass
class TrialStats:
    steps: int = 0
    ret: float = 0.0
    ret_db: float = 0.0
    arrived: bool = False
    collided: bool = False
    truncated: bool = False
    outage_steps: int = 0
    handovers: int = 0
    safety_stops: int = 0
    ap_steps: list[int] | None = None

    def as_dict(self) -> dict[str, Any]:
        ap = self.ap_steps or []
        n = max(self.steps, 1)
        return {
            "steps": self.steps,
            "return": self.ret,
            "return_db": self.ret_db,
            "arrived": self.arrived,
            "collided": self.collided,
            "truncated": self.truncated,
            "outage_ratio": self.outage_steps / n,
            "handovers": self.handovers,
            "safety_stops": self.safety_stops,
            "ap_share": [c / n for c in ap],
        }


def run_trial(
    env: DarwinEnv | DarwinParallelEnv,
    act: ActFn,
    *,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    stop_event: threading.Event | None = None,
    on_step: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, TrialStats]:
    """One trial of every robot, acting with `act`; returns per-robot statistics."""
    core = _core(env)
    obs, _ = core.reset(seed=seed, options=options)
    stats = {rid: TrialStats(ap_steps=[0] * core.n_aps) for rid in core.agents}
    while core.agents:
        if stop_event is not None and stop_event.is_set():
            break
        ids = list(core.agents)
        batch = np.stack([obs[rid] for rid in ids])
        acts = act(batch)
        nxt, rew, _term, trunc, info = core.step({rid: acts[i] for i, rid in enumerate(ids)})
        for rid in ids:
            s, inf = stats[rid], info[rid]
            s.steps += 1
            s.ret += rew[rid]
            s.ret_db += inf["reward_terms"]["total_db"]
            s.outage_steps += int(inf["outage"])
            s.handovers += int(inf["handover"])
            s.safety_stops += int(inf["safety_stop"])
            assert s.ap_steps is not None
            s.ap_steps[inf["assoc"]] += 1
            s.arrived |= bool(inf["arrived"])
            s.collided |= bool(inf["collided"])
            s.truncated |= bool(trunc[rid])
        if on_step is not None:
            on_step(info)
        obs = nxt
    return stats


def eval_targets(core: DarwinParallelEnv, n_trials: int, seed: int) -> list[dict[str, Any]]:
    """Evaluation trials: each robot from its scenario start to a target spread over free floor."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_trials):
        starts = {r.id: r.start for r in core.scenario.robots if r.id in core.possible_agents}
        targets: dict[str, Point2D] = {}
        for rid, st in starts.items():
            targets[rid] = core.sample_free_point(rng, [(st.x_m, st.y_m)])
        out.append({"starts": starts, "targets": targets})
    return out


def cover_targets(core: DarwinParallelEnv, n_trials: int, seed: int) -> list[dict[str, Any]]:
    """Selection trials: each robot from its scenario start to one of `n_trials` targets spread
    evenly over the free floor (`sample_cover`, farthest-point sampling; robot j of K takes the
    list shifted by j x n / K). Training selects its best actor on these: a policy that parks
    beside a wall or in a corner fails here, where a random 40-target set often has no such target
    (docs/notes/2026-12-22-cover-selection.md)."""
    starts = {r.id: r.start for r in core.scenario.robots if r.id in core.possible_agents}
    away = [(st.x_m, st.y_m) for st in starts.values()]
    points = core.sample_cover(n_trials, seed, away)
    out = []
    for k in range(n_trials):
        targets = {rid: points[(k + j * n_trials // len(starts)) % n_trials] for j, rid in enumerate(starts)}
        out.append({"starts": dict(starts), "targets": targets})
    return out


DETOUR_CHECK_M = 0.02  # a straight line is tested every this many metres
DETOUR_DRAWS = 5_000  # free-floor draws per trial to find a pair that needs a detour, at most


def needs_detour(core: DarwinParallelEnv, start: Pose2D | Point2D, target: Point2D) -> bool:
    """The straight segment start -> target passes within edge.planner.PLAN_CLEARANCE_M of a box of
    the env's layout: a robot driving it would be stopped by the 25 cm safety stop."""
    from edge.planner import PLAN_CLEARANCE_M

    n = max(int(math.hypot(target.x_m - start.x_m, target.y_m - start.y_m) / DETOUR_CHECK_M), 1)
    t = np.linspace(0.0, 1.0, n + 1)
    px = start.x_m + t * (target.x_m - start.x_m)
    py = start.y_m + t * (target.y_m - start.y_m)
    for b in core.layout:
        dx = np.maximum(np.maximum(b.x_min_m - px, px - b.x_max_m), 0.0)
        dy = np.maximum(np.maximum(b.y_min_m - py, py - b.y_max_m), 0.0)
        if np.any(np.hypot(dx, dy) < PLAN_CLEARANCE_M):
            return True
    return False


def detour_trials(core: DarwinParallelEnv, n_trials: int, seed: int) -> list[dict[str, Any]]:
    """Trials between free-floor points whose straight line passes a box (`needs_detour`). From the
    scenario's start no free-floor target needs a detour on S1-S4 (the shelves stand in the
    corners), so each robot's start is drawn too: a free point with a random heading, as training
    trials start. A layout without boxes has no such pair: fewer trials (none) come back."""
    rng = np.random.default_rng(seed)
    out: list[dict[str, Any]] = []
    for _ in range(n_trials):
        starts: dict[str, Pose2D] = {}
        targets: dict[str, Point2D] = {}
        for rid in core.possible_agents:
            for _ in range(DETOUR_DRAWS):
                a = core.sample_free_point(rng, [(p.x_m, p.y_m) for p in starts.values()])
                start = Pose2D(a.x_m, a.y_m, float(rng.uniform(-math.pi, math.pi)))
                t = core.sample_free_point(rng, [(a.x_m, a.y_m)])
                if needs_detour(core, start, t):
                    starts[rid], targets[rid] = start, t
                    break
            else:
                return out  # no pair needs a detour on this layout
        out.append({"starts": starts, "targets": targets})
    return out


def mixed_targets(core: DarwinParallelEnv, n_trials: int, seed: int) -> list[dict[str, Any]]:
    """Half `detour_trials`, the rest `cover_targets` (all cover on a floor without boxes): a
    selection set that also asks for detours, which no cover target from the scenario's start
    needs on S1-S4 (`darwin train --select-targets mixed`)."""
    detours = detour_trials(core, n_trials // 2, seed)
    return cover_targets(core, n_trials - len(detours), seed) + detours


# The evaluation target sets by name: `darwin eval --targets`, `Learner.evaluate(targets=...)`
TARGET_SETS = {
    "random": eval_targets,
    "cover": cover_targets,
    "detour": detour_trials,
    "mixed": mixed_targets,
}


def target_trials(kind: str, core: DarwinParallelEnv, n_trials: int, seed: int) -> list[dict[str, Any]]:
    """The trials of target set `kind` ("random": `eval_targets`, "cover": `cover_targets`)."""
    if kind not in TARGET_SETS:
        raise ValueError(f"targets must be one of {', '.join(TARGET_SETS)}, got {kind!r}")
    return TARGET_SETS[kind](core, n_trials, seed)


def evaluate(
    policy: Policy | ActFn,
    env: DarwinEnv | DarwinParallelEnv,
    n_trials: int,
    *,
    seed: int = 0,
    options_list: list[dict[str, Any]] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Deterministic policy (no noise) over `n_trials` trials; the summary `darwin eval` prints."""
    core = _core(env)
    act = policy.raw if isinstance(policy, Policy) else policy
    opts = options_list if options_list is not None else eval_targets(core, n_trials, seed)
    trials: list[dict[str, Any]] = []
    it = range(len(opts))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="eval", unit="trial", dynamic_ncols=True)
    for k in it:
        stats = run_trial(core, act, seed=seed + k, options=opts[k])
        for rid, s in stats.items():
            trials.append({"trial": k, "robot": rid, **s.as_dict()})
    return {"summary": summarise(trials, core.n_aps), "trials": trials}


def summarise(trials: list[dict[str, Any]], n_aps: int) -> dict[str, Any]:
    n = max(len(trials), 1)
    total_steps = max(sum(t["steps"] for t in trials), 1)
    ap_share = [sum(t["ap_share"][j] * t["steps"] for t in trials) / total_steps for j in range(n_aps)]
    return {
        "trials": len(trials),
        "success_rate": sum(t["arrived"] for t in trials) / n,
        "collisions": int(sum(t["collided"] for t in trials)),
        "timeouts": int(sum(t["truncated"] for t in trials)),
        "avg_steps": float(np.mean([t["steps"] for t in trials])) if trials else 0.0,
        "avg_return": float(np.mean([t["return"] for t in trials])) if trials else 0.0,
        "avg_step_reward": sum(t["return"] for t in trials) / total_steps,
        "avg_step_reward_db": sum(t["return_db"] for t in trials) / total_steps,
        "ap_share": ap_share,
        "outage_ratio": sum(t["outage_ratio"] * t["steps"] for t in trials) / total_steps,
        "handovers_per_trial": float(np.mean([t["handovers"] for t in trials])) if trials else 0.0,
        "safety_stops_per_trial": float(np.mean([t["safety_stops"] for t in trials])) if trials else 0.0,
    }


def make_env(scenario: Scenario, layout: tuple[Box, ...] | None = None, **config: Any) -> DarwinEnv:
    return DarwinEnv(scenario, layout, EnvConfig(**config))
