"""The retraining job's optional planner warm start (`edge.retrain`, step 2): the A* planner
(`edge.planner`) on the detected layout, with more room around boxes and a cost on floor where the
robot's likely AP is in outage (`LayoutPlanner`, `outage_risk`), drives pure pursuit from the
anchors; its transitions go into the learner's replay buffer (`planner_warm_start`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from edge.retrain_job import _free, _StallWatch, _trip
from twin.scenario import Box, Point2D, Pose2D

if TYPE_CHECKING:
    from edge.retrain import RetrainSettings


def planner_warm_start(
    core: Any,
    learner: Any,
    rid: str,
    anchors: list[Pose2D],
    target: Point2D,
    settings: RetrainSettings,
    rng: np.random.Generator,
    seed: int,
) -> dict[str, float]:
    """The A* planner on the detected layout drives pure pursuit from the anchors (and jittered
    copies) to the target; every transition goes into the learner's replay buffer (a warm start:
    the critic sees a way around the change; the actor is still trained only by RL)."""
    from edge.planner import pursuit_command
    from edge.policy import encode_action

    planner = LayoutPlanner(core, settings)
    rb = learner.model.replay_buffer
    scale = learner.cfg.reward_scale
    starts = list(anchors)
    for a in anchors:
        for _ in range(max(settings.planner_demos - 1, 0)):
            p = Pose2D(
                a.x_m + rng.uniform(-settings.jitter_m, settings.jitter_m),
                a.y_m + rng.uniform(-settings.jitter_m, settings.jitter_m),
                a.yaw_rad + rng.uniform(-settings.jitter_yaw_rad, settings.jitter_yaw_rad),
            )
            if _free(core, p, 0.2):
                starts.append(p)
    demos = arrived = added = 0
    for k, s in enumerate(starts):
        path = planner.plan(s, target)
        if path is None:
            continue
        obs, _ = core.reset(seed=seed + k, options=_trip(rid, s, target))
        idx = 0
        info: dict[str, Any] = {}
        watch = _StallWatch(rid, target)
        while core.agents and not watch.stop.is_set() and added < rb.buffer_size - 1:
            r = core.robot(rid)
            p = r.odom_pose  # as the edge would: the planner drives on odometry
            lv, av, idx = pursuit_command(
                path, idx, p.x_m, p.y_m, p.yaw_rad, core.lv_max_mps, core.av_max_radps
            )
            a = encode_action(
                lv, av, int(np.argmax(r.snr_db)), core.n_aps, core.lv_max_mps, core.av_max_radps
            )
            a = a.astype(np.float32)
            nxt, rew, term, trunc, info = core.step({rid: a})
            rb.add(
                obs[rid][None],
                nxt[rid][None],
                a[None],
                np.array([rew[rid] * scale], dtype=np.float32),
                np.array([term[rid] or trunc[rid]]),
                [{"TimeLimit.truncated": bool(trunc[rid] and not term[rid])}],
            )
            added += 1
            watch(info)
            obs = nxt
        demos += 1
        arrived += int(bool(info) and info[rid]["arrived"])
    return {"demo_trials": float(demos), "demo_arrived": float(arrived), "demo_transitions": float(added)}


MAX_PLAN_CELLS = 20_000  # the demonstration planner's grid, at most (S2 at 5 cm: 6,000)


class LayoutPlanner:
    """`edge.training`'s A* on the detected layout, with more room around boxes and a cost on floor
    where the robot's likely AP is in outage (module docstring, step 2)."""

    def __init__(self, core: Any, settings: RetrainSettings):
        from edge.planner import GRID_CELL_M, occupancy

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
        from edge.planner import astar, nearest_free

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
