"""The known map as `twin.localize` uses it (`LocalMap`: walls sampled with their normals and a
nearest-sample raster, the static twin boxes in closed form, the global search's likelihood field)
and the localizer's tuning (`LocalizeParams`). The method is `twin.localize`'s module docstring.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from twin.similarity import BoxLike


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
