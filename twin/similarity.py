"""Module 2 of DARWIN's edge: IoU (Eq. 13), twin-instance similarity S (Eq. 5) and the trigger.

Boxes are axis-aligned (the shelves stand square to the walls, Fig. 7) and anything with
`cx_m, cy_m, w_m, h_m` (w along x, h along y) will do: `twin.scenario.Box`, `twin.detect.Detection`
and `twin.twin_instance.TrackedObstacle` all qualify. Instances are matched obstacle by obstacle
through their `id`; the tracker (`twin.twin_instance`) keeps ids stable across ticks.

Reading of Eq. 5. The paper writes S as "summed intersection over summed union, divided by the number
of obstacles". Taken typographically, (sum_o I_o / sum_o U_o) / O equals 1/O for two identical
instances, so a fixed tolerance would mean something different for every O; that cannot be what a
similarity compared against a tolerance intends. We therefore read the division by O as the mean
of the per-obstacle ratios, S = (1/O) sum_o I_o / U_o (`form="mean"`, the default), which is 1 for
identical instances and loses 1/O for every obstacle that appears or vanishes. The area-weighted
ratio of sums (`form="pooled"`) and the typographic reading (`form="literal"`) are available for
comparison. In every form:
- O counts the union of the ids of both instances;
- an obstacle that appears or vanishes has zero intersection and its own area as its union;
- S of two empty instances is 1 (nothing changed).

API for the edge (stable): `trigger = Trigger(tolerance)`; every tick `event = trigger.update(D_t)`
with the `twin.twin_instance.TwinInstance` of that tick; `event` is None or a `TriggerEvent` with
`tick`, `similarity` (the S that fired), `s_previous`, `s_reference` and what changed (`appeared`,
`vanished`, `moved` obstacle ids). `trigger.rebase(D)` once a retrain on instance D is deployed.
`iou(a, b)` (Eq. 13) and `similarity(old, new)` (Eq. 5) take any boxes with `cx_m, cy_m, w_m, h_m`
(and `id` for similarity).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

SimilarityForm = Literal["mean", "pooled", "literal"]


class BoxLike(Protocol):
    @property
    def cx_m(self) -> float: ...
    @property
    def cy_m(self) -> float: ...
    @property
    def w_m(self) -> float: ...
    @property
    def h_m(self) -> float: ...


class IdBoxLike(BoxLike, Protocol):
    @property
    def id(self) -> str: ...


class InstanceLike(Protocol):
    @property
    def tick(self) -> int: ...
    def confirmed(self) -> Sequence[IdBoxLike]: ...


def box_array(boxes: Iterable[BoxLike]) -> np.ndarray:
    """(n, 4) array [cx, cy, w, h] of boxes, in order."""
    rows = [(b.cx_m, b.cy_m, b.w_m, b.h_m) for b in boxes]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def intersection_area_m2(a: BoxLike, b: BoxLike) -> float:
    dx = min(a.cx_m + a.w_m / 2, b.cx_m + b.w_m / 2) - max(a.cx_m - a.w_m / 2, b.cx_m - b.w_m / 2)
    dy = min(a.cy_m + a.h_m / 2, b.cy_m + b.h_m / 2) - max(a.cy_m - a.h_m / 2, b.cy_m - b.h_m / 2)
    return max(dx, 0.0) * max(dy, 0.0)


def iou(a: BoxLike, b: BoxLike) -> float:
    """Eq. 13: area of the intersection over area of the union of two axis-aligned boxes.

    Two degenerate (zero-area) boxes have IoU 1 if they are the same box and 0 otherwise, so that
    the value is always defined and in [0, 1].
    """
    inter = intersection_area_m2(a, b)
    union = a.w_m * a.h_m + b.w_m * b.h_m - inter
    if union <= 0.0:
        same = (a.cx_m, a.cy_m, a.w_m, a.h_m) == (b.cx_m, b.cy_m, b.w_m, b.h_m)
        return 1.0 if same else 0.0
    return inter / union


def iou_matrix(a_xywh: np.ndarray, b_xywh: np.ndarray) -> np.ndarray:
    """Eq. 13 for every pair: (n, 4) and (m, 4) [cx, cy, w, h] arrays -> (n, m) IoU."""
    a = np.asarray(a_xywh, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b_xywh, dtype=np.float64).reshape(-1, 4)
    ax0, ax1 = a[:, 0] - a[:, 2] / 2, a[:, 0] + a[:, 2] / 2
    ay0, ay1 = a[:, 1] - a[:, 3] / 2, a[:, 1] + a[:, 3] / 2
    bx0, bx1 = b[:, 0] - b[:, 2] / 2, b[:, 0] + b[:, 2] / 2
    by0, by1 = b[:, 1] - b[:, 3] / 2, b[:, 1] + b[:, 3] / 2
    dx = np.minimum(ax1[:, None], bx1[None, :]) - np.maximum(ax0[:, None], bx0[None, :])
    dy = np.minimum(ay1[:, None], by1[None, :]) - np.maximum(ay0[:, None], by0[None, :])
    inter = np.clip(dx, 0.0, None) * np.clip(dy, 0.0, None)
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(union > 0.0, inter / np.where(union > 0.0, union, 1.0), 0.0)
    return out


@dataclass(frozen=True)
class ObstacleChange:
    """Per-obstacle terms of Eq. 5 between an old and a new instance."""

    id: str
    intersection_m2: float
    union_m2: float
    kind: Literal["kept", "appeared", "vanished"]

    @property
    def iou(self) -> float:
        return self.intersection_m2 / self.union_m2 if self.union_m2 > 0.0 else 1.0


def compare(old: Sequence[IdBoxLike], new: Sequence[IdBoxLike]) -> tuple[ObstacleChange, ...]:
    """The per-obstacle intersection and union of Eq. 5, matched by id, sorted by id."""
    old_by_id = {o.id: o for o in old}
    new_by_id = {o.id: o for o in new}
    if len(old_by_id) != len(old) or len(new_by_id) != len(new):
        raise ValueError("obstacle ids must be unique within an instance")
    out: list[ObstacleChange] = []
    for oid in sorted(old_by_id.keys() | new_by_id.keys()):
        a, b = old_by_id.get(oid), new_by_id.get(oid)
        if a is not None and b is not None:
            inter = intersection_area_m2(a, b)
            union = a.w_m * a.h_m + b.w_m * b.h_m - inter
            out.append(ObstacleChange(oid, inter, union, "kept"))
        elif b is not None:  # appeared: zero intersection, its own area is the union
            out.append(ObstacleChange(oid, 0.0, b.w_m * b.h_m, "appeared"))
        else:
            assert a is not None
            out.append(ObstacleChange(oid, 0.0, a.w_m * a.h_m, "vanished"))
    return tuple(out)


def similarity_from_changes(changes: Sequence[ObstacleChange], form: SimilarityForm = "mean") -> float:
    if not changes:
        return 1.0  # two empty instances: nothing changed
    if form == "mean":
        return float(sum(c.iou for c in changes) / len(changes))
    inter = sum(c.intersection_m2 for c in changes)
    union = sum(c.union_m2 for c in changes)
    pooled = inter / union if union > 0.0 else 1.0
    if form == "pooled":
        return pooled
    if form == "literal":
        return pooled / len(changes)
    raise ValueError(f"unknown similarity form {form!r}; allowed: mean, pooled, literal")


def similarity(old: Sequence[IdBoxLike], new: Sequence[IdBoxLike], form: SimilarityForm = "mean") -> float:
    """Eq. 5: similarity S of two twin instances (see the module docstring for the reading)."""
    return similarity_from_changes(compare(old, new), form)


# ---------------------------------------------------------------------------------------------
# Module 2: the policy-update trigger.

# Default tolerance, measured on S2 by `darwin experiment fig9 --part trigger` (docs/detection.md):
# the lowest S over 10,000 noisy static steps was 0.936, the highest S a 20 cm move left within 5
# ticks 0.798 (1000 trials); 0.86 sits halfway. S is a mean over O obstacles, so with many obstacles
# one move moves S by ~1/O: calibrate per layout, or use `per_obstacle_iou`.
DEFAULT_TOLERANCE = 0.86
# Per-obstacle guard, measured the same way: the worst single-shelf IoU against the reference was
# 0.881 in the static run and at most 0.604 after a 20 cm move; 0.75 leaves 0.13 and 0.15 of margin. It does not
# depend on O, so it carries to layouts with many obstacles (where S alone dilutes one move).
DEFAULT_PER_OBSTACLE_IOU: float | None = 0.75
# An obstacle counts as "moved" in an event when its IoU against the compared instance is below this.
DEFAULT_MOVED_IOU = 0.9


@dataclass(frozen=True)
class TriggerEvent:
    """A policy update was triggered at `tick`.

    `against` says which comparison fired: "previous" (S between consecutive instances) or
    "reference" (S between D_t and the instance the current policy was trained on).
    """

    tick: int
    similarity: float
    against: Literal["previous", "reference"]
    s_previous: float
    s_reference: float
    appeared: tuple[str, ...]
    vanished: tuple[str, ...]
    moved: tuple[str, ...]


def _changes_summary(
    changes: Sequence[ObstacleChange], moved_iou: float
) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    appeared = tuple(c.id for c in changes if c.kind == "appeared")
    vanished = tuple(c.id for c in changes if c.kind == "vanished")
    moved = tuple(c.id for c in changes if c.kind == "kept" and c.iou < moved_iou)
    return appeared, vanished, moved


def _checked_floor(floor: Sequence[float] | None) -> tuple[float, float, float, float] | None:
    """`floor` as (x_min_m, x_max_m, y_min_m, y_max_m) floats, or a ValueError naming it."""
    if floor is None:
        return None
    try:
        x0, x1, y0, y1 = (float(v) for v in floor)
    except (TypeError, ValueError):
        raise ValueError(f"floor {floor!r} must be (x_min_m, x_max_m, y_min_m, y_max_m)") from None
    if not all(map(math.isfinite, (x0, x1, y0, y1))) or not (x0 < x1 and y0 < y1):
        raise ValueError(f"floor {floor!r} must be finite with x_min_m < x_max_m and y_min_m < y_max_m")
    return x0, x1, y0, y1


class Trigger:
    """Module 2 (Sec. 4.2): start a policy update when the twin changed by more than a tolerance.

    Two comparisons run every tick:
    - S(D_{t-1}, D_t), the paper's consecutive comparison: catches abrupt changes at once;
    - S(D_ref, D_t), against the instance the current policy was trained on: a slow drift (an
      obstacle pushed 1 cm per tick, or the tracker's smoothing spreading a move over several
      ticks) never shows in consecutive instances but accumulates here, so it cannot escape.
    The trigger fires when either falls below `tolerance`. On firing, D_t becomes the new reference
    (the update trains on D_t); `rebase` sets it explicitly, e.g. when a retrain finishes on a
    different instance. With `per_obstacle_iou` set it also fires when any one obstacle's IoU against
    the reference falls below it (appearing and vanishing count as 0): S is a mean over O obstacles,
    so in a 40-shelf warehouse one 20 cm move lowers S by only ~1/80 and a tolerance calibrated on
    S2's two shelves would never see it. `settle_ticks`: the first instances fed only set the
    reference (the edge starts with an empty twin; without it the first confirmed tracks would be
    reported as appeared). Instances are compared by tracker id: rebase with twin instances, never
    with scenario boxes (their ids differ, so everything would count as appeared and vanished). After a firing the trigger stays quiet for `cooldown_ticks` so that one
    change spread over a few ticks raises one event, not several.

    `floor` = (x_min_m, x_max_m, y_min_m, y_max_m), the map's outer rectangle (known in advance,
    Sec. 4.1): Module 2 then compares only the obstacles whose centre lies inside it, and the
    reference holds only those. Rule and reason (without it Module 2 re-fired for one move): every
    obstacle of a layout lies wholly inside the floor (`twin.layout` refuses anything else) and no
    sensor sees through the outer walls, so a track centred outside the floor is never a layout
    change. It is a piece of outer wall that Module 1 registered off the wall because the robot's
    odometry heading has drifted (the gyro bias turns it `odom_yaw_drift_radps` per second even
    at rest, twin.odometry): after ~35 s of a robot turning in front of a moved shelf on S2 the
    far walls' points lie more than `wall_tol_m` off the map, they are boxed as a shelf beyond
    the wall, and each such ghost appearing (or changing shape) fired the trigger again (3 extra
    triggers for one move in the e2e (c) run, 6 in another). Off-floor tracks stay in the twin
    (they do no harm to training: no robot reaches them); Module 2 just does not see them.

    `follow_in_cooldown` (the edge sets it): during the cooldown after a firing, the obstacles
    near what changed (within `settle_m` of the changed boxes, before or after) are followed:
    the reference and the previous instance take their boxes from D_t, so the rest of the same
    change does not fire again; a change anywhere else fires at once, cooldown or not. Without it
    a move of 0.2-0.5 m fired twice: once when seen, and again right after the cooldown, because
    the tracker had folded in only half of the move when the reference was taken (gain 0.5 a
    tick) and the rest then left the per-obstacle IoU against it below the guard; and a move
    whose new box is a new track fired for the old track vanishing a few ticks after the new
    one appeared (docs/detection.md, "Long runs").
    """

    def __init__(
        self,
        tolerance: float = DEFAULT_TOLERANCE,
        *,
        form: SimilarityForm = "mean",
        moved_iou: float = DEFAULT_MOVED_IOU,
        cooldown_ticks: int = 0,
        reference: Sequence[IdBoxLike] | None = None,
        per_obstacle_iou: float | None = DEFAULT_PER_OBSTACLE_IOU,
        settle_ticks: int = 0,
        floor: tuple[float, float, float, float] | None = None,
        follow_in_cooldown: bool = False,
        settle_m: float = 1.0,
    ):
        if not 0.0 <= tolerance <= 1.0 or math.isnan(tolerance):
            raise ValueError(f"tolerance {tolerance!r} outside [0, 1]")
        if cooldown_ticks < 0:
            raise ValueError(f"cooldown_ticks {cooldown_ticks!r} must be >= 0")
        if per_obstacle_iou is not None and not 0.0 <= per_obstacle_iou <= 1.0:
            raise ValueError(f"per_obstacle_iou {per_obstacle_iou!r} outside [0, 1]")
        if settle_ticks < 0:
            raise ValueError(f"settle_ticks {settle_ticks!r} must be >= 0")
        self.floor = _checked_floor(floor)
        self.follow_in_cooldown = bool(follow_in_cooldown)
        self.settle_m = float(settle_m)
        self._settle_boxes: list[tuple[float, float, float, float]] = []  # what the firing changed
        self.off_floor_ignored = 0  # confirmed tracks left out of Module 2 because off the floor
        self.per_obstacle_iou = per_obstacle_iou
        self.settle_ticks = int(settle_ticks)
        self.fed = 0  # instances seen so far
        self.tolerance = float(tolerance)
        self.form: SimilarityForm = form
        self.moved_iou = float(moved_iou)
        self.cooldown_ticks = int(cooldown_ticks)
        self.reference: tuple[IdBoxLike, ...] | None = None if reference is None else self.on_floor(reference)
        self.previous: tuple[IdBoxLike, ...] | None = None
        self.quiet_until_tick: int | None = None
        self.last_s_previous = 1.0
        self.last_s_reference = 1.0
        self.last_worst_iou = 1.0  # lowest per-obstacle IoU against the reference (appear/vanish: 0)

    def end_cooldown(self) -> None:
        """Forget the last firing's cooldown (the edge calls it after a firing that only rebased
        the reference while the twin was being built: nothing to settle)."""
        self.quiet_until_tick = None
        self._settle_boxes = []

    def rebase(self, reference: Sequence[IdBoxLike]) -> None:
        """The policy now in use was trained on `reference` (its obstacles on the floor)."""
        self.reference = self.on_floor(reference)

    def update(self, instance: InstanceLike) -> TriggerEvent | None:
        """Feed the twin instance D_t (`twin.twin_instance.TwinInstance`): its confirmed obstacles."""
        return self.step(instance.tick, instance.confirmed())

    def on_floor(self, instance: Sequence[IdBoxLike]) -> tuple[IdBoxLike, ...]:
        """The obstacles of `instance` that can be part of the layout: with `floor` set, those whose
        centre lies inside it (see the class docstring); all of them without."""
        if self.floor is None:
            return tuple(instance)
        x0, x1, y0, y1 = self.floor
        return tuple(o for o in instance if x0 < o.cx_m < x1 and y0 < o.cy_m < y1)

    def _settle(self, inst: Sequence[IdBoxLike], current: Sequence[IdBoxLike]) -> tuple[IdBoxLike, ...]:
        """`inst` with the obstacles near the last firing's change taken from `current` (those of
        `inst` near it dropped, those of `current` near it added). The region is what the firing
        changed, before and after; it does not grow (a chain of neighbours would swallow a floor)."""

        def near(o: IdBoxLike) -> bool:
            for cx, cy, hw, hh in self._settle_boxes:
                gx = max(abs(o.cx_m - cx) - hw - o.w_m / 2, 0.0)
                gy = max(abs(o.cy_m - cy) - hh - o.h_m / 2, 0.0)
                if gx * gx + gy * gy <= self.settle_m * self.settle_m:
                    return True
            return False

        taken = [o for o in current if near(o)]
        ids = {o.id for o in taken}
        return tuple(o for o in inst if o.id not in ids and not near(o)) + tuple(taken)

    def step(self, tick: int, instance: Sequence[IdBoxLike]) -> TriggerEvent | None:
        """Feed D_t; returns an event when a policy update should start."""
        current = self.on_floor(instance)
        self.off_floor_ignored = len(instance) - len(current)
        self.fed += 1
        if self.fed <= self.settle_ticks:
            # The twin is still being built (tracks confirm after two detections): follow it quietly.
            self.reference = self.previous = current
            return None
        if self.reference is None:
            self.reference = current  # the first instance is what the initial policy sees
        prev = current if self.previous is None else self.previous
        quiet = self.quiet_until_tick is not None and tick < self.quiet_until_tick
        if quiet and self.follow_in_cooldown:
            self.reference, prev = self._settle(self.reference, current), self._settle(prev, current)
        ch_prev = compare(prev, current)
        ch_ref = compare(self.reference, current)
        s_prev = similarity_from_changes(ch_prev, self.form)
        s_ref = similarity_from_changes(ch_ref, self.form)
        self.previous = current
        self.last_s_previous, self.last_s_reference = s_prev, s_ref
        worst = min((c.iou if c.kind == "kept" else 0.0 for c in ch_ref), default=1.0)
        self.last_worst_iou = worst
        if quiet and not self.follow_in_cooldown:
            return None
        guard = self.per_obstacle_iou is not None and worst < self.per_obstacle_iou
        if min(s_prev, s_ref) >= self.tolerance and not guard:
            return None
        against: Literal["previous", "reference"] = "reference" if s_ref <= s_prev or guard else "previous"
        appeared, vanished, moved = _changes_summary(
            ch_ref if against == "reference" else ch_prev, self.moved_iou
        )
        if self.follow_in_cooldown:
            changed = {c.id for c in (*ch_ref, *ch_prev) if c.kind != "kept" or c.iou < self.moved_iou}
            boxes = [o for o in (*self.reference, *prev, *current) if o.id in changed]
            if not quiet:
                self._settle_boxes = []
            self._settle_boxes += [(o.cx_m, o.cy_m, o.w_m / 2, o.h_m / 2) for o in boxes]
        self.reference = current
        self.quiet_until_tick = tick + self.cooldown_ticks + 1 if self.cooldown_ticks else None
        return TriggerEvent(
            tick=tick,
            similarity=min(s_prev, s_ref),
            against=against,
            s_previous=s_prev,
            s_reference=s_ref,
            appeared=appeared,
            vanished=vanished,
            moved=moved,
        )
