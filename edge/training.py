"""Training and evaluation loops shared by `darwin train`, `darwin eval`, the experiments and the edge.

`train_trials(agent, env, n_trials, ...)` is what the live edge calls in a background thread to
"train N trials in the twin starting from these weights on this layout": it takes a `stop_event`
(threading.Event), never touches global state and returns per-trial statistics.
With K robots, one shared actor acts for each robot and every robot's transition goes to the one
buffer (parameter sharing).
"""

from __future__ import annotations

import csv
import json
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from edge.ddpg import DdpgAgent, DdpgConfig
from edge.env import DarwinEnv, DarwinParallelEnv, EnvConfig
from edge.learner import policy_meta  # noqa: F401 - also imported from here
from edge.policy import Policy, action_size
from edge.state import state_size
from twin.scenario import Box, Point2D, Scenario

ActFn = Callable[[np.ndarray], np.ndarray]  # (N, obs_dim) -> (N, act_dim) in [-1, 1]

TRIAL_FIELDS = (
    "trial",
    "steps",
    "return",
    "return_db",
    "arrived",
    "collided",
    "truncated",
    "outage_ratio",
    "handovers",
    "safety_stops",
    "ap_share",
    "critic_loss",
    "actor_loss",
    "env_steps",
    "updates",
)


def set_torch_threads(n: int = 1) -> None:
    """One thread by default: the env steps on one core, and with 2 threads the 3 x 500 update
    gains ~1.5x on an idle 2-core machine but stalls (10x slower) whenever the other core is busy,
    as OpenMP's barrier waits for a descheduled thread (benchmarks/bench_train.py)."""
    torch.set_num_threads(n)


def _core(env: DarwinEnv | DarwinParallelEnv) -> DarwinParallelEnv:
    return env.core if isinstance(env, DarwinEnv) else env


def new_agent(env: DarwinEnv | DarwinParallelEnv, seed: int, **overrides: Any) -> DdpgAgent:
    core = _core(env)
    cfg = DdpgConfig(obs_dim=state_size(core.n_aps), act_dim=action_size(core.n_aps), seed=seed, **overrides)
    return DdpgAgent(cfg)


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
    agent: DdpgAgent | None = None,
    learn: bool = False,
    stop_event: threading.Event | None = None,
    on_step: Callable[[dict[str, Any]], None] | None = None,
) -> tuple[dict[str, TrialStats], dict[str, float]]:
    """One trial of every robot. With `learn`, transitions go to `agent`'s buffer and it updates
    once per robot-step after the warm-up. Returns per-robot statistics and the mean losses."""
    core = _core(env)
    obs, _ = core.reset(seed=seed, options=options)
    stats = {rid: TrialStats(ap_steps=[0] * core.n_aps) for rid in core.agents}
    losses: dict[str, list[float]] = {"critic_loss": [], "actor_loss": []}
    while core.agents:
        if stop_event is not None and stop_event.is_set():
            break
        ids = list(core.agents)
        batch = np.stack([obs[rid] for rid in ids])
        acts = act(batch)
        nxt, rew, term, trunc, info = core.step({rid: acts[i] for i, rid in enumerate(ids)})
        for i, rid in enumerate(ids):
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
            if learn and agent is not None:
                agent.buffer.add(obs[rid], acts[i], rew[rid], nxt[rid], term[rid])
                agent.state.env_steps += 1
                if agent.due():
                    out = agent.update()
                    losses["critic_loss"].append(out["critic_loss"])
                    losses["actor_loss"].append(out["actor_loss"])
        if on_step is not None:
            on_step(info)
        obs = nxt
    mean = {k: (float(np.mean(v)) if v else math.nan) for k, v in losses.items()}
    return stats, mean


