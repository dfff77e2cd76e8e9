"""The twin instance D_t (Sec. 4.2): obstacles tracked across ticks and across robots.

Module 1 gives per-frame detections; the twin keeps ONE record per obstacle (storage O(O), Sec. 4.2),
not one per frame. Every tick, `update` folds all robots' detections into the previous instance:

- association: a detection belongs to the track it overlaps most (IoU >= `assoc_iou_min`, or
  centres closer than `assoc_dist_m`); several detections of one track in a tick (several robots,
  or laser and camera) are averaged first; a camera detection cut by the image border (`partial`)
  only confirms presence (confidence, last-seen tick) and never starts a track;
- merge: the track moves toward the (averaged) detection by a gain g = max(`gain`, 1 - confidence)
  (confidence-weighted: a tentative track follows its detections, a confirmed one smooths noise);
- confidence: + `hit_confidence` per tick with a detection (capped at 1); a new track starts at
  `hit_confidence` and is *confirmed* (part of D_t for similarity and training) at
  `confirm_confidence`, i.e. after two detections by default, so a one-frame ghost never triggers;
- decay: a track loses `miss_confidence` only on evidence that it is gone: in a laser frame,
  at least `min_pass_rays` rays crossed the track's core (its box shrunk by `pass_margin_m`)
  without hitting anything before it. Not being looked at is not evidence: an obstacle out of every
  robot's view keeps its record and its last-seen tick. A track at confidence <= 0 vanishes, so a
  removed confirmed obstacle is gone after three frames that look through it (1 / 0.34).

API for the edge (stable):
- `observe(instance, frames, tick, static_map) -> (TwinInstance, detections)`: Module 1 on every
  robot frame of one tick (`RobotFrame`: pose, laser, optional camera), other robots masked out by
  their poses, then `update`. `static_map` is `twin.detect.StaticMap(walls_array(map.all_walls()))`,
  built once.
- `update(instance, detections, tick, views=...)`: the same from detections you made yourself.
- `TwinInstance.confirmed()` is D_t for Module 2: `twin.similarity.Trigger.update(instance)`.
- Storage is one `TrackedObstacle` per obstacle (O(O)): id, box, confidence, first/last-seen tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from twin.detect import Detection, DetectParams, Method, StaticMap, detect_frame
from twin.scenario import Box
from twin.sensors import LASER_RAYS
from twin.similarity import box_array, iou_matrix

_LASER_STEP_RAD = 2.0 * math.pi / LASER_RAYS


@dataclass(frozen=True)
class TrackerParams:
    assoc_iou_min: float = 0.05  # a 20 cm move keeps IoU ~0.5 with the old box: still the same shelf
    assoc_dist_m: float = 0.35  # ... and centres this close match even when boxes barely overlap
    gain: float = 0.5  # smoothing of a confirmed track: halves noise variance, 97 % of a move in 5 ticks
    hit_confidence: float = 0.34
    miss_confidence: float = 0.34
    confirm_confidence: float = 0.5
    pass_margin_m: float = 0.1  # rays must cross this deep inside a track to count against it
    min_pass_rays: int = 2
    id_prefix: str = "T"


@dataclass(frozen=True)
class TrackedObstacle:
    id: str
    cx_m: float
    cy_m: float
    w_m: float
    h_m: float
    confidence: float
    first_seen_tick: int
    last_seen_tick: int
    hits: int
    source: str  # the sensor of the latest detection merged


@dataclass(frozen=True)
class LaserView:
    """One robot's laser frame, used as free-space evidence (which rays passed where)."""

    x_m: float
    y_m: float
    yaw_rad: float
    ranges_m: np.ndarray  # (360,), ray k at yaw + k degrees


