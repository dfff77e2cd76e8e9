"""Module 1 of DARWIN's edge (Sec. 4.1): obstacle boxes from one robot's laser and depth-camera frame.

Every detection is an axis-aligned box (c_x, c_y, d_1, d_2) in world coordinates, d_1 along x and
d_2 along y (Sec. 4.1.1); `Detection` carries them as `cx_m, cy_m, w_m, h_m` like `twin.scenario.Box`.

Pipeline per sensor, both vectorised over rays / columns:
1. points: the laser's polar readings through the robot pose (Eq. 1); the camera's columns
   back-projected through the pinhole model with their z-depths;
2. static map removal: points within `wall_tol_m` of a known wall (Sec. 4.1: the map is known in
   advance), and points on other robots when their positions are passed;
3. grouping: a new object starts wherever consecutive rays (columns) are not neighbours, or their
   points are farther apart than a gap that grows with the ray spacing; objects whose boxes nearly
   touch are then merged (a box split by one dropped ray is one box);
4. one box per object, by one of two methods:
   - "paper": laser min/max along each axis (Sec. 4.1.1); camera edge pixels p1, p2, p3 with
     Eqs. 2-4 (`camera_box_paper` documents our reading of them);
   - "improved": the visible faces, the silhouette edges placed halfway to the first ray that
     missed, and the shelf-size prior (Sec. 5.1: 0.56 x 0.77 m) for an axis the sensor cannot see,
     extended away from the robot. This fixes the paper's one-visible-face failure (a slim box,
     IoU 0.0192 at (0.75, -1.25) in S2) and the camera's perspective error.
5. fusion (Sec. 4.1.3): laser at close range, camera at far range, switching at `switch_range_m`
   (measured, docs/detection.md).

API (stable; the edge calls it on every frame): `StaticMap(walls_array(map.all_walls()))` once,
then `detect_frame(x, y, yaw, laser (360,), camera (W,) or None, static_map, method=..., params=...,
exclude_circles=other robots (K, 3)) -> list[Detection]`. `detect_laser` / `detect_camera` run one
sensor. Bad frames raise ValueError naming the cause. `twin.twin_instance.observe` wraps all of it
for several robots and the tracker.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Literal, NamedTuple

import numpy as np

from twin.scenario import Scenario, Wall
from twin.sensors import (
    CAMERA_FOV_RAD,
    CAMERA_MAX_M,
    LASER_MAX_M,
    LASER_MIN_M,
    LASER_RAYS,
    camera_column_angles,
)

Method = Literal["paper", "improved"]
METHODS: tuple[Method, ...] = ("paper", "improved")
SHELF_SIZE_M = (0.56, 0.77)  # Sec. 5.1: shelves are 0.56 x 0.77 x 0.88 m (w along x, h along y in S1-S4)
_LASER_STEP_RAD = 2.0 * math.pi / LASER_RAYS


@dataclass(frozen=True)
class DetectParams:
    """Tuning of Module 1. Defaults are measured on S2 (docs/detection.md) unless they cite the paper."""

    wall_tol_m: float = 0.05  # 5 sigma of the LDS-01's 1 cm noise: a wall point is never kept
    robot_tol_m: float = 0.05  # margin around other robots' circles
    # Grouping: the adaptive breakpoint rule (Borges & Aldon 2004): neighbouring points of one face seen
    # at incidence lambda lie r sin(dphi) / sin(lambda - dphi) apart; farther means a new object.
    gap_min_m: float = 0.12  # below a TurtleBot's width: no robot fits between two parts of one object
    gap_lambda_rad: float = math.radians(6.0)  # faces seen more obliquely than this may split
    gap_max_m: float = 0.45  # ... but never join across an aisle a robot could use
    noise_m: float = 0.01  # LDS-01 ranging noise, 1 sigma (RobotModel.laser_noise_m); 3 sigma is added
    merge_m: float = 0.06  # boxes closer than this are one object
    min_points: int = 3  # fewer points are noise (a far shelf still returns ~9 rays at 3.4 m)
    camera_min_columns: int = 12  # 1920 columns are dense: a shelf at 10 m still covers ~80
    size_prior_m: tuple[float, float] | None = SHELF_SIZE_M  # improved method only; None: no prior
    snap_tol_m: float = 0.04  # a measured extent this close to the prior is taken as the prior
    face_tol_m: float = 0.03  # points this close to a face line belong to that face (3 sigma)
    max_edge_extension_m: float = 0.15  # cap on the silhouette-edge correction at grazing rays
    # Sec. 4.1.3: laser below, camera above. Measured on S2 (`darwin experiment fig9`, docs/detection.md):
    # with 1 cm camera noise the camera's median IoU passes the laser's from 0.5 m, but by < 0.01
    # up to 3 m; with 3 cm it never does within 3.5 m. Beyond 3 m the laser's faces thin out (grazing
    # rays, the 3.5 m cap) and the camera leads clearly, so the switch sits there.
    switch_range_m: float = 3.0

    def __post_init__(self) -> None:
        for name in ("wall_tol_m", "robot_tol_m", "gap_min_m", "merge_m", "snap_tol_m", "face_tol_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"DetectParams.{name} = {value!r}: must be finite and >= 0")
        if not math.isfinite(self.switch_range_m) or self.switch_range_m < 0.0:
            raise ValueError(f"DetectParams.switch_range_m = {self.switch_range_m!r}: must be >= 0")
        if self.min_points < 1:
            raise ValueError(f"DetectParams.min_points = {self.min_points!r}: must be >= 1")
        if self.size_prior_m is not None and not all(s > 0.0 for s in self.size_prior_m):
            raise ValueError(f"DetectParams.size_prior_m = {self.size_prior_m!r}: sizes must be > 0")


def params_for(scenario: Scenario, **overrides: object) -> DetectParams:
    """DetectParams whose size prior is the scenario's most common obstacle footprint.

    The prior stands for the shelf catalogue known in advance (Sec. 5.1: one shelf type in S1-S4);
    a warehouse of 1.2 x 4.0 m racks needs its own. Without obstacles the S1-S4 shelf is kept.
    Footprints are counted without orientation (the improved box tries both).
    """
    sizes = Counter(tuple(sorted((round(b.w_m, 3), round(b.h_m, 3)))) for b in scenario.obstacles)
    prior = SHELF_SIZE_M
    if sizes:
        a, b = sizes.most_common(1)[0][0]
        prior = (a, b)
    return replace(DetectParams(size_prior_m=prior), **overrides)  # type: ignore[arg-type]


_DEFAULT_PARAMS = DetectParams()  # frozen: one shared instance saves its validation per frame


@functools.lru_cache(maxsize=16)
def _camera_params(p: DetectParams) -> DetectParams:
    """The camera's grouping needs more columns per object than the laser needs rays."""
    return replace(p, min_points=max(p.min_points, p.camera_min_columns))