def train_trials(
    agent: DdpgAgent,
    env: DarwinEnv | DarwinParallelEnv,
    n_trials: int,
    *,
    seed: int | None = None,
    progress: bool = False,
    log_path: str | Path | None = None,
    stop_event: threading.Event | None = None,
    options_fn: Callable[[int, np.random.Generator], dict[str, Any] | None] | None = None,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 10,
    meta: dict[str, Any] | None = None,
    snapshot_dir: str | Path | None = None,
) -> list[dict[str, Any]]:
    """Train `agent` for `n_trials` trials in `env` (the twin on a given layout).

    Seeded: the first reset uses `seed`, later resets continue the env's generator. The log (CSV
    if `log_path` ends in .csv, else JSON lines) gets one row per trial and robot under stable
    names (`TRIAL_FIELDS`). `checkpoint_path` is saved atomically every `checkpoint_every` trials
    and at the end; with `snapshot_dir`, an actor-only policy `trial<N>.pt` is also kept there at
    every checkpoint (to pick the best one by `darwin eval` afterwards). Returns the rows.
    """
    core = _core(env)
    rows: list[dict[str, Any]] = []
    opt_rng = np.random.default_rng(seed)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_trials, desc="train", unit="trial", dynamic_ncols=True)
    log_file = None
    writer = None
    if log_path is not None:
        log_path = Path(log_path)
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log_file = open(log_path, "a", newline="", encoding="utf-8")  # noqa: SIM115 - closed below
        if log_path.suffix == ".csv":
            writer = csv.DictWriter(log_file, fieldnames=("robot",) + TRIAL_FIELDS)
            if log_path.stat().st_size == 0:
                writer.writeheader()
    try:
        for k in range(n_trials):
            if stop_event is not None and stop_event.is_set():
                break
            opts = options_fn(k, opt_rng) if options_fn is not None else None
            stats, losses = run_trial(
                core,
                agent.explore,
                seed=seed if k == 0 else None,
                options=opts,
                agent=agent,
                learn=True,
                stop_event=stop_event,
            )
            agent.state.trials += 1
            for rid, s in stats.items():
                row = {
                    "robot": rid,
                    "trial": agent.state.trials,
                    **s.as_dict(),
                    **losses,
                    "env_steps": agent.state.env_steps,
                    "updates": agent.state.updates,
                }
                rows.append(row)
                agent.state.history.append(
                    {
                        "trial": agent.state.trials,
                        "return": row["return"],
                        "arrived": float(row["arrived"]),
                        "steps": float(row["steps"]),
                    }
                )
                if writer is not None:
                    writer.writerow({**row, "ap_share": json.dumps(row["ap_share"])})
                elif log_file is not None:
                    log_file.write(json.dumps(row) + "\n")
                if on_trial is not None:
                    on_trial(row)
            if log_file is not None:
                log_file.flush()
            if bar is not None:
                recent = rows[-20:]
                bar.set_postfix(
                    ret=f"{np.mean([r['return'] for r in recent]):.0f}",
                    ok=f"{np.mean([r['arrived'] for r in recent]):.2f}",
                )
                bar.update(1)
            if (k + 1) % checkpoint_every == 0:
                if checkpoint_path is not None:
                    agent.save(checkpoint_path, meta or policy_meta(core))
                if snapshot_dir is not None:
                    agent.export_policy(
                        Path(snapshot_dir) / f"trial{agent.state.trials:05d}.pt", meta or policy_meta(core)
                    )
    finally:
        if bar is not None:
            bar.close()
        if log_file is not None:
            log_file.close()
    if checkpoint_path is not None:
        agent.save(checkpoint_path, meta or policy_meta(core))
    return rows