@dataclass(frozen=True)
class TwinInstance:
    """D_t: every tracked obstacle (tentative ones too) and the id counter."""

    tick: int = -1
    tracks: tuple[TrackedObstacle, ...] = ()
    next_id: int = 1

    def confirmed(self, min_confidence: float | None = None) -> tuple[TrackedObstacle, ...]:
        """The obstacles of D_t proper: confirmed tracks (what Module 2 compares)."""
        thr = TrackerParams().confirm_confidence if min_confidence is None else min_confidence
        return tuple(t for t in self.tracks if t.confidence >= thr)

    def as_boxes(self, *, height_m: float = 0.88, min_confidence: float | None = None) -> tuple[Box, ...]:
        """Confirmed obstacles as scenario boxes with stable ids, for training on the detected layout."""
        return tuple(
            Box(t.id, t.cx_m, t.cy_m, max(t.w_m, 0.01), max(t.h_m, 0.01), height_m)
            for t in self.confirmed(min_confidence)
        )


def _core_half_extents(b: np.ndarray, p: TrackerParams) -> tuple[np.ndarray, np.ndarray]:
    """Half extents of each track's core (its box shrunk by `pass_margin_m`, at most a quarter)."""
    shrink = np.minimum(p.pass_margin_m, 0.25 * np.minimum(b[:, 2], b[:, 3]))
    return b[:, 2] / 2 - shrink, b[:, 3] / 2 - shrink


def _pass_through_counts(tracks: Sequence[TrackedObstacle], view: LaserView, p: TrackerParams) -> np.ndarray:
    """Per track: rays of `view` that crossed its core and hit nothing before entering it (slab test)."""
    if not tracks:
        return np.zeros(0, dtype=np.int64)
    b = box_array(tracks)
    hx, hy = _core_half_extents(b, p)
    counts = _crossing_counts(b, hx, hy, view, *_ray_directions(view))
    return np.where((hx > 0) & (hy > 0), counts, 0)


def _ray_directions(view: LaserView) -> tuple[np.ndarray, np.ndarray]:
    ang = view.yaw_rad + np.arange(LASER_RAYS) * _LASER_STEP_RAD
    return np.cos(ang), np.sin(ang)


