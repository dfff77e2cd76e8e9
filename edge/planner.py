"""Scripted planner: A* on the twin's occupancy grid, and pure pursuit along its path.

It is the `oracle` experiment's planner and the base of the retrainer's `LayoutPlanner`
(edge.retrain, the optional replay-buffer warm start). It sees only what the twin knows: the
layout the env was built on and its radio map.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from edge.env import DarwinParallelEnv
from twin.scenario import Box, Point2D, Scenario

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
