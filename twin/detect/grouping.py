"""Step 3: grouping, the kept points of a frame into objects (one `Cluster` each).

A new object starts wherever consecutive rays (columns) are not neighbours, or their points are
farther apart than a gap that grows with the ray spacing (the adaptive breakpoint of Borges &
Aldon); the runs whose boxes nearly touch are then merged (`twin.detect.merge`: a box split by one
dropped ray is one box, and so is a face seen at grazing incidence). Each object carries its
silhouette edges, which the improved box needs.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from twin.detect.merge import _merge_boxes
from twin.detect.params import DetectParams


@dataclass(frozen=True)
class Cluster:
    """The points of one object, in scan order, with what bounds them on either side.

    `edge_lo_rad` / `edge_hi_rad`: direction (world angle) halfway between the first (last) ray on
    the object and its outer neighbour when that neighbour saw something farther or nothing
    (a silhouette edge); NaN when the neighbour was nearer, was map, or was outside the image, so
    the object may continue beyond it.
    `lo_nohit` / `hi_nohit`: that neighbour returned no hit at all (the sensor's range cap).
    """

    points: np.ndarray  # (n, 2)
    index: np.ndarray  # (n,) ray or column indices
    edge_lo_rad: float
    edge_hi_rad: float
    # The outer neighbour returned nothing (the sensor's cap): a silhouette only if the object's face,
    # extended, would have been within range of that ray (box_improved checks it).
    lo_nohit: bool = False
    hi_nohit: bool = False
    max_range_m: float = math.inf


@functools.lru_cache(maxsize=32)
def _gap_factor(step_rad: float, gap_lambda_rad: float) -> float:
    return math.sin(step_rad) / math.sin(max(gap_lambda_rad - step_rad, 1e-3))


def _gap_m(range_m: np.ndarray, step_rad: float, p: DetectParams) -> np.ndarray:
    k = _gap_factor(step_rad, p.gap_lambda_rad)
    return np.minimum(np.maximum(range_m * k + 3.0 * p.noise_m, p.gap_min_m), p.gap_max_m)


def _segment_runs(
    xy: np.ndarray, idx: np.ndarray, ranges: np.ndarray, step_rad: float, p: DetectParams
) -> tuple[list[int], list[int]]:
    """Start/stop positions (into the points xy (2, n)) of runs of neighbouring rays whose points are close.

    Consecutive points split where their slots are not neighbours or they are farther apart than
    `_gap_m` of the larger range. The gap lies in [min(gap_min, gap_max), gap_max], so only the few
    pairs between those two bounds need it; it is computed for them alone, in the same float
    operations as `_gap_m` (the vectorised rule, element by element).
    """
    n = xy.shape[1]
    if n == 0:
        return [], []
    d = np.subtract(xy[:, 1:], xy[:, :-1])
    d *= d
    jump2 = np.add(d[0], d[1])  # dx dx + dy dy
    g_hi = p.gap_max_m
    g_lo = min(p.gap_min_m, g_hi)
    maybe = jump2 > g_lo * g_lo
    maybe |= (idx[1:] - idx[:-1]) != 1
    cuts = []
    for i in maybe.nonzero()[0].tolist():
        j2 = float(jump2[i])
        if j2 > g_hi * g_hi or int(idx[i + 1]) - int(idx[i]) != 1:
            cuts.append(i + 1)
            continue
        r = max(float(ranges[i]), float(ranges[i + 1]))
        gap = min(max(r * _gap_factor(step_rad, p.gap_lambda_rad) + 3.0 * p.noise_m, p.gap_min_m), g_hi)
        if j2 > gap * gap:
            cuts.append(i + 1)
    return [0, *cuts], [*cuts, n]


class _Object(NamedTuple):
    """One object as the detectors use it internally (`Cluster` is its public, copied form)."""

    xy: np.ndarray  # (2, n): x row, y row; may be a view into the frame's kept points
    index: np.ndarray  # (n,)
    edge_lo_rad: float
    edge_hi_rad: float
    lo_nohit: bool
    hi_nohit: bool
    bounds: tuple[float, float, float, float]  # x min, x max, y min, y max of the points
    near_m: float  # distance from the robot to the nearest point


def _clusters(
    xy_all: np.ndarray,
    idx_all: np.ndarray,
    kept: np.ndarray,
    range_all: np.ndarray,
    n_slots: int,
    wrap: bool,
    angle_of,
    step_rad: float,
    p: DetectParams,
    robot_xy: tuple[float, float],
) -> list[_Object]:
    """Group the kept points; `angle_of(i)` gives the world direction of slot i (ray or column).

    xy_all (2, M) / idx_all / range_all are every slot that hit (in slot order), kept are the
    positions (into them) of the points that are neither map nor robot.
    """
    # Integer take, not a boolean mask (a masked gather costs several times more).
    xy, idx, rng = xy_all.take(kept, axis=1), idx_all.take(kept), range_all.take(kept)
    run_idx = idx
    if wrap and idx.shape[0] > 1 and idx[0] == 0 and idx[-1] == n_slots - 1:
        # An object across ray 0: rotate so that the scan starts after the first break.
        jump = np.hypot(xy[0, 0] - xy[0, -1], xy[1, 0] - xy[1, -1])
        if jump <= float(_gap_m(np.array([max(rng[0], rng[-1])]), step_rad, p)[0]):
            breaks = np.flatnonzero(np.diff(idx) != 1)
            if breaks.shape[0]:
                shift = int(breaks[0]) + 1
                order = np.concatenate((np.arange(shift, idx.shape[0]), np.arange(shift)))
                xy, idx, rng, kept = xy[:, order], idx[order], rng[order], kept[order]
                run_idx = np.where(np.arange(idx.shape[0]) >= idx.shape[0] - shift, idx + n_slots, idx)
    starts_l, stops_l = _segment_runs(xy, run_idx, rng, step_rad, p)
    starts = np.array(starts_l, dtype=np.intp)
    # Each run's bounding box and nearest point in a few reductions over all runs at once.
    lows = np.minimum.reduceat(xy, starts, axis=1).tolist()
    highs = np.maximum.reduceat(xy, starts, axis=1).tolist()
    bounds = list(zip(lows[0], highs[0], lows[1], highs[1], strict=True))
    if len(bounds) > 1:
        groups = _merge_boxes(bounds, p.merge_m, 2.0 * p.face_tol_m, p.gap_max_m)
    else:
        groups = [[0]]
    near = None
    out: list[_Object] = []
    n_hits = idx_all.shape[0]
    for g in groups:
        a0, b1 = starts_l[g[0]], stops_l[g[-1]]
        count = b1 - a0 if len(g) == 1 else sum(stops_l[k] - starts_l[k] for k in g)
        if count < p.min_points:
            continue
        if near is None:
            rx, ry = robot_xy
            near = np.minimum.reduceat(np.hypot(xy[0] - rx, xy[1] - ry), starts).tolist()
        if b1 - a0 == count:  # consecutive runs: one slice
            c_xy, c_idx = xy[:, a0:b1], idx[a0:b1]
        else:
            sel = np.concatenate([np.arange(starts_l[k], stops_l[k]) for k in g])
            c_xy, c_idx = xy[:, sel], idx[sel]
        if len(g) == 1:
            box = bounds[g[0]]
            near_m = near[g[0]]
        else:
            box = (
                min(bounds[k][0] for k in g),
                max(bounds[k][1] for k in g),
                min(bounds[k][2] for k in g),
                max(bounds[k][3] for k in g),
            )
            near_m = min(near[k] for k in g)
        # The outer neighbours of the first and last slot: the hits next to them in slot order,
        # if those are the neighbouring slots (else the neighbour returned nothing).
        first, last = int(idx[a0]), int(idx[b1 - 1])
        q_lo, q_hi = int(kept[a0]) - 1, int(kept[b1 - 1]) + 1
        lo = hi = math.nan
        lo_nohit = hi_nohit = False
        if wrap or first > 0:
            outer = first - 1
            if q_lo < 0 and wrap:
                q_lo += n_hits
            if 0 <= q_lo and int(idx_all[q_lo]) == outer % n_slots:
                if float(range_all[q_lo]) > float(rng[a0]) + p.wall_tol_m:
                    lo = 0.5 * (angle_of(first) + angle_of(outer))
            else:
                lo_nohit = True
                lo = 0.5 * (angle_of(first) + angle_of(outer))
        if wrap or last < n_slots - 1:
            outer = last + 1
            if q_hi >= n_hits and wrap:
                q_hi -= n_hits
            if q_hi < n_hits and int(idx_all[q_hi]) == outer % n_slots:
                if float(range_all[q_hi]) > float(rng[b1 - 1]) + p.wall_tol_m:
                    hi = 0.5 * (angle_of(last) + angle_of(outer))
            else:
                hi_nohit = True
                hi = 0.5 * (angle_of(last) + angle_of(outer))
        out.append(_Object(c_xy, c_idx, lo, hi, lo_nohit, hi_nohit, box, near_m))
    return out


def _public(objects: list[_Object], max_range_m: float) -> list[Cluster]:
    return [
        Cluster(
            points=o.xy.T.copy(),
            index=o.index.copy(),
            edge_lo_rad=o.edge_lo_rad,
            edge_hi_rad=o.edge_hi_rad,
            lo_nohit=o.lo_nohit,
            hi_nohit=o.hi_nohit,
            max_range_m=max_range_m,
        )
        for o in objects
    ]
