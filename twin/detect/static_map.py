"""Step 2 (Sec. 4.1): static map removal, the known walls (and other robots) taken out of a frame.

Points within `DetectParams.wall_tol_m` of a wall go (the map is known in advance), and so do
points on other robots when their circles are passed.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from twin.detect.params import DetectParams
from twin.scenario import Wall


def walls_array(walls: Iterable[Wall]) -> np.ndarray:
    """The static map (Sec. 4.1) as (N, 4) [x1, y1, x2, y2]; pass `MapSpec.all_walls()`."""
    rows = [(w.x1_m, w.y1_m, w.x2_m, w.y2_m) for w in walls]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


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


def _kept(
    xy: np.ndarray, walls: np.ndarray | StaticMap, p: DetectParams, circles: np.ndarray | None
) -> np.ndarray:
    """Step 2: positions of the points (rows (2, n)) that are neither on the static map nor on a robot."""
    removed = StaticMap.of(walls).near_rows(xy, p.wall_tol_m)
    if circles is not None and len(circles):
        removed |= _circle_mask(xy, circles, p.robot_tol_m)
    return (~removed).nonzero()[0]
