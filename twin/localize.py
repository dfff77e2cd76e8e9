"""Localization at the edge: each robot's pose from its odometry and its laser against the known map.

Why: the robot reports a pose integrated from wheels and gyro (twin.odometry), whose heading drifts
with the gyro bias even at rest. Module 1 boxes obstacles at that pose, so a drifted heading turns
the real shelves about the robot and Module 2 reads that as a move (docs/detection.md). A real
TurtleBot3 runs AMCL against the map; the edge has the map too: the walls (Sec. 4.1, known in
advance) and, if wanted, the twin's own static obstacles (`LocalMap.with_boxes`; the edge leaves
them out by default, docs/detection.md "Localization").

Method (chosen by measurement, docs/detection.md "Localization"): scan-to-map matching.
- The map: the walls sampled every `sample_m` with their normals, the nearest sample of every cell
  of a raster found once by `scipy.ndimage.distance_transform_edt` (so a return finds its wall in
  O(1)); the static twin boxes as exact rectangles (their nearest outline point in closed form).
- Per frame, the prior is the previous corrected pose composed with the odometry increment since
  the previous frame (the increment is accurate over one tick; its error is what accumulates).
- Point-to-line ICP, Gauss-Newton on (x, y, yaw): each laser return is associated with its nearest
  map sample within `max_corr_m`; the residual is the distance along that sample's normal, so the
  sample spacing adds no error; Cauchy weights (scale `cauchy_m`) make other robots, unknown and
  moved obstacles count for little; a weak prior term (one tick of odometry noise) holds the
  directions the scan cannot see (a single wall, a corridor) at the odometry.
- Quality: inliers are returns within `inlier_m` of the map after the fit. A frame whose fit has
  far fewer inliers than the robot's recent frames, or that would jump the pose by more than
  `max_jump_m` / `max_jump_rad`, is not applied (the pose follows the odometry); `lost_after` such
  frames in a row make the robot *lost* (a kidnap, a start off the map).
- Lost: a global search on a likelihood field (AMCL's measurement model: a Gaussian of the distance
  to the nearest map cell, `scipy.ndimage.distance_transform_edt` on a `grid_m` raster) over a
  widening window of poses around the dead-reckoned one, the best few refined by ICP; the first
  that explains the scan as well as the robot's frames used to be is taken (on a symmetric floor,
  such as S2's, the one nearest the dead-reckoned pose among equals).
- No usable returns (every ray at the cap, zero or invalid): the estimate follows the odometry, the
  result says `no_returns`; nothing raises, nothing jumps.

Pure: no I/O, no clock, no globals. Deterministic given its inputs (the search is a fixed grid,
so it needs no random numbers).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from scipy.ndimage import distance_transform_edt

from twin.sensors import LASER_MAX_M, LASER_MIN_M
from twin.similarity import BoxLike

Status = Literal["tracking", "odometry", "no_returns", "suspect", "lost", "recovered"]
# The statuses whose pose Module 1 may use: every one but "lost" (its pose is a guess).
USABLE: frozenset[str] = frozenset({"tracking", "odometry", "no_returns", "suspect", "recovered"})


@dataclass(frozen=True)
class LocalizeParams:
    """Tuning; the defaults are measured on S2 with the scenario's noise (docs/detection.md)."""

    sample_m: float = 0.01  # map samples along each segment (the residual is along the normal)
    stride: int = 2  # every 2nd ray: 180 returns are plenty for 3 unknowns, half the cost
    max_corr_m: float = 0.10  # association radius: a 20 cm move of a shelf is not pulled in
    cauchy_m: float = 0.03  # Cauchy weight scale: 3 sigma of the LDS-01's 1 cm noise
    inlier_m: float = 0.05  # a return this close to the map after the fit counts as explained
    iterations: int = 6
    tol_m: float = 3e-4  # stop when a step moves the pose less than this (yaw: this / 1 m)
    prior_sigma_m: float = 0.01  # one tick of odometry: holds what the scan cannot see
    prior_sigma_rad: float = 0.01
    walls_enough: int = 60  # wall returns near the prior from which the twin's boxes are left out
    min_inliers: int = 20  # fewer explained returns: too little map in view, follow the odometry
    lost_ratio: float = 0.4  # a fit explaining < 40 % of the recent inlier count is suspect ...
    baseline_min: float = 40.0  # ... once the recent frames had at least this many inliers
    baseline_gain: float = 0.1  # EMA of the inlier count over ~10 frames
    max_jump_m: float = 0.25  # a correction larger than this in one frame is suspect
    max_jump_rad: float = math.radians(12.0)
    lost_after: int = 2  # suspect frames in a row before the robot is lost
    grid_m: float = 0.05  # likelihood field of the global search
    sigma_hit_m: float = 0.05
    search_radius_m: float = 1.0  # first search window (grows by this per lost frame)
    search_max_radius_m: float = 6.0
    search_step_m: float = 0.10
    search_yaw_step_rad: float = math.radians(10.0)
    search_beams: int = 24
    search_refine: int = 6  # best candidates refined by ICP
    max_candidates: int = 40000  # per frame; the position step grows to stay within it
    accept_ratio: float = 0.6  # of the baseline inliers (or min_inliers) to leave "lost"