@dataclass(frozen=True)
class Detection:
    """One detected obstacle: centre, extents along x (d_1) and y (d_2), and where it came from."""

    cx_m: float
    cy_m: float
    w_m: float  # d_1, along x
    h_m: float  # d_2, along y
    source: Literal["laser", "camera"]
    method: Method
    range_m: float  # distance from the robot to the object's nearest point
    n_points: int
    # The box is only a lower bound: the object runs off the camera image, or (improved method) an
    # extent is open on a side and the prior did not fit (occluded on both sides, a few far points).
    # The tracker takes it as evidence of presence only; fusion prefers the other sensor's box.
    partial: bool = False

    @property
    def d1_m(self) -> float:
        return self.w_m

    @property
    def d2_m(self) -> float:
        return self.h_m

    def as_dict(self) -> dict[str, float | str]:
        return {"cx": self.cx_m, "cy": self.cy_m, "d1": self.w_m, "d2": self.h_m, "source": self.source}


def walls_array(walls: Iterable[Wall]) -> np.ndarray:
    """The static map (Sec. 4.1) as (N, 4) [x1, y1, x2, y2]; pass `MapSpec.all_walls()`."""
    rows = [(w.x1_m, w.y1_m, w.x2_m, w.y2_m) for w in walls]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


# ---------------------------------------------------------------------------------------------
# Points and the static map


def laser_points(
    x_m: float, y_m: float, yaw_rad: float, ranges_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 1: ray k (at yaw + k degrees) to a world point; returns (points (M, 2), ray indices (M,)).

    Rays at the 3.5 m cap are "no hit" and dropped, and so are readings below the 0.12 m minimum
    (a real LDS-01 reports 0 for "no return"; twin.sensors clamps near hits to exactly 0.12).
    """
    xy, idx, _ = _laser_points(x_m, y_m, yaw_rad, np.asarray(ranges_m, dtype=np.float64))
    return xy.T.copy(), idx.copy()


_ALL_RAYS = np.arange(LASER_RAYS)
_ALL_RAYS.flags.writeable = False
_RAY_STEP_RAD = _ALL_RAYS * _LASER_STEP_RAD  # ray k's angle off the yaw, as idx * step below
_RAY_STEP_RAD.flags.writeable = False


def _laser_points(
    x_m: float, y_m: float, yaw_rad: float, r: np.ndarray, all_hit: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`laser_points` as rows (2, M): x then y, each contiguous; and the kept rays' ranges.

    all_hit: the caller checked that every ray hit (no mask needed; idx is then read only).
    """
    if all_hit:
        idx, ang, rr = _ALL_RAYS, yaw_rad + _RAY_STEP_RAD, r
    else:
        idx = ((r < LASER_MAX_M - 1e-9) & (r >= LASER_MIN_M - 1e-9)).nonzero()[0]
        ang = yaw_rad + idx * _LASER_STEP_RAD
        rr = r[idx]
    xy = np.empty((2, idx.shape[0]))
    np.multiply(rr, np.cos(ang), out=xy[0])
    xy[0] += x_m  # x_m + r cos(a)
    np.multiply(rr, np.sin(ang), out=xy[1])
    xy[1] += y_m
    return xy, idx, rr


def column_angles(columns: int, angles_rad: np.ndarray | None = None) -> np.ndarray:
    """Each column's ray angle off the optical axis, left positive (the sensor's pinhole model)."""
    if angles_rad is not None and angles_rad.shape == (columns,):
        return angles_rad
    return _cached_column_angles(int(columns))


@functools.lru_cache(maxsize=8)
def _cached_column_angles(columns: int) -> np.ndarray:
    a = camera_column_angles(columns)
    a.flags.writeable = False  # shared between calls
    return a


@functools.lru_cache(maxsize=8)
def _all_columns(columns: int) -> np.ndarray:
    a = np.arange(columns)
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=8)
def _cached_column_tan(columns: int) -> np.ndarray:
    t = np.tan(_cached_column_angles(columns))
    t.flags.writeable = False
    return t


