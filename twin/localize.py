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
so it needs no random numbers). The map and the tuning are in `twin.localmap`; their names stay
importable from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from twin.localmap import DEFAULT_PARAMS, LocalizeParams, LocalMap  # noqa: F401 - re-exported
from twin.sensors import LASER_MAX_M, LASER_MIN_M

Status = Literal["tracking", "odometry", "no_returns", "suspect", "lost", "recovered"]
# The statuses whose pose Module 1 may use: every one but "lost" (its pose is a guess).
USABLE: frozenset[str] = frozenset({"tracking", "odometry", "no_returns", "suspect", "recovered"})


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
