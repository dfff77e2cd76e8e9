"""Evaluation loops and the A* planner shared by `darwin eval`, the experiments and the retrainer.

Training is `edge.learner` (stable-baselines3). Here: `run_trial` (one trial of every robot under
an action function; one shared actor acts for each robot), `evaluate` / `eval_targets` /
`summarise` (what `darwin eval` prints), `make_env`, and the A* `Planner` with `pursuit_command`
(the `oracle` experiment and the retrainer's `LayoutPlanner`).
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
from edge.state import state_size
from twin.scenario import Box, Point2D, Scenario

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
    return Policy.untrained(policy_meta(core), state_size(core.n_aps), hidden, seed)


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


# ---------------------------------------------------------------------------------------------
# Scripted planner: A* on the twin's occupancy grid + pure pursuit. It is the `oracle` experiment's
# planner and the base of the retrainer's `LayoutPlanner` (edge.retrain, the optional replay-buffer
# warm start). It sees only what the twin knows: the layout the env was built on and its radio map.

GRID_CELL_M = 0.05
PLAN_CLEARANCE_M = 0.26  # just over the 25 cm safety stop, so a planned path never trips it


def occupancy(
    scenario: Scenario, layout: tuple[Box, ...], cell_m: float = GRID_CELL_M
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Free-cell mask (nx, ny) and the cell-centre axes: free = outside every box and at least
    PLAN_CLEARANCE_M from every wall and box edge."""
    from twin.geometry import scene_segments

    m = scenario.map
    xs = np.arange(m.x_min_m + cell_m / 2, m.x_max_m, cell_m)
    ys = np.arange(m.y_min_m + cell_m / 2, m.y_max_m, cell_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    px, py = gx.ravel(), gy.ravel()
    segs = scene_segments(m.all_walls(), layout)
    p1 = segs[:, None, 0:2]
    e = segs[:, None, 2:4] - p1
    d = np.stack([px, py], axis=-1)[None, :, :] - p1
    ee = np.maximum(np.einsum("sij,sij->si", e, e), 1e-12)
    u = np.clip(np.einsum("sij,sij->si", d, e) / ee, 0.0, 1.0)
    dist = np.hypot(d[..., 0] - u * e[..., 0], d[..., 1] - u * e[..., 1]).min(axis=0)
    inside = np.zeros(px.size, dtype=bool)
    for b in layout:
        inside |= (px >= b.x_min_m) & (px <= b.x_max_m) & (py >= b.y_min_m) & (py <= b.y_max_m)
    free = (~inside) & (dist >= PLAN_CLEARANCE_M)
    return free.reshape(xs.size, ys.size), xs, ys


def astar(
    free: np.ndarray, cost_per_m: np.ndarray, start: tuple[int, int], goal: tuple[int, int], cell_m: float
) -> list[tuple[int, int]] | None:
    """8-connected A* with a per-cell cost factor (>= 1, so the Euclidean heuristic is admissible)."""
    import heapq

    nx, ny = free.shape
    moves = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]
    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(0.0, start)]
    closed: set[tuple[int, int]] = set()
    while heap:
        _, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == goal:
            path = [cur]
            while cur in parent:
                cur = parent[cur]
                path.append(cur)
            return path[::-1]
        closed.add(cur)
        for dx, dy in moves:
            nb = (cur[0] + dx, cur[1] + dy)
            if not (0 <= nb[0] < nx and 0 <= nb[1] < ny) or not free[nb]:
                continue
            step = math.hypot(dx, dy) * cell_m * 0.5 * (cost_per_m[cur] + cost_per_m[nb])
            ng = g[cur] + step
            if ng < g.get(nb, math.inf):
                g[nb] = ng
                parent[nb] = cur
                h = math.hypot(goal[0] - nb[0], goal[1] - nb[1]) * cell_m
                heapq.heappush(heap, (ng + h, nb))
    return None


def nearest_free(free: np.ndarray, xs: np.ndarray, ys: np.ndarray, x: float, y: float) -> tuple[int, int]:
    ii, jj = np.nonzero(free)
    if ii.size == 0:
        raise ValueError("the occupancy grid has no free cell")
    k = int(np.argmin((xs[ii] - x) ** 2 + (ys[jj] - y) ** 2))
    return int(ii[k]), int(jj[k])


class Planner:
    """A* paths on one env's twin, with an optional RF cost per metre:
    1 + beta x [best mean SNR < lambda] + alpha x (1 - SNR_unit(best))."""

    def __init__(self, core: DarwinParallelEnv, alpha: float = 0.0, beta: float = 0.0):
        from edge.reward import snr_unit

        self.core = core
        self.free, self.xs, self.ys = occupancy(core.scenario, core.layout)
        best = np.array([[core.radio.mean_snr_db(x, y).max() for y in self.ys] for x in self.xs])
        self.cost = 1.0 + beta * (best < core.outage_db) + alpha * (1.0 - np.minimum(snr_unit(best), 1.0))

    def plan(self, start: Point2D | Any, target: Point2D) -> tuple[np.ndarray, float]:
        """Waypoints (N, 2) from start to target and the path length in metres."""
        s = nearest_free(self.free, self.xs, self.ys, start.x_m, start.y_m)
        t = nearest_free(self.free, self.xs, self.ys, target.x_m, target.y_m)
        cells = astar(self.free, self.cost, s, t, GRID_CELL_M)
        if cells is None:
            raise ValueError(
                f"no path from ({start.x_m:g}, {start.y_m:g}) to ({target.x_m:g}, {target.y_m:g})"
            )
        pts = np.array([[self.xs[i], self.ys[j]] for i, j in cells] + [[target.x_m, target.y_m]])
        return pts, float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))


def pursuit_command(
    path: np.ndarray,
    idx: int,
    x_m: float,
    y_m: float,
    yaw_rad: float,
    lv_max_mps: float,
    av_max_radps: float,
    lookahead_m: float = 0.25,
) -> tuple[float, float, int]:
    """Pure pursuit: (lv, av) towards the path point `lookahead_m` ahead, and the new path index."""
    d = np.hypot(path[:, 0] - x_m, path[:, 1] - y_m)
    idx = max(idx, int(np.argmin(d[idx:]) + idx))
    ahead = idx
    while ahead < len(path) - 1 and d[ahead] < lookahead_m:
        ahead += 1
    err = math.atan2(path[ahead, 1] - y_m, path[ahead, 0] - x_m) - yaw_rad
    err = (err + math.pi) % (2 * math.pi) - math.pi
    av = float(np.clip(3.0 * err, -av_max_radps, av_max_radps))
    lv = lv_max_mps * max(0.0, math.cos(err)) ** 4 if abs(err) < 1.0 else 0.0
    return lv, av, idx