def camera_points(
    x_m: float, y_m: float, yaw_rad: float, depth_m: np.ndarray, angles_rad: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project each column (z-depth along the optical axis, left = z tan(theta)) to a world point.

    Returns (points (M, 2), column indices (M,)); columns at the 100 m cap are "no hit", and so are
    zero depths (a RealSense's "no data").
    """
    z = np.asarray(depth_m, dtype=np.float64)
    xy, idx, _ = _camera_points(x_m, y_m, yaw_rad, z, column_angles(z.shape[0], angles_rad))
    return xy.T.copy(), idx.copy()


def _camera_points(
    x_m: float, y_m: float, yaw_rad: float, z: np.ndarray, theta: np.ndarray, all_hit: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`camera_points` as rows (2, M) and the kept columns' depths (read only: may be z itself).

    all_hit: the caller checked that every column hit (no mask needed; idx is then read only).
    """
    idx = _all_columns(z.shape[0]) if all_hit else ((z < CAMERA_MAX_M - 1e-9) & (z > 0.0)).nonzero()[0]
    tan = _cached_column_tan(z.shape[0]) if theta is _cached_column_angles(z.shape[0]) else np.tan(theta)
    if idx.shape[0] == z.shape[0]:  # every column hit: no gather needed
        zz, left = z, z * tan
    else:
        zz = z[idx]
        left = zz * tan[idx]
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    xy = np.empty((2, idx.shape[0]))
    np.multiply(zz, c, out=xy[0])  # (x_m + z cos(yaw)) - left sin(yaw), in that order
    xy[0] += x_m
    xy[0] -= left * s
    np.multiply(zz, s, out=xy[1])
    xy[1] += y_m
    xy[1] += left * c
    return xy, idx, zz


class StaticMap:
    """The known static map (Sec. 4.1: walls, known in advance), prepared once for fast removal.

    Axis-aligned walls (all of S1-S4's) reduce the distance test to a few comparisons per point;
    other walls use the exact point-to-segment distance.
    """

    __slots__ = (
        "segments",
        "vx",
        "vy0",
        "vy1",
        "hy",
        "hx0",
        "hx1",
        "oblique",
        "_across",
        "_along",
        "_c",
        "_lohi",
    )

    def __init__(self, segments: np.ndarray):
        s = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self.segments = s
        vert = np.abs(s[:, 0] - s[:, 2]) < 1e-12
        horiz = ~vert & (np.abs(s[:, 1] - s[:, 3]) < 1e-12)
        v, h = s[vert], s[horiz]
        self.vx = v[:, 0].copy()
        self.vy0, self.vy1 = np.minimum(v[:, 1], v[:, 3]), np.maximum(v[:, 1], v[:, 3])
        self.hy = h[:, 1].copy()
        self.hx0, self.hx1 = np.minimum(h[:, 0], h[:, 2]), np.maximum(h[:, 0], h[:, 2])
        self.oblique = s[~vert & ~horiz]
        # All axis-aligned walls in one (points, walls) pass: per wall, the point coordinate across
        # it (x for a vertical wall) and along it, the wall's line and its extent along.
        nv, nh = self.vx.shape[0], self.hy.shape[0]
        self._across = np.array([0] * nv + [1] * nh, dtype=np.intp)
        self._along = 1 - self._across
        self._c = np.concatenate((self.vx, self.hy))[:, None]  # a column: walls x points
        self._lohi: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def of(cls, walls: np.ndarray | StaticMap) -> StaticMap:
        return walls if isinstance(walls, StaticMap) else cls(walls)

    def near(self, px: np.ndarray, py: np.ndarray, tol_m: float) -> np.ndarray:
        """True for points within tol_m of a wall (a square cap at wall ends: within tol_m * sqrt 2)."""
        return self.near_rows(np.stack((px, py)), tol_m)

    def near_points(self, pts: np.ndarray, tol_m: float) -> np.ndarray:
        """`near` for points (n, 2)."""
        return self.near_rows(pts.T, tol_m)

    def near_rows(self, xy: np.ndarray, tol_m: float) -> np.ndarray:
        """`near` for points as rows (2, n); walls x points arrays, so each row runs over points."""
        n = xy.shape[1]
        if n == 0:
            return np.zeros(0, dtype=bool)
        nv = self.vx.shape[0]
        if self._c.shape[0]:
            bounds = self._lohi.get(tol_m)
            if bounds is None:
                lo = np.concatenate((self.vy0, self.hx0)) - tol_m
                hi = np.concatenate((self.vy1, self.hx1)) + tol_m
                bounds = self._lohi[tol_m] = (lo[:, None], hi[:, None])
            lo, hi = bounds
            if n < 1000:
                # All walls at once: the across / along coordinate of each point per wall.
                across = xy[self._across]
                along = xy[self._along]
                across -= self._c
                m = np.abs(across, out=across) < tol_m
                m &= along > lo
                m &= along < hi
                out = m.any(axis=0)
            else:
                # Many points (a camera row): one orientation at a time, the x (y) row broadcast
                # against the walls, which saves the two gathers; the same comparisons.
                out = None
                for k, sl in ((0, slice(0, nv)), (1, slice(nv, None))):
                    c = self._c[sl]
                    if c.shape[0] == 0:
                        continue
                    d = np.subtract(xy[k], c)
                    m = np.abs(d, out=d) < tol_m
                    m &= xy[1 - k] > lo[sl]
                    m &= xy[1 - k] < hi[sl]
                    near_k = m.any(axis=0)
                    out = near_k if out is None else (out | near_k)
        else:
            out = np.zeros(n, dtype=bool)
        if self.oblique.shape[0]:
            out |= static_mask(xy.T, self.oblique, tol_m)
        return out


def static_mask(points: np.ndarray, walls: np.ndarray, tol_m: float) -> np.ndarray:
    """True for points within tol_m of any wall segment (exact distance, points x walls)."""
    if walls.shape[0] == 0 or points.shape[0] == 0:
        return np.zeros(points.shape[0], dtype=bool)
    p1 = walls[None, :, 0:2]
    e = walls[None, :, 2:4] - p1
    d = points[:, None, :] - p1
    ee = np.sum(e * e, axis=2)
    u = np.clip(np.sum(d * e, axis=2) / np.where(ee > 0.0, ee, 1.0), 0.0, 1.0)
    dist2 = np.sum((d - u[..., None] * e) ** 2, axis=2)
    return np.any(dist2 < tol_m * tol_m, axis=1)


def _circle_mask(xy: np.ndarray, circles: np.ndarray | None, tol_m: float) -> np.ndarray:
    """True for points (rows (2, n)) within tol_m of a circle [cx, cy, r]."""
    if circles is None or len(circles) == 0 or xy.shape[1] == 0:
        return np.zeros(xy.shape[1], dtype=bool)
    c = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
    d = np.hypot(xy[0][:, None] - c[None, :, 0], xy[1][:, None] - c[None, :, 1])
    return np.any(d < c[None, :, 2] + tol_m, axis=1)


# ---------------------------------------------------------------------------------------------
# Grouping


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


def _continues(a: list[float], b: list[float], k: int, tol_m: float, gap_m: float, max_gap_m: float) -> bool:
    """One box is a thin piece (across axis k: 0 = x, 2 = y) on the line of the other's edge."""
    if gap_m >= max_gap_m:
        return False
    for thin, other in ((a, b), (b, a)):
        if thin[k + 1] - thin[k] < tol_m:
            line = 0.5 * (thin[k] + thin[k + 1])
            if abs(line - other[k]) < tol_m or abs(line - other[k + 1]) < tol_m:
                return True
    return False


_MERGE_NUMPY_MIN = 48  # from this many pieces (noisy rows) _merge_boxes tests the pairs in numpy


def _merge_boxes_many(
    boxes: list[tuple[float, float, float, float]], merge_m: float, line_tol_m: float, line_gap_m: float
) -> list[list[int]]:
    """`_merge_boxes` with the pair tests vectorised: the same rules in the same float operations.

    Candidate pairs are those within `reach` along the axis the boxes spread most on (sorted
    starts; a superset of the Python sweep's window), then within `reach` on the other axis too
    (every rule needs both gaps below it); numpy gives each pair's gaps and `_continues` exactly, and `gx, gy < merge_m` picks
    the pairs whose math.hypot (numpy's may differ in the last bit) is then taken in Python. The
    components come from hooking roots to the smaller label and pointer jumping, so each label ends
    as its component's smallest index.
    """
    n = len(boxes)
    b = np.array(boxes, dtype=np.float64).reshape(n, 4)
    reach = max(merge_m, line_gap_m, 2.0 * line_tol_m) + 1e-6
    ax = 0 if np.ptp(b[:, 0]) >= np.ptp(b[:, 2]) else 2  # sweep along x (0) or y (2)
    order = np.argsort(b[:, ax], kind="stable")
    start_sorted = b[order, ax]
    window_end = np.searchsorted(start_sorted, b[order, ax + 1] + 2.0 * reach, side="right")
    counts = np.maximum(window_end - np.arange(1, n + 1), 0)
    n_pairs = int(counts.sum())
    if n_pairs == 0:
        return [[i] for i in range(n)]
    first = np.repeat(np.arange(n), counts)
    offsets = np.repeat(np.cumsum(counts) - counts, counts)
    second = first + 1 + (np.arange(n_pairs) - offsets)
    ia, ib = order[first], order[second]
    a, c = b[ia], b[ib]
    gx = np.maximum(np.maximum(a[:, 0] - c[:, 1], c[:, 0] - a[:, 1]), 0.0)
    gy = np.maximum(np.maximum(a[:, 2] - c[:, 3], c[:, 2] - a[:, 3]), 0.0)
    close = ((gy if ax == 0 else gx) < reach).nonzero()[0]
    ia, ib, a, c, gx, gy = ia[close], ib[close], a[close], c[close], gx[close], gy[close]
    n_pairs = close.shape[0]
    joined = np.zeros(n_pairs, dtype=bool)
    if line_gap_m > 0.0:
        for k, gap in ((0, gy), (2, gx)):  # `_continues` across axis k, gap along the other axis
            hit = np.zeros(n_pairs, dtype=bool)
            for thin, other in ((a, c), (c, a)):
                line = 0.5 * (thin[:, k] + thin[:, k + 1])
                on = (np.abs(line - other[:, k]) < line_tol_m) | (np.abs(line - other[:, k + 1]) < line_tol_m)
                hit |= ((thin[:, k + 1] - thin[:, k]) < line_tol_m) & on
            joined |= hit & (gap < line_gap_m)
    # hypot(gx, gy) >= max(gx, gy): only pairs below merge_m on both axes can be that close.
    for p in np.flatnonzero(~joined & (gx < merge_m) & (gy < merge_m)).tolist():
        if math.hypot(float(gx[p]), float(gy[p])) < merge_m:
            joined[p] = True
    ei, ej = ia[joined], ib[joined]
    label = np.arange(n)
    while ei.shape[0]:
        li, lj = label[ei], label[ej]
        if np.array_equal(li, lj):
            break
        low = np.minimum(li, lj)
        np.minimum.at(label, li, low)  # hook each root to the smaller label it meets
        np.minimum.at(label, lj, low)
        while True:  # pointer jumping: every index to its root
            up = label[label]
            if np.array_equal(up, label):
                break
            label = up
    by_label = np.argsort(label, kind="stable")  # groups by smallest index, members ascending
    cuts = (np.flatnonzero(np.diff(label[by_label])) + 1).tolist()
    members = by_label.tolist()
    return [members[s:e] for s, e in zip([0, *cuts], [*cuts, n], strict=True)]


def _joins(a, b, merge_m: float, line_tol_m: float, line_gap_m: float) -> bool:
    """`_merge_boxes`' rule for one pair of boxes [x0, x1, y0, y1]."""
    gx = max(a[0] - b[1], b[0] - a[1], 0.0)
    gy = max(a[2] - b[3], b[2] - a[3], 0.0)
    if math.hypot(gx, gy) < merge_m:
        return True
    return line_gap_m > 0.0 and (
        _continues(a, b, 0, line_tol_m, gy, line_gap_m) or _continues(a, b, 2, line_tol_m, gx, line_gap_m)
    )


def _merge_boxes(
    boxes: list[list[float]], merge_m: float, line_tol_m: float = 0.0, line_gap_m: float = 0.0
) -> list[list[int]]:
    """Groups of box indices whose boxes [x0, x1, y0, y1] are closer than merge_m (transitively).

    Also joined: two pieces of one face line (both thinner than line_tol_m across the same line)
    less than line_gap_m apart along it. A face seen at grazing incidence splits where the gap rule
    cuts between widely spaced rays; its pieces are one object, not several with false silhouettes.

    Pairs are visited in order of x0: once a box starts `reach` beyond box i's x1, so do all later
    ones, and neither rule can join them (each needs the x gap below merge_m, line_gap_m or about
    line_tol_m), so a noisy row of hundreds of pieces costs about n log n, not n^2. The groups are
    the connected components, listed by smallest index, whatever the order of the unions.
    """
    n = len(boxes)
    if n >= _MERGE_NUMPY_MIN:
        return _merge_boxes_many(boxes, merge_m, line_tol_m, line_gap_m)
    if n == 2:  # the common case (an object and one more run): one test
        return [[0, 1]] if _joins(boxes[0], boxes[1], merge_m, line_tol_m, line_gap_m) else [[0], [1]]
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    reach = max(merge_m, line_gap_m, 2.0 * line_tol_m) + 1e-6
    order = sorted(range(n), key=lambda i: boxes[i][0])
    for pos, i0 in enumerate(order):
        x1_i = boxes[i0][1]
        for j0 in order[pos + 1 :]:
            if boxes[j0][0] - x1_i >= reach:
                break  # this box and all later ones start too far right
            i, j = (i0, j0) if i0 < j0 else (j0, i0)
            if _joins(boxes[i], boxes[j], merge_m, line_tol_m, line_gap_m):
                parent[find(i)] = find(j)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    return list(groups.values())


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


# ---------------------------------------------------------------------------------------------
# Boxes from points


_AT_ZERO = np.zeros(1, dtype=np.intp)


def _col_min_max(points: np.ndarray) -> tuple[list[float], list[float]]:
    """([x min, y min], [x max, y max]) of points (n, 2); reduceat beats min(axis=0) on long arrays."""
    return (
        np.minimum.reduceat(points, _AT_ZERO, axis=0)[0].tolist(),
        np.maximum.reduceat(points, _AT_ZERO, axis=0)[0].tolist(),
    )


def box_minmax(points: np.ndarray) -> tuple[float, float, float, float]:
    """Sec. 4.1.1: c = (max + min) / 2 and d = max - min along each axis -> (cx, cy, d1, d2)."""
    (x0, y0), (x1, y1) = _col_min_max(points)
    return (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0


def box_improved(
    points: np.ndarray,
    robot_xy: tuple[float, float],
    edge_lo_rad: float,
    edge_hi_rad: float,
    p: DetectParams,
    *,
    nohit: tuple[bool, bool] = (False, False),
    max_range_m: float = math.inf,
) -> tuple[float, float, float, float]:
    """Box from an object's visible faces, silhouette edges and the size prior -> (cx, cy, d1, d2)."""
    (x0, y0), (x1, y1) = _col_min_max(points)
    xs, ys = points[:, 0], points[:, 1]
    return _box_improved(xs, ys, (x0, x1, y0, y1), robot_xy, edge_lo_rad, edge_hi_rad, p, nohit, max_range_m)[
        :4
    ]


def _box_improved(
    xs: np.ndarray,
    ys: np.ndarray,
    bounds: tuple[float, float, float, float],
    robot_xy: tuple[float, float],
    edge_lo_rad: float,
    edge_hi_rad: float,
    p: DetectParams,
    nohit: tuple[bool, bool],
    max_range_m: float,
) -> tuple[float, float, float, float, bool]:
    """`box_improved` of the points (xs, ys) and whether the box is complete (False: a lower bound).

    An axis-aligned box shows the robot at most one face per axis: the x-face (x = const) when the
    robot is outside the box's x span, the y-face likewise. Each of the box's four sides is bounded
    by an interval:
    - a visible face pins its side exactly (the median of its points);
    - each end of the scan lies on a face and bounds the other coordinate. At a silhouette edge the
      true edge lies between the last ray on the object and where the first ray that missed it
      (the outer ray) crosses that face's line: its interval is [last point, outer crossing], its
      estimate the mid-angle ray's crossing. At grazing incidence that interval is long;
    - an occluded or truncated end, an outer ray that never crosses the face's line, or one that
      returned nothing (`nohit`) while the crossing lies beyond `max_range_m` (a far shelf's far end,
      S2's A seen from (2, 0) at 3.3-3.5 m) leaves the side open beyond the last point.
    The size prior (either orientation) is used on an axis when it fits both of the axis' intervals
    (widened by `snap_tol_m` for noise): a face-pinned side anchors it, else the estimates' centre,
    else the one bounded side. This fixes the paper's one-visible-face slim box (Sec. 5.3) and the
    grazing-face case. An axis the prior does not fit keeps the estimates (open sides: the points);
    if such an axis has an open side, or no face was recognised, the box is incomplete (a lower
    bound: an object occluded on both sides, a few far points).

    `bounds` are the points' (x min, x max, y min, y max). A face point lies within 2 face_tol_m of
    the extreme coordinate: |v - x min| is v - x min exactly (v >= x min), so no abs is taken.
    """
    rx, ry = robot_xy
    tol = p.face_tol_m
    tol2 = 2 * tol
    x0, x1, y0, y1 = bounds
    x_side = -1 if rx < x0 - tol else (1 if rx > x1 + tol else 0)  # -1: the west face faces the robot
    y_side = -1 if ry < y0 - tol else (1 if ry > y1 + tol else 0)
    if xs.shape[0] <= _PY_FACES_MAX:
        # Few points (the laser's objects): plain floats beat numpy's per-call cost; same arithmetic.
        xl, yl = xs.tolist(), ys.tolist()
        if x_side < 0:
            fx_i = [i for i, v in enumerate(xl) if v - x0 <= tol2]
        elif x_side:
            fx_i = [i for i, v in enumerate(xl) if x1 - v <= tol2]
        else:
            fx_i = []
        if y_side < 0:
            fy_i = [i for i, v in enumerate(yl) if v - y0 <= tol2]
        elif y_side:
            fy_i = [i for i, v in enumerate(yl) if y1 - v <= tol2]
        else:
            fy_i = []
        xf = _median_list([xl[i] for i in fx_i])
        yf = _median_list([yl[i] for i in fy_i])
        # A face is real when it has points beyond the corner it shares with the other face.
        has_x = bool(x_side) and _two_off(fx_i, yl, yf, tol2)
        has_y = bool(y_side) and _two_off(fy_i, xl, xf, tol2)
        first, last = (xl[0], yl[0]), (xl[-1], yl[-1])
    else:
        if x_side < 0:
            on_x = np.subtract(xs, x0) <= tol2
        elif x_side:
            on_x = np.subtract(x1, xs) <= tol2
        if y_side < 0:
            on_y = np.subtract(ys, y0) <= tol2
        elif y_side:
            on_y = np.subtract(y1, ys) <= tol2
        # The face's line: the median of its points (robust to the other face's points near the corner).
        xf = _median(xs[on_x]) if x_side else math.nan
        yf = _median(ys[on_y]) if y_side else math.nan
        # Points off the other face's line; with no other face (NaN line) every face point is.
        has_x = bool(x_side) and _count_off(ys[on_x], yf, tol2) >= 2
        has_y = bool(y_side) and _count_off(xs[on_y], xf, tol2) >= 2
        first, last = (float(xs[0]), float(ys[0])), (float(xs[-1]), float(ys[-1]))
    if not has_x and not has_y:
        return (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, False  # box_minmax
    inf = math.inf
    # side[axis][end] = (lowest, estimate, highest) of that side's coordinate (axis 0: x, 1: y);
    # face[axis][end]: pinned by a face.
    side = [[(-inf, x0, x0), (x1, x1, inf)], [(-inf, y0, y0), (y1, y1, inf)]]
    face = [[False, False], [False, False]]
    if has_x:
        k = 0 if x_side < 0 else 1
        side[0][k] = (xf, xf, xf)
        face[0][k] = True
    if has_y:
        k = 0 if y_side < 0 else 1
        side[1][k] = (yf, yf, yf)
        face[1][k] = True
    delta = 3.0 * p.noise_m
    reach_m = max_range_m - delta
    for end, ang, blank in ((first, edge_lo_rad, nohit[0]), (last, edge_hi_rad, nohit[1])):
        if math.isnan(ang):
            continue  # occluded, touching a wall or the image border: open
        ex, ey = end
        on_x_face = has_x and (not has_y or abs(ex - xf) <= abs(ey - yf))
        line_y = yf
        line_x = xf
        if not on_x_face and not has_x and x_side and abs(ey - yf) > tol2:
            on_x_face, line_x = True, ex
            kx = 0 if x_side < 0 else 1
            side[0][kx] = (line_x, line_x, line_x)
            face[0][kx] = True
        elif on_x_face and not has_y and y_side and abs(ex - xf) > tol2:
            # The end is past the corner on the other face, too few points to count as a face:
            # it pins that face's line (the corner is seen) and bounds x along it.
            on_x_face, line_y = False, ey
            ky = 0 if y_side < 0 else 1
            side[1][ky] = (line_y, line_y, line_y)
            face[1][ky] = True
        if on_x_face:  # the end bounds y along the line x = line_x
            axis, line, r_on, r_along, along = 1, line_x, rx, ry, ey
        else:
            axis, line, r_on, r_along, along = 0, line_y, ry, rx, ex
        sides = side[axis]
        lo_v, hi_v = sides[0][2], sides[1][0]  # the points' extremes on this axis
        k = 1 if abs(along - hi_v) <= abs(along - lo_v) else 0
        if face[axis][k]:
            continue
        end_ang = math.atan2(ey - ry, ex - rx)

        # The outer ray against the face's line, the line known to +/- 3 sigma of ranging noise: at
        # grazing incidence a centimetre moves the crossing by decimetres, so take the farthest.
        # Crossing of the ray at angle a with the line (x = line on an x-face): distance
        # t = (line - r_on) / cos a (sin a on a y-face), coordinate along r_along + t sin a (cos a).
        outer = 2.0 * ang - end_ang
        c, s = math.cos(outer), math.sin(outer)
        den, f = (c, s) if on_x_face else (s, c)
        if abs(den) < 1e-12:
            continue  # parallel to the line: open
        t_lo = (line + -delta - r_on) / den
        t_mid = (line + 0.0 - r_on) / den
        t_hi = (line + delta - r_on) / den
        if (
            t_lo <= 0.0
            or t_mid <= 0.0
            or t_hi <= 0.0
            or math.isinf(t_lo)
            or math.isinf(t_mid)
            or math.isinf(t_hi)
            or (blank and (t_lo >= reach_m or t_mid >= reach_m or t_hi >= reach_m))
        ):
            continue  # that ray could not have seen the face go on: open
        if k == 0:
            at_o = min(r_along + t_lo * f, r_along + t_mid * f, r_along + t_hi * f)
        else:
            at_o = max(r_along + t_lo * f, r_along + t_mid * f, r_along + t_hi * f)
        # The mid-angle ray's crossing (parallel: at infinity).
        c, s = math.cos(ang), math.sin(ang)
        den, f = (c, s) if on_x_face else (s, c)
        if abs(den) < 1e-12:
            est = inf
        else:
            t_m = (line - r_on) / den
            est = r_along + t_m * f if t_m > 0.0 else 0.5 * (along + at_o)
        if k:
            sides[1] = (hi_v, min(max(est, hi_v), at_o), max(at_o, hi_v))
        else:
            sides[0] = (min(at_o, lo_v), max(min(est, lo_v), at_o), lo_v)
    fx = fy = None
    if p.size_prior_m is not None:
        pa, pb = p.size_prior_m
        snap = p.snap_tol_m
        fx = _prior_fit(side[0], face[0], pa, snap)
        fy = _prior_fit(side[1], face[1], pb, snap)
        if fx is None or fy is None:  # the other orientation, if it fits more axes
            fx2 = _prior_fit(side[0], face[0], pb, snap)
            fy2 = _prior_fit(side[1], face[1], pa, snap)
            if (fx2 is not None) + (fy2 is not None) > (fx is not None) + (fy is not None):
                fx, fy = fx2, fy2
    sx, sy = side
    bx0, bx1 = fx if fx is not None else (sx[0][1], sx[1][1])
    by0, by1 = fy if fy is not None else (sy[0][1], sy[1][1])
    complete = (fx is not None or not (math.isinf(sx[0][0]) or math.isinf(sx[1][2]))) and (
        fy is not None or not (math.isinf(sy[0][0]) or math.isinf(sy[1][2]))
    )
    return (bx0 + bx1) / 2, (by0 + by1) / 2, bx1 - bx0, by1 - by0, complete


_PY_FACES_MAX = 80  # up to this many points, _box_improved finds the faces in plain Python


def _median_list(v: list[float]) -> float:
    """`_median` of a list of floats (the same value: the middle element, or the mean of the two)."""
    n = len(v)
    if n == 0:
        return math.nan
    s = sorted(v)
    if n % 2:
        return s[n // 2]
    return 0.5 * (s[n // 2] + s[n // 2 - 1])


def _median(v: np.ndarray) -> float:
    """np.median without its dispatch overhead (10x on the few dozen points of a face); NaN if empty.

    Partitions v in place: pass a temporary (a masked gather is one).
    """
    n = v.shape[0]
    if n == 0:
        return math.nan
    h = n // 2
    if n % 2:
        v.partition(h)
        return float(v[h])
    v.partition((h - 1, h))  # the two middle values: the same as the max of the lower half
    return 0.5 * (float(v[h]) + float(v[h - 1]))


def _count_off(vals: np.ndarray, line: float, tol2: float) -> int:
    """How many of vals lie farther than tol2 from line (a NaN line: all)."""
    if math.isnan(line):
        return vals.shape[0]
    d = np.subtract(vals, line)
    return int(np.count_nonzero(np.abs(d, out=d) > tol2))


def _two_off(sel: list[int], vals: list[float], line: float, tol2: float) -> bool:
    """At least two of vals[i], i in sel, lie farther than tol2 from line (NaN: all do)."""
    n = 0
    for i in sel:
        if not abs(vals[i] - line) <= tol2:
            n += 1
            if n == 2:
                return True
    return False


def _prior_fit(
    ends: list[tuple[float, float, float]], face: list[bool], prior_m: float, snap_m: float
) -> tuple[float, float] | None:
    """Place a side of length prior_m within both ends' intervals (widened by snap_m), or None.

    Anchor: a face-pinned end, else the centre of two bounded estimates, else the one bounded end.
    Two open ends: None (nothing says where the object ends, so its measured span is kept).
    """
    (lo_min, lo_est, lo_max), (hi_min, hi_est, hi_max) = ends
    open_lo, open_hi = math.isinf(lo_min), math.isinf(hi_max)
    if open_lo and open_hi:
        return None
    # Feasible positions of the low side: lo in [lo_min, lo_max] and lo + prior in [hi_min, hi_max].
    a = max(lo_min, hi_min - prior_m) - snap_m
    b = min(lo_max, hi_max - prior_m) + snap_m
    if a > b:
        return None
    if face[0]:
        lo = lo_est
    elif face[1]:
        lo = hi_est - prior_m
    elif not open_lo and not open_hi:
        lo = 0.5 * (lo_est + hi_est) - prior_m / 2
    elif not open_lo:
        lo = lo_est
    else:
        lo = hi_est - prior_m
    lo = min(max(lo, a), b)
    return lo, lo + prior_m


def camera_box_paper(
    depth_m: np.ndarray,
    col_lo: int,
    col_hi: int,
    x_m: float,
    y_m: float,
    yaw_rad: float,
    angles_rad: np.ndarray,
) -> tuple[float, float, float, float]:
    """Sec. 4.1.2, Eqs. 2-4, read literally, for the object spanning columns col_lo..col_hi.

    Our reading (the paper gives the formulas, not a derivation):
    - p1 = col_lo and p3 = col_hi are the object's edge pixels (depth discontinuities), p2 the corner
      between its two visible faces: the column of least z-depth (the nearest point of a convex
      polygon is a vertex). Face 1 is the more frontal of p1-p2 and p2-p3 (the smaller depth change),
      face 2 the receding one.
    - Eq. 2: alpha is the angle the whole object subtends (p1 to p3), delta the angle face 2
      subtends (p2 to p3).
    - Eq. 3: d_1 = 2 r_1 [tan(alpha/2) - tan(delta/2)], with r_1 the z-depth at face 1's outer edge
      pixel: the width of a cone of angle alpha at depth r_1 minus that of face 2's cone.
    - d_2 = sqrt(h_2^2 + v_2^2): h_2 = 2 r_2 tan(delta/2) the lateral and v_2 = r_3 - r_2 the depth
      extent of face 2 (r_2, r_3 the z-depths at p2, p3).
    - Eq. 4: e_1 = r_2 tan(beta), beta the angle of p2 off the optical axis: the corner sits at
      (r_2 forward, e_1 left) in the camera frame. The box is taken as square to the camera: face 1
      perpendicular to the optical axis from the corner toward face 1's side, face 2 along the axis
      away from the camera, so the centroid is (r_2 + d_2/2, e_1 +/- d_1/2); d_1 is put on the
      world axis nearest the image plane.
    The cone formulas assume the object centred on the optical axis and the box square to the camera;
    the perspective error this leaves in the centroid is the paper's known weakness (IoU <= 0.6127).
    """
    z = depth_m
    theta = angles_rad
    p1, p3 = col_lo, col_hi
    p2 = col_lo + int(np.argmin(z[col_lo : col_hi + 1]))
    alpha = float(theta[p1] - theta[p3])  # Eq. 2
    if p2 == p1 or p2 == p3:
        # One face: it is face 1 and face 2 is empty (delta = 0), the paper's slim-box case.
        left_is_face1 = p2 == p3  # the corner on the right: face 1 extends to its left
        delta = 0.0
        r1 = float(z[p1] if left_is_face1 else z[p3])
        r2 = r3 = float(z[p2])
    else:
        # Face 1 on the left (p1..p2) or on the right (p2..p3): the more frontal one.
        left_is_face1 = abs(z[p1] - z[p2]) <= abs(z[p3] - z[p2])
        outer1, outer2 = (p1, p3) if left_is_face1 else (p3, p1)
        delta = float(theta[p2] - theta[p3]) if left_is_face1 else float(theta[p1] - theta[p2])
        r1, r2, r3 = float(z[outer1]), float(z[p2]), float(z[outer2])
    d1 = 2.0 * r1 * (math.tan(alpha / 2) - math.tan(delta / 2))  # Eq. 3
    h2 = 2.0 * r2 * math.tan(delta / 2)
    v2 = abs(r3 - r2)
    d2 = math.hypot(h2, v2)
    beta = float(theta[p2])
    e1 = r2 * math.tan(beta)  # Eq. 4
    fwd = r2 + d2 / 2
    left = e1 + d1 / 2 if left_is_face1 else e1 - d1 / 2
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    cx = x_m + fwd * c - left * s
    cy = y_m + fwd * s + left * c
    if abs(c) >= abs(s):  # looking along x: the image plane is along y
        return cx, cy, d2, d1
    return cx, cy, d1, d2


# ---------------------------------------------------------------------------------------------
# Per-sensor detection


def _kept(
    xy: np.ndarray, walls: np.ndarray | StaticMap, p: DetectParams, circles: np.ndarray | None
) -> np.ndarray:
    """Step 2: positions of the points (rows (2, n)) that are neither on the static map nor on a robot."""
    removed = StaticMap.of(walls).near_rows(xy, p.wall_tol_m)
    if circles is not None and len(circles):
        removed |= _circle_mask(xy, circles, p.robot_tol_m)
    return (~removed).nonzero()[0]


def _check_pose(x_m: float, y_m: float, yaw_rad: float) -> None:
    if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(yaw_rad)):
        raise ValueError(f"pose ({x_m}, {y_m}, {yaw_rad}) is not finite")


def laser_objects(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    ranges_m: np.ndarray,
    walls: np.ndarray | StaticMap,
    params: DetectParams | None = None,
    exclude_circles: np.ndarray | None = None,
) -> list[Cluster]:
    """Steps 1-3 for the laser: Eq. 1 points, static map removed, grouped into objects."""
    objects = _laser_objects(x_m, y_m, yaw_rad, ranges_m, walls, params or _DEFAULT_PARAMS, exclude_circles)
    return _public(objects, LASER_MAX_M)


def _laser_objects(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    ranges_m: np.ndarray,
    walls: np.ndarray | StaticMap,
    p: DetectParams,
    exclude_circles: np.ndarray | None,
) -> list[_Object]:
    r = np.asarray(ranges_m, dtype=np.float64)
    if r.shape != (LASER_RAYS,):
        raise ValueError(f"laser scan has shape {r.shape}; expected ({LASER_RAYS},)")
    r_min, r_max = float(r.min()), float(r.max())  # NaN if any is
    if not (math.isfinite(r_min) and math.isfinite(r_max)):
        raise ValueError("laser scan holds non-finite values")
    _check_pose(x_m, y_m, yaw_rad)
    all_hit = r_min >= LASER_MIN_M - 1e-9 and r_max < LASER_MAX_M - 1e-9
    xy, idx, rr = _laser_points(x_m, y_m, yaw_rad, r, all_hit)
    kept = _kept(xy, walls, p, exclude_circles)
    if kept.shape[0] == 0:
        return []

    def angle_of(k: int) -> float:
        return yaw_rad + k * _LASER_STEP_RAD

    return _clusters(xy, idx, kept, rr, LASER_RAYS, True, angle_of, _LASER_STEP_RAD, p, (x_m, y_m))


def camera_objects(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    depth_m: np.ndarray,
    walls: np.ndarray | StaticMap,
    params: DetectParams | None = None,
    exclude_circles: np.ndarray | None = None,
    angles_rad: np.ndarray | None = None,
) -> list[Cluster]:
    """Steps 1-3 for the camera: back-projected columns, static map removed, grouped into objects.

    A cluster's first and last column are the object's edge pixels p1 and p3 (Sec. 4.1.2): the
    depth discontinuities against the background (or the image border, or a wall it touches).
    """
    p = params or _DEFAULT_PARAMS
    objects = _camera_objects(x_m, y_m, yaw_rad, depth_m, walls, p, exclude_circles, angles_rad)
    return _public(objects, CAMERA_MAX_M)


def _camera_objects(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    depth_m: np.ndarray,
    walls: np.ndarray | StaticMap,
    p: DetectParams,
    exclude_circles: np.ndarray | None,
    angles_rad: np.ndarray | None,
) -> list[_Object]:
    z = np.asarray(depth_m, dtype=np.float64)
    if z.ndim != 1 or z.shape[0] < 8:
        raise ValueError(f"camera row has shape {z.shape}; expected (W,) with W >= 8")
    z_min, z_max = float(z.min()), float(z.max())  # NaN if any is
    if not (z_min >= 0.0 and z_max < math.inf):
        raise ValueError("camera row holds non-finite or negative depths")
    _check_pose(x_m, y_m, yaw_rad)
    theta = column_angles(z.shape[0], angles_rad)
    all_hit = z_min > 0.0 and z_max < CAMERA_MAX_M - 1e-9
    xy, idx, zz = _camera_points(x_m, y_m, yaw_rad, z, theta, all_hit)
    kept = _kept(xy, walls, p, exclude_circles)
    if kept.shape[0] == 0:
        return []

    def angle_of(k: int) -> float:
        return yaw_rad + float(theta[k])

    # The gap rule's spacing uses z-depth: close enough to range within the 77 degree FoV.
    step_rad = CAMERA_FOV_RAD / z.shape[0]
    pc = _camera_params(p)
    return _clusters(xy, idx, kept, zz, z.shape[0], False, angle_of, step_rad, pc, (x_m, y_m))


def detect_laser(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    ranges_m: np.ndarray,
    walls: np.ndarray | StaticMap,
    *,
    method: Method = "improved",
    params: DetectParams | None = None,
    exclude_circles: np.ndarray | None = None,
) -> list[Detection]:
    """Sec. 4.1.1: obstacles in one 360-ray scan (ray k at yaw + k degrees), beyond the static map."""
    p = params or _DEFAULT_PARAMS
    objects = _laser_objects(x_m, y_m, yaw_rad, ranges_m, walls, p, exclude_circles)
    return [_to_detection(o, x_m, y_m, "laser", method, p, LASER_MAX_M) for o in objects]


def detect_camera(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    depth_m: np.ndarray,
    walls: np.ndarray | StaticMap,
    *,
    method: Method = "improved",
    params: DetectParams | None = None,
    exclude_circles: np.ndarray | None = None,
    angles_rad: np.ndarray | None = None,
) -> list[Detection]:
    """Sec. 4.1.2: obstacles in one depth row (z-depth per column, left to right)."""
    p = params or _DEFAULT_PARAMS
    z = np.asarray(depth_m, dtype=np.float64)
    theta = column_angles(z.shape[0], angles_rad) if z.ndim == 1 else None
    objects = _camera_objects(x_m, y_m, yaw_rad, z, walls, p, exclude_circles, theta)
    out = []
    for c in objects:
        lo, hi = int(c.index[0]), int(c.index[-1])
        partial = lo == 0 or hi == z.shape[0] - 1
        if method == "paper":
            assert theta is not None
            cx, cy, w, h = camera_box_paper(z, lo, hi, x_m, y_m, yaw_rad, theta)
            n = int(c.xy.shape[1])
            out.append(Detection(cx, cy, abs(w), abs(h), "camera", "paper", c.near_m, n, partial))
        else:
            out.append(_to_detection(c, x_m, y_m, "camera", method, p, CAMERA_MAX_M, partial))
    return out


def _to_detection(
    c: _Object,
    x_m: float,
    y_m: float,
    source: Literal["laser", "camera"],
    method: Method,
    p: DetectParams,
    max_range_m: float,
    partial: bool = False,
) -> Detection:
    if method == "paper":
        x0, x1, y0, y1 = c.bounds  # box_minmax
        cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
    elif method == "improved":
        cx, cy, w, h, complete = _box_improved(
            c.xy[0],
            c.xy[1],
            c.bounds,
            (x_m, y_m),
            c.edge_lo_rad,
            c.edge_hi_rad,
            p,
            (c.lo_nohit, c.hi_nohit),
            max_range_m,
        )
        partial = partial or not complete
    else:
        raise ValueError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    return Detection(cx, cy, w, h, source, method, c.near_m, int(c.xy.shape[1]), partial)


# ---------------------------------------------------------------------------------------------
# Fusion


def _overlaps(a: Detection, b: Detection, margin_m: float = 0.05) -> bool:
    return (
        abs(a.cx_m - b.cx_m) <= (a.w_m + b.w_m) / 2 + margin_m
        and abs(a.cy_m - b.cy_m) <= (a.h_m + b.h_m) / 2 + margin_m
    )


def fuse(
    laser: Sequence[Detection], camera: Sequence[Detection], *, switch_range_m: float
) -> list[Detection]:
    """Sec. 4.1.3: one detection per object; the laser's below switch_range_m, the camera's above.

    Laser and camera detections of one object are paired by overlap. An object only one sensor
    saw (outside the camera's FoV, or beyond the laser's 3.5 m) keeps that sensor's detection. A
    detection that is only a lower bound (`partial`: cut by the image border, occluded on both sides)
    never replaces a complete one.
    """
    out: list[Detection] = []
    used: set[int] = set()
    for ld in laser:
        match = None
        for j, cd in enumerate(camera):
            if j not in used and _overlaps(ld, cd):
                match = j
                break
        if match is None:
            out.append(ld)
            continue
        used.add(match)
        cd = camera[match]
        if ld.partial != cd.partial:
            out.append(cd if ld.partial else ld)  # a complete box beats a lower bound
        else:
            out.append(ld if min(ld.range_m, cd.range_m) < switch_range_m else cd)
    out.extend(cd for j, cd in enumerate(camera) if j not in used)
    return out


def detect_frame(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    laser_m: np.ndarray,
    camera_m: np.ndarray | None,
    walls: np.ndarray | StaticMap,
    *,
    method: Method = "improved",
    params: DetectParams | None = None,
    exclude_circles: np.ndarray | None = None,
    angles_rad: np.ndarray | None = None,
) -> list[Detection]:
    """Module 1 on one robot frame: laser, camera (optional) and their fusion."""
    p = params or _DEFAULT_PARAMS
    ld = detect_laser(
        x_m, y_m, yaw_rad, laser_m, walls, method=method, params=p, exclude_circles=exclude_circles
    )
    if camera_m is None:
        return ld
    cd = detect_camera(
        x_m,
        y_m,
        yaw_rad,
        camera_m,
        walls,
        method=method,
        params=p,
        exclude_circles=exclude_circles,
        angles_rad=angles_rad,
    )
    return fuse(ld, cd, switch_range_m=p.switch_range_m)