DEFAULT_PARAMS = LocalizeParams()


class LocalMap:
    """The known map as the localizer uses it.

    - Walls: sampled every `sample_m` with their normals; a raster of `nn_grid_m` cells holds, per
      cell, the nearest sample (`scipy.ndimage.distance_transform_edt` with its indices), so a
      return finds its wall sample in O(1). Built once per run.
    - Static twin boxes: the nearest point of each box's outline in closed form (axis-aligned
      rectangles), so a new set of boxes costs nothing to install (`with_boxes`).
    - The likelihood field of the global search (built on first use).
    """

    def __init__(
        self,
        walls: np.ndarray,
        boxes: Sequence[BoxLike] = (),
        *,
        floor: tuple[float, float, float, float] | None = None,
        params: LocalizeParams = DEFAULT_PARAMS,
        _walls_from: LocalMap | None = None,
    ):
        self.params = params
        self.boxes = tuple(boxes)
        b = np.array([(o.cx_m, o.cy_m, o.w_m / 2, o.h_m / 2) for o in self.boxes], dtype=np.float64)
        self.box_rows = b.reshape(-1, 4)
        if not np.isfinite(self.box_rows).all():
            raise ValueError("static boxes for the localization map must be finite")
        self._field: tuple[np.ndarray, float, float] | None = None
        if _walls_from is not None:
            w = _walls_from
            self.walls, self.points, self.normals = w.walls, w.points, w.normals
            self.floor, self._nn, self._nn_origin = w.floor, w._nn, w._nn_origin
            return
        self.walls = np.asarray(walls, dtype=np.float64).reshape(-1, 4)
        if self.walls.shape[0] == 0 or not np.isfinite(self.walls).all():
            raise ValueError("the localization map needs at least one finite wall")
        pts, nrm = [], []
        for x1, y1, x2, y2 in self.walls:
            length = math.hypot(x2 - x1, y2 - y1)
            if length < 1e-9:
                continue
            n = max(2, int(math.ceil(length / params.sample_m)) + 1)
            u = np.linspace(0.0, 1.0, n)
            pts.append(np.column_stack((x1 + u * (x2 - x1), y1 + u * (y2 - y1))))
            nrm.append(np.tile([-(y2 - y1) / length, (x2 - x1) / length], (n, 1)))
        self.points = np.concatenate(pts)
        self.normals = np.concatenate(nrm)
        if floor is None:
            lo, hi = self.points.min(axis=0), self.points.max(axis=0)
            floor = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
        self.floor = tuple(float(v) for v in floor)  # type: ignore[assignment]
        # nearest wall sample per raster cell (cells of nn_grid_m, a margin of max_corr_m around)
        g = self._nn_grid_m()
        lo = self.points.min(axis=0) - params.max_corr_m - g
        hi = self.points.max(axis=0) + params.max_corr_m + g
        shape = tuple(int(v) for v in np.ceil((hi - lo) / g).astype(np.intp) + 1)
        cell = np.round((self.points - lo) / g).astype(np.intp)
        owner = np.full(shape, -1, dtype=np.int32)
        owner[cell[:, 0], cell[:, 1]] = np.arange(self.points.shape[0], dtype=np.int32)
        ix, iy = distance_transform_edt(owner < 0, return_distances=False, return_indices=True)
        self._nn = owner[ix, iy]
        self._nn_origin = (float(lo[0]), float(lo[1]), g)

    def _nn_grid_m(self) -> float:
        # 1 cm cells up to ~4 M cells (S1-S4: 0.3 M), coarser for large floors (warehouse: 2 cm)
        span = self.points.max(axis=0) - self.points.min(axis=0) + 0.3
        g = self.params.sample_m
        while (span[0] / g) * (span[1] / g) > 4e6:
            g *= 2.0
        return g

    def with_boxes(self, boxes: Sequence[BoxLike]) -> LocalMap:
        """The same walls with another set of static boxes (no rebuild of the wall raster)."""
        return LocalMap(self.walls, boxes, params=self.params, _walls_from=self)

    def on_floor(self, x_m: float, y_m: float) -> bool:
        x0, x1, y0, y1 = self.floor
        return x0 <= x_m <= x1 and y0 <= y_m <= y1

    def nearest(
        self, px: np.ndarray, py: np.ndarray, boxes: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For world points: the nearest map point (qx, qy) and the map's unit normal there (nx, ny)
        (walls: the nearest raster sample; boxes: the exact nearest point of the outline)."""
        ox, oy, g = self._nn_origin
        sx, sy = self._nn.shape
        ix = np.clip(np.rint((px - ox) / g).astype(np.intp), 0, sx - 1)
        iy = np.clip(np.rint((py - oy) / g).astype(np.intp), 0, sy - 1)
        k = self._nn[ix, iy]
        q = self.points[k]
        n = self.normals[k]
        qx, qy, nx, ny = q[:, 0], q[:, 1], n[:, 0], n[:, 1]
        return self._nearest_box(px, py, qx, qy, nx, ny, boxes)

    def _nearest_box(self, px, py, qx, qy, nx, ny, rows=None):
        """Replace the wall answer by a box's where a box outline is nearer; all boxes at once
        (points x boxes arrays). A box's face is the one of the larger excess |d| - half extent
        (the box's signed distance in the L-inf sense); the point's foot on that face's line is
        what point-to-line ICP needs, corners included."""
        b = self.box_rows if rows is None else rows
        if b.shape[0] == 0:
            return qx, qy, nx, ny
        if b.shape[0] > 1:
            # the nearest box per point (squared distance to its outline; inside: to its nearest side)
            ex = np.abs(px[:, None] - b[None, :, 0]) - b[None, :, 2]
            ey = np.abs(py[:, None] - b[None, :, 1]) - b[None, :, 3]
            m = np.maximum(ex, ey)
            d2 = np.where(m < 0.0, m * m, np.square(np.maximum(ex, 0.0)) + np.square(np.maximum(ey, 0.0)))
            b = b[np.argmin(d2, axis=1)]
            dx, dy = px - b[:, 0], py - b[:, 1]
            ex, ey = np.abs(dx) - b[:, 2], np.abs(dy) - b[:, 3]
        else:
            dx, dy = px - b[0, 0], py - b[0, 1]
            ex, ey = np.abs(dx) - b[0, 2], np.abs(dy) - b[0, 3]
        m = np.maximum(ex, ey)
        d2 = np.where(m < 0.0, m * m, np.square(np.maximum(ex, 0.0)) + np.square(np.maximum(ey, 0.0)))
        closer = d2 < (px - qx) ** 2 + (py - qy) ** 2
        if not closer.any():
            return qx, qy, nx, ny
        xface = ex >= ey
        bnx = np.where(xface, np.copysign(1.0, dx), 0.0)
        bny = np.where(xface, 0.0, np.copysign(1.0, dy))
        return (
            np.where(closer, px - bnx * m, qx),
            np.where(closer, py - bny * m, qy),
            np.where(closer, bnx, nx),
            np.where(closer, bny, ny),
        )

    def boxes_near(self, x_m: float, y_m: float, reach_m: float) -> np.ndarray:
        """The rows [cx, cy, hw, hh] of the boxes whose outline comes within reach_m of (x, y)."""
        b = self.box_rows
        if b.shape[0] == 0:
            return b
        gx = np.maximum(np.abs(b[:, 0] - x_m) - b[:, 2], 0.0)
        gy = np.maximum(np.abs(b[:, 1] - y_m) - b[:, 3], 0.0)
        return b[np.hypot(gx, gy) <= reach_m]

    def field(self) -> tuple[np.ndarray, float, float]:
        """(likelihood grid, x origin, y origin): exp(-d^2 / 2 sigma^2) of the distance d from each
        cell to the nearest map cell (AMCL's likelihood field), cells of `grid_m`."""
        if self._field is None:
            g = self.params.grid_m
            x0, x1, y0, y1 = self.floor
            pad = 1.0
            ox, oy = x0 - pad, y0 - pad
            nx = int(math.ceil((x1 - x0 + 2 * pad) / g)) + 1
            ny = int(math.ceil((y1 - y0 + 2 * pad) / g)) + 1
            occ = np.zeros((nx, ny), dtype=bool)
            pts = [self.points]
            for cx, cy, hw, hh in self.box_rows:
                u = np.linspace(-1.0, 1.0, max(2, int(2 * max(hw, hh) / g) + 2))
                pts += [np.column_stack((cx + hw * u, np.full_like(u, cy + s * hh))) for s in (-1, 1)]
                pts += [np.column_stack((np.full_like(u, cx + s * hw), cy + hh * u)) for s in (-1, 1)]
            allp = np.concatenate(pts)
            ix = np.clip(np.round((allp[:, 0] - ox) / g).astype(np.intp), 0, nx - 1)
            iy = np.clip(np.round((allp[:, 1] - oy) / g).astype(np.intp), 0, ny - 1)
            occ[ix, iy] = True
            d = distance_transform_edt(~occ) * g
            s = self.params.sigma_hit_m
            self._field = (np.exp(-0.5 * (d / s) ** 2).astype(np.float32), ox, oy)
        return self._field


@dataclass(frozen=True)
class LocalizeResult:
    """One frame's estimate. `status`: tracking (scan matched), odometry (too little map in view:
    the odometry increment alone), no_returns (no usable laser return: likewise, flagged),
    suspect (the fit disagreed with the robot's recent frames: not applied), lost (the pose is a
    dead-reckoned guess; Module 1 must not use the frame), recovered (a lost robot found again)."""

    x_m: float
    y_m: float
    yaw_rad: float
    status: Status
    inliers: int = 0
    returns: int = 0
    searched: int = 0  # candidate poses the global search scored in this frame

    @property
    def usable(self) -> bool:
        return self.status in USABLE


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a ⊕ b: the pose b given in a's frame, in the world."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], _wrap(a[2] + b[2]))


def between(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a⁻¹ ⊕ b: b in a's frame (the odometry increment from a to b)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, _wrap(b[2] - a[2]))


_RAY_COS_SIN_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def scan_points(ranges_m: np.ndarray, stride: int = 1) -> np.ndarray:
    """Usable returns as points (n, 2) in the robot frame, ray k at k * 360 / len degrees CCW.
    Unusable: non-finite, below the LDS-01's minimum (0 is its "no return"), at or beyond the cap."""
    r = np.asarray(ranges_m, dtype=np.float64).reshape(-1)
    n = r.shape[0]
    cs = _RAY_COS_SIN_CACHE.get(n)
    if cs is None:
        ang = np.arange(n) * (2.0 * math.pi / max(n, 1))
        cs = _RAY_COS_SIN_CACHE.setdefault(n, (np.cos(ang), np.sin(ang)))
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= LASER_MIN_M - 1e-9) & (r < LASER_MAX_M - 1e-4)
    if stride > 1:
        sel = np.zeros(n, dtype=bool)
        sel[::stride] = True
        ok &= sel
    rr = r[ok]
    return np.column_stack((rr * cs[0][ok], rr * cs[1][ok]))


def match(
    pts: np.ndarray,
    prior: tuple[float, float, float],
    lmap: LocalMap,
    params: LocalizeParams = DEFAULT_PARAMS,
    *,
    prior_weight: bool = True,
) -> tuple[tuple[float, float, float], int]:
    """Point-to-line ICP of robot-frame points (n, 2) against the map from `prior`: (pose, inliers).

    Gauss-Newton on (x, y, yaw) with the associations renewed every iteration; the 3 x 3 normal
    equations are summed directly (a few numpy reductions over n points per iteration)."""
    p = params
    px, py = pts[:, 0], pts[:, 1]
    x, y, th = prior
    max_corr2 = p.max_corr_m**2
    # prior term relative to the returns' 1 cm noise (each return weighs 1 at zero residual)
    kx = (0.01 / p.prior_sigma_m) ** 2 if prior_weight else 0.0
    kt = (0.01 / p.prior_sigma_rad) ** 2 if prior_weight else 0.0
    inv_c2 = 1.0 / p.cauchy_m**2
    inliers = 0
    boxes = lmap.boxes_near(x, y, LASER_MAX_M + p.max_corr_m + p.max_jump_m)
    if boxes.shape[0] and p.walls_enough > 0:
        # the walls are known in advance, the twin's boxes only estimated (and a box may have just
        # been moved): with enough wall returns in view the fit uses the walls alone
        c, s = math.cos(th), math.sin(th)
        wpx, wpy = x + c * px - s * py, y + s * px + c * py
        qx, qy, _, _ = lmap.nearest(wpx, wpy, boxes[:0])
        if np.count_nonzero((wpx - qx) ** 2 + (wpy - qy) ** 2 <= max_corr2) >= p.walls_enough:
            boxes = boxes[:0]
    for _ in range(p.iterations):
        c, s = math.cos(th), math.sin(th)
        rx = c * px - s * py
        ry = s * px + c * py
        wpx, wpy = rx + x, ry + y
        qx, qy, nx, ny = lmap.nearest(wpx, wpy, boxes)
        ex, ey = wpx - qx, wpy - qy
        ok = ex * ex + ey * ey <= max_corr2
        if not ok.all():
            if not ok.any():
                return (x, y, th), 0
            rx, ry, nx, ny, ex, ey = rx[ok], ry[ok], nx[ok], ny[ok], ex[ok], ey[ok]
        r = nx * ex + ny * ey
        a = np.abs(r)
        inliers = int(np.count_nonzero(a < p.inlier_m))
        jt = ny * rx - nx * ry
        w = 1.0 / (1.0 + r * r * inv_c2)
        wx, wy, wt = w * nx, w * ny, w * jt
        h = np.array(
            [
                [wx @ nx + kx, wx @ ny, wx @ jt],
                [0.0, wy @ ny + kx, wy @ jt],
                [0.0, 0.0, wt @ jt + kt],
            ]
        )
        h[1, 0], h[2, 0], h[2, 1] = h[0, 1], h[0, 2], h[1, 2]
        g = np.array(
            [
                wx @ r + kx * (x - prior[0]),
                wy @ r + kx * (y - prior[1]),
                wt @ r + kt * _wrap(th - prior[2]),
            ]
        )
        try:
            step = np.linalg.solve(h, g)
        except np.linalg.LinAlgError:
            break
        x, y, th = x - float(step[0]), y - float(step[1]), _wrap(th - float(step[2]))
        if abs(step[0]) + abs(step[1]) + abs(step[2]) < p.tol_m:
            break
    return (x, y, th), inliers


def search(
    pts: np.ndarray,
    around: tuple[float, float, float],
    radius_m: float,
    lmap: LocalMap,
    params: LocalizeParams = DEFAULT_PARAMS,
) -> tuple[list[tuple[float, float, float]], int, float]:
    """Candidate poses within `radius_m` of `around` (on the floor, every yaw), scored by the
    likelihood field: the best `search_refine` distinct ones, best first, how many were scored,
    and the position step used (it grows with the window to keep within `max_candidates`)."""
    p = params
    field, ox, oy = lmap.field()
    if pts.shape[0] == 0:
        return [], 0, p.search_step_m
    k = min(p.search_beams, pts.shape[0])
    sel = pts[np.linspace(0, pts.shape[0] - 1, k).round().astype(np.intp)]
    yaws = np.arange(-math.pi, math.pi, p.search_yaw_step_rad)
    step = p.search_step_m
    while True:
        offs = np.arange(-radius_m, radius_m + 1e-9, step)
        gx, gy = np.meshgrid(around[0] + offs, around[1] + offs, indexing="ij")
        keep = np.hypot(gx - around[0], gy - around[1]) <= radius_m + 1e-9
        x0, x1, y0, y1 = lmap.floor
        keep &= (gx > x0) & (gx < x1) & (gy > y0) & (gy < y1)
        cx, cy = gx[keep], gy[keep]
        if cx.size * yaws.size <= p.max_candidates or step > radius_m:
            break
        step *= 1.5
    if cx.size == 0:
        return [], 0, step
    c, s = np.cos(yaws), np.sin(yaws)  # (Y,)
    # beam end points for every (position, yaw, beam): (P, Y, K)
    bx = c[:, None] * sel[None, :, 0] - s[:, None] * sel[None, :, 1]  # (Y, K)
    by = s[:, None] * sel[None, :, 0] + c[:, None] * sel[None, :, 1]
    g = p.grid_m
    nx, ny = field.shape
    ix = np.round((cx[:, None, None] + bx[None] - ox) / g).astype(np.intp)
    iy = np.round((cy[:, None, None] + by[None] - oy) / g).astype(np.intp)
    np.clip(ix, 0, nx - 1, out=ix)
    np.clip(iy, 0, ny - 1, out=iy)
    score = field[ix, iy].sum(axis=2)  # (P, Y)
    flat = np.argsort(score, axis=None)[::-1]
    out: list[tuple[float, float, float]] = []
    for f in flat[: 50 * p.search_refine]:
        pi, yi = divmod(int(f), yaws.size)
        cand = (float(cx[pi]), float(cy[pi]), float(yaws[yi]))
        if all(
            math.hypot(cand[0] - o[0], cand[1] - o[1]) > 2 * step
            or abs(_wrap(cand[2] - o[2])) > 2 * p.search_yaw_step_rad
            for o in out
        ):
            out.append(cand)
            if len(out) >= p.search_refine:
                break
    return out, int(cx.size * yaws.size), step


class Localizer:
    """One robot's pose estimate across frames (see the module docstring)."""

    def __init__(
        self,
        start: tuple[float, float, float],
        params: LocalizeParams = DEFAULT_PARAMS,
        *,
        lost: bool = False,
    ):
        if not all(math.isfinite(v) for v in start):
            raise ValueError(f"localizer start pose must be finite, got {start}")
        self.params = params
        self.pose = (float(start[0]), float(start[1]), _wrap(float(start[2])))
        self.odom: tuple[float, float, float] | None = None  # the odometry pose of the last frame
        self.baseline = 0.0  # EMA of the inlier count of applied fits
        self.suspect = 0  # suspect frames in a row
        self.lost = lost
        self.lost_frames = 0
        self.status: Status = "lost" if lost else "odometry"
        self._map: LocalMap | None = None

    def update(
        self, odom: tuple[float, float, float], ranges_m: np.ndarray, lmap: LocalMap
    ) -> LocalizeResult:
        """One frame: the robot's odometry pose and its laser ranges (ray k at k degrees CCW)."""
        p = self.params
        self._map = lmap
        if not all(math.isfinite(v) for v in odom):
            # a non-finite odometry pose carries no increment: keep the estimate where it is
            return self._result("lost" if self.lost else "no_returns", 0, 0)
        odom = (float(odom[0]), float(odom[1]), _wrap(float(odom[2])))
        prior = self.pose if self.odom is None else compose(self.pose, between(self.odom, odom))
        self.odom = odom
        self.pose = prior
        try:
            pts = scan_points(ranges_m, p.stride)
        except (TypeError, ValueError):
            pts = np.zeros((0, 2))
        if pts.shape[0] == 0:
            return self._result("lost" if self.lost else "no_returns", 0, 0)
        if self.lost:
            return self._recover(pts, prior)
        est, inl = match(pts, prior, lmap, p)
        jump = math.hypot(est[0] - prior[0], est[1] - prior[1])
        djaw = abs(_wrap(est[2] - prior[2]))
        if inl < p.min_inliers and self.baseline < p.baseline_min:
            return self._result("odometry", inl, pts.shape[0])  # too little known map in view
        weak = self.baseline >= p.baseline_min and inl < p.lost_ratio * self.baseline
        if weak or jump > p.max_jump_m or djaw > p.max_jump_rad or inl < p.min_inliers:
            self.suspect += 1
            if self.suspect >= p.lost_after:
                self.lost, self.lost_frames = True, 0
                return self._recover(pts, prior)
            return self._result("suspect", inl, pts.shape[0])
        self.suspect = 0
        self.pose = est
        self.baseline += p.baseline_gain * (inl - self.baseline) if self.baseline > 0 else inl
        return self._result("tracking", inl, pts.shape[0])

    def _recover(self, pts: np.ndarray, prior: tuple[float, float, float]) -> LocalizeResult:
        p = self.params
        self.lost_frames += 1
        # the window widens frame by frame, up to `search_max_radius_m`, then stays (a large floor
        # searched at once would need steps too coarse for ICP to converge from)
        radius = min(p.search_radius_m * self.lost_frames, p.search_max_radius_m)
        lmap = self._map
        assert lmap is not None
        cands, scored, step = search(pts, prior, radius, lmap, p)
        need = max(p.min_inliers, p.accept_ratio * self.baseline)
        best: tuple[tuple[float, float, float], int] | None = None
        # a candidate is within half a step of its pose: associate that far while refining it
        wide = replace(p, max_corr_m=max(p.max_corr_m, step))
        for cand in [prior, *cands]:
            est, _ = match(pts, cand, lmap, wide, prior_weight=False)
            est, inl = match(pts, est, lmap, p, prior_weight=False)
            if inl < need:
                continue
            if best is None or inl > best[1] * 1.05:
                best = (est, inl)
            elif inl >= best[1] * 0.95:
                # as good as the best (a symmetric floor): the one nearer the dead-reckoned pose
                if math.hypot(est[0] - prior[0], est[1] - prior[1]) < math.hypot(
                    best[0][0] - prior[0], best[0][1] - prior[1]
                ):
                    best = (est, max(inl, best[1]))
        if best is None:
            return self._result("lost", 0, pts.shape[0], scored)
        self.pose = best[0]
        self.lost, self.suspect, self.lost_frames = False, 0, 0
        self.baseline = float(best[1])
        return self._result("recovered", best[1], pts.shape[0], scored)

    def _result(self, status: Status, inliers: int, returns: int, searched: int = 0) -> LocalizeResult:
        self.status = status
        x, y, th = self.pose
        return LocalizeResult(x, y, th, status, inliers, returns, searched)