def _crossing_counts(
    b: np.ndarray, hx: np.ndarray, hy: np.ndarray, view: LaserView, dx: np.ndarray, dy: np.ndarray
) -> np.ndarray:
    """The slab test of `_pass_through_counts` on the rows of `b` (any subset: element by element,
    so a row's count does not depend on which other rows are computed with it)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x = np.where(np.abs(dx) > 1e-12, 1.0 / dx, np.inf)
        inv_y = np.where(np.abs(dy) > 1e-12, 1.0 / dy, np.inf)
        tx1 = (b[:, None, 0] - hx[:, None] - view.x_m) * inv_x[None, :]
        tx2 = (b[:, None, 0] + hx[:, None] - view.x_m) * inv_x[None, :]
        ty1 = (b[:, None, 1] - hy[:, None] - view.y_m) * inv_y[None, :]
        ty2 = (b[:, None, 1] + hy[:, None] - view.y_m) * inv_y[None, :]
    tx1, tx2 = np.nan_to_num(tx1, nan=-np.inf), np.nan_to_num(tx2, nan=np.inf)
    ty1, ty2 = np.nan_to_num(ty1, nan=-np.inf), np.nan_to_num(ty2, nan=np.inf)
    t_in = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
    t_out = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    ranges = np.asarray(view.ranges_m, dtype=np.float64)[None, :]
    crossed = (t_out > t_in) & (t_in > 0.0) & (ranges > t_in)
    return np.count_nonzero(crossed, axis=1)


def _free_space_evidence(
    tracks: Sequence[TrackedObstacle], candidates: Sequence[int], views: Sequence[LaserView], p: TrackerParams
) -> set[int]:
    """The candidate tracks that some view looked through (>= `min_pass_rays` rays crossed the
    core with nothing hit before it): exactly `_pass_through_counts(...)[i] >= min_pass_rays` for
    some view, computed only where it can be true.

    Only tracks without a detection this tick need the evidence, and most of them are far from
    every robot (warehouse: 40 shelves, 16 robots, a 3.5 m laser). A ray enters the core at
    t_in >= its distance from the robot, and counts only if its range exceeds t_in, so a core
    farther than the view's longest range cannot count (a 1e-6 relative margin covers rounding; a
    NaN range disables the cut). A track with evidence from one view is not tested again."""
    found: set[int] = set()
    if not candidates or not views:
        return found
    idx = np.asarray(candidates, dtype=np.int64)
    b = box_array([tracks[i] for i in candidates])
    hx, hy = _core_half_extents(b, p)
    open_ = (hx > 0) & (hy > 0)  # a core shrunk to nothing counts no ray
    for view in views:
        ranges = np.asarray(view.ranges_m, dtype=np.float64)
        reach_m = float(np.max(ranges)) * (1.0 + 1e-6) + 1e-6 if ranges.size else -1.0
        gap_x = np.maximum(np.abs(b[:, 0] - view.x_m) - hx, 0.0)
        gap_y = np.maximum(np.abs(b[:, 1] - view.y_m) - hy, 0.0)
        near = open_ & ~(np.hypot(gap_x, gap_y) > reach_m)
        rows = np.flatnonzero(near)
        if rows.size == 0:
            continue
        counts = _crossing_counts(b[rows], hx[rows], hy[rows], view, *_ray_directions(view))
        hit = rows[counts >= p.min_pass_rays]
        if hit.size:
            found.update(idx[hit].tolist())
            open_[hit] = False
    return found


def update(
    instance: TwinInstance,
    detections: Sequence[Detection],
    tick: int,
    *,
    views: Sequence[LaserView] = (),
    params: TrackerParams | None = None,
) -> TwinInstance:
    """Fold one tick's detections (all robots) and laser views into D_{t-1}, giving D_t."""
    p = params or TrackerParams()
    tracks = list(instance.tracks)
    dets = list(detections)
    assigned: dict[int, list[int]] = {}
    absorbed: set[int] = set()
    seen_only: set[int] = set()
    db = box_array(dets)
    if tracks and dets:
        tb = box_array(tracks)
        ious = iou_matrix(tb, db)
        dist = np.hypot(tb[:, None, 0] - db[None, :, 0], tb[:, None, 1] - db[None, :, 1])
        score = np.where((ious >= p.assoc_iou_min) | (dist <= p.assoc_dist_m), ious + 1e-3 / (1 + dist), -1.0)
        # Greedy best-first: each detection to its best track; a track may take several detections.
        best = np.argmax(score, axis=0)  # the first best, as a per-column argmax
        matched = score[best, np.arange(len(dets))] >= 0.0
        for j, i in zip(np.flatnonzero(matched).tolist(), best[matched].tolist(), strict=True):
            absorbed.add(j)
            if dets[j].partial:
                seen_only.add(i)  # cut by the image border: presence, not shape
            else:
                assigned.setdefault(i, []).append(j)
    out: list[TrackedObstacle] = []
    unseen = [i for i in range(len(tracks)) if i not in assigned and i not in seen_only]
    looked_through = _free_space_evidence(tracks, unseen, views, p)
    for i, t in enumerate(tracks):
        if i in assigned:
            js = assigned[i]
            # the mean of the rows box_array would build, in the same order (one row: itself)
            m = db[js[0]] if len(js) == 1 else db[js].mean(axis=0)
            g = max(p.gain, 1.0 - t.confidence)
            out.append(
                replace(
                    t,
                    cx_m=t.cx_m + g * (m[0] - t.cx_m),
                    cy_m=t.cy_m + g * (m[1] - t.cy_m),
                    w_m=t.w_m + g * (m[2] - t.w_m),
                    h_m=t.h_m + g * (m[3] - t.h_m),
                    confidence=min(1.0, t.confidence + p.hit_confidence),
                    last_seen_tick=tick,
                    hits=t.hits + 1,
                    source=dets[js[-1]].source,
                )
            )
            continue
        if i in seen_only:
            conf = min(1.0, t.confidence + p.hit_confidence)
            out.append(replace(t, confidence=conf, last_seen_tick=tick, hits=t.hits + 1))
            continue
        if i not in looked_through:
            out.append(t)
            continue
        conf = t.confidence - p.miss_confidence
        if conf > 1e-9:
            out.append(replace(t, confidence=conf))
    next_id = instance.next_id
    # New tracks: unassociated detections, one per group of mutually overlapping detections.
    fresh: list[list[int]] = []
    # a partial view never starts a track: its box is only a lower bound
    starters = [j for j, d in enumerate(dets) if j not in absorbed and not d.partial]
    # IoU of every pair of starters at once: iou_matrix works element by element, so each entry
    # is the value a 1 x 1 call on the pair gives
    pair_iou = iou_matrix(db[starters], db[starters]) if len(starters) > 1 else None
    firsts: list[int] = []  # each group's first starter, as an index into `starters`
    for k, j in enumerate(starters):
        d = dets[j]
        for group, f in zip(fresh, firsts, strict=True):
            first = dets[group[0]]
            if (
                pair_iou[f, k] >= p.assoc_iou_min
                or math.hypot(first.cx_m - d.cx_m, first.cy_m - d.cy_m) <= p.assoc_dist_m
            ):
                group.append(j)
                break
        else:
            fresh.append([j])
            firsts.append(k)
    for group in fresh:
        m = db[group].mean(axis=0)
        out.append(
            TrackedObstacle(
                id=f"{p.id_prefix}{next_id}",
                cx_m=float(m[0]),
                cy_m=float(m[1]),
                w_m=float(m[2]),
                h_m=float(m[3]),
                confidence=min(1.0, p.hit_confidence),
                first_seen_tick=tick,
                last_seen_tick=tick,
                hits=1,
                source=dets[group[-1]].source,
            )
        )
        next_id += 1
    return TwinInstance(tick=tick, tracks=tuple(out), next_id=next_id)