def policy_act_fn(policy: Policy | DdpgAgent) -> ActFn:
    if isinstance(policy, DdpgAgent):
        return policy.act
    return policy.raw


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
    policy: Policy | DdpgAgent | ActFn,
    env: DarwinEnv | DarwinParallelEnv,
    n_trials: int,
    *,
    seed: int = 0,
    options_list: list[dict[str, Any]] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Deterministic policy (no noise) over `n_trials` trials; the summary `darwin eval` prints."""
    core = _core(env)
    act = (
        policy if callable(policy) and not isinstance(policy, (Policy, DdpgAgent)) else policy_act_fn(policy)
    )
    opts = options_list if options_list is not None else eval_targets(core, n_trials, seed)
    trials: list[dict[str, Any]] = []
    it = range(len(opts))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="eval", unit="trial", dynamic_ncols=True)
    for k in it:
        stats, _ = run_trial(core, act, seed=seed + k, options=opts[k])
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
# Scripted demonstrator: A* on the twin's occupancy grid + pure pursuit. It is the `oracle`
# experiment's planner and, with `darwin train --demos N`, a source of demonstrations that
# warm-start DDPG (behaviour cloning of the actor plus demo transitions in the replay buffer, as in
# DDPG from demonstrations, Vecerik et al. 2017). It sees only what the twin knows: the layout the
# env was built on and its radio map.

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


def demonstrate(
    agent: DdpgAgent,
    env: DarwinEnv | DarwinParallelEnv,
    n_trials: int,
    *,
    seed: int = 0,
    bc_steps: int = 2000,
    critic_warmup: int = 1000,
    stop_event: threading.Event | None = None,
) -> dict[str, Any]:
    """Warm-start `agent`: drive `n_trials` trials with the planner (on odometry, as the edge
    would), store every transition in the replay buffer, then fit the actor to the demonstrated
    actions for `bc_steps` minibatches (MSE) and copy it to the target actor. The AP output of a
    demonstration is the best-SNR AP (Eq. 8). Then `critic_warmup` critic-only updates on the
    demonstrations, so that DDPG's first actor gradients come from a critic that has seen them.
    Returns the demonstrations' statistics."""
    from edge.policy import encode_action

    core = _core(env)
    planner = Planner(core)
    obs_list: list[np.ndarray] = []
    act_list: list[np.ndarray] = []
    arrived = 0
    steps = 0
    for k in range(n_trials):
        if stop_event is not None and stop_event.is_set():
            break
        obs, _ = core.reset(seed=seed + k if k == 0 else None)
        paths: dict[str, tuple[np.ndarray, int]] = {}
        for rid in core.agents:
            r = core.robot(rid)
            try:
                paths[rid] = (planner.plan(r.pose, r.target)[0], 0)
            except ValueError:
                paths[rid] = (np.array([[r.target.x_m, r.target.y_m]]), 0)
        while core.agents:
            acts = {}
            for rid in core.agents:
                r = core.robot(rid)
                p = r.odom_pose
                path, idx = paths[rid]
                lv, av, idx = pursuit_command(
                    path, idx, p.x_m, p.y_m, p.yaw_rad, core.lv_max_mps, core.av_max_radps
                )
                paths[rid] = (path, idx)
                ap = int(np.argmax(r.snr_db))
                acts[rid] = encode_action(lv, av, ap, core.n_aps, core.lv_max_mps, core.av_max_radps)
            nxt, rew, term, _trunc, info = core.step(acts)
            for rid, a in acts.items():
                agent.buffer.add(obs[rid], a, rew[rid], nxt[rid], term[rid])
                if info[rid]["decided"]:  # only actions that reached the robot teach the actor
                    obs_list.append(obs[rid])
                    act_list.append(a)
                arrived += int(info[rid]["arrived"])
                steps += 1
            obs = nxt
    if obs_list:
        agent.set_demonstrations(np.stack(obs_list), np.stack(act_list))
    if obs_list and bc_steps > 0:
        x = torch.as_tensor(np.stack(obs_list))
        y = torch.as_tensor(np.stack(act_list))
        opt = torch.optim.Adam(agent.actor.parameters(), lr=1e-3)
        gen = torch.Generator().manual_seed(seed)
        for _ in range(bc_steps):
            idx = torch.randint(0, x.shape[0], (min(agent.config.batch_size, x.shape[0]),), generator=gen)
            loss = torch.nn.functional.mse_loss(agent.actor(x[idx]), y[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        agent.actor_target.load_state_dict(agent.actor.state_dict())
    if len(agent.buffer) >= agent.config.batch_size:
        for _ in range(critic_warmup):
            agent.update(actor=False)
    # the actor acts from now on: no random warm-up after demonstrations
    agent.state.env_steps = max(agent.state.env_steps, agent.config.learning_starts)
    return {"trials": n_trials, "steps": steps, "arrived": arrived, "bc_samples": len(obs_list)}