@dataclass(frozen=True)
class RobotFrame:
    """One robot's sensor frame as the edge receives it (pose from odometry, as the robot reports it)."""

    robot_id: str
    x_m: float
    y_m: float
    yaw_rad: float
    laser_m: np.ndarray  # (360,), ray k at yaw + k degrees CCW, 3.5 = no hit
    camera_m: np.ndarray | None = None  # (W,) z-depths left to right, 100 = no hit


def observe(
    instance: TwinInstance,
    frames: Sequence[RobotFrame],
    tick: int,
    static_map: np.ndarray | StaticMap,
    *,
    method: Method = "improved",
    detect_params: DetectParams | None = None,
    params: TrackerParams | None = None,
    robot_radius_m: float = 0.105,
) -> tuple[TwinInstance, list[Detection]]:
    """Module 1 for one tick: detect in every robot's frame, fold the detections into D_{t-1}.

    Each robot's frame is cleaned of the other robots (circles of `robot_radius_m` at their reported
    poses, Sec. 4.1: robots are not obstacles of the twin); every laser frame also serves as
    free-space evidence for removed obstacles. Raises ValueError naming the robot on a bad frame.
    """
    sm = StaticMap.of(static_map)
    dets: list[Detection] = []
    views: list[LaserView] = []
    poses = np.array([[f.x_m, f.y_m, robot_radius_m] for f in frames], dtype=np.float64).reshape(-1, 3)
    for i, f in enumerate(frames):
        others = np.delete(poses, i, axis=0) if poses.shape[0] > 1 else None
        try:
            found = detect_frame(
                f.x_m,
                f.y_m,
                f.yaw_rad,
                f.laser_m,
                f.camera_m,
                sm,
                method=method,
                params=detect_params,
                exclude_circles=others,
            )
        except ValueError as exc:
            raise ValueError(f"robot {f.robot_id!r} frame at tick {tick}: {exc}") from None
        dets.extend(found)
        views.append(LaserView(f.x_m, f.y_m, f.yaw_rad, np.asarray(f.laser_m, dtype=np.float64)))
    return update(instance, dets, tick, views=views, params=params), dets
