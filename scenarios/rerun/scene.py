"""The static scene of a recording: the scenario as plain data (`SceneInfo`), colours, the floor,
walls and APs (logged once, `static=True`: a fact of the run, not of a tick) and the per-AP SNR heat maps.

Coordinates: every entity is logged in the scenario's metres, x right and y up. Rerun's 2D views
draw y down, so one static `Transform3D` on `world` flips y for display and the map view uses `/`
as its origin; the stored positions stay the true ones (a query of the .rrd reads metres).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr

from proto.messages import Obstacle
from scenarios.rerun.paths import ap_path, heatmap_path, map_path

# Colours (RGB). Truth in grey, the twin's boxes in orange, so the two read apart on the map.
WALL_RGB = (200, 200, 200)
TRUTH_RGB = (170, 170, 170)
TWIN_RGB = (255, 140, 0)
AP_RGB = (80, 160, 255)
LASER_RGB = (255, 60, 60)
CAMERA_RGB = (60, 220, 255)
ROBOT_PALETTE = (
    (46, 204, 113),
    (231, 76, 60),
    (155, 89, 182),
    (241, 196, 15),
    (26, 188, 156),
    (230, 126, 34),
    (52, 152, 219),
    (236, 240, 241),
)


@dataclass(frozen=True)
class ApInfo:
    id: str
    x_m: float
    y_m: float


@dataclass(frozen=True)
class RobotInfo:
    id: str
    start_x_m: float
    start_y_m: float
    start_yaw_rad: float
    target_x_m: float
    target_y_m: float


@dataclass(frozen=True)
class SceneInfo:
    """What the recording needs to know of a scenario, as plain data (built once by the sink)."""

    name: str
    bounds_m: tuple[float, float, float, float]  # x_min, x_max, y_min, y_max
    walls_m: tuple[tuple[float, float, float, float], ...]  # interior walls x1, y1, x2, y2
    aps: tuple[ApInfo, ...]
    robots: tuple[RobotInfo, ...]
    obstacles: tuple[Obstacle, ...]  # the scenario's own layout (world keeper's revision 0)
    dt_s: float = 0.1
    robot_radius_m: float = 0.105
    target_radius_m: float = 0.2

    def __post_init__(self) -> None:
        x0, x1, y0, y1 = self.bounds_m
        if not (x0 < x1 and y0 < y1) or not all(math.isfinite(v) for v in self.bounds_m):
            raise ValueError(f"scene {self.name}: bounds_m {self.bounds_m} must be finite with min < max")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"scene {self.name}: dt_s {self.dt_s} must be > 0")
        ap_ids = [a.id for a in self.aps]
        if len(set(ap_ids)) != len(ap_ids):
            raise ValueError(f"scene {self.name}: duplicate AP ids {ap_ids}")

    @classmethod
    def from_scenario(cls, sc: Any) -> SceneInfo:
        """Read a `twin.scenario.Scenario` by its attributes (any object of that shape will do)."""
        m = sc.map
        return cls(
            name=sc.name,
            bounds_m=(m.x_min_m, m.x_max_m, m.y_min_m, m.y_max_m),
            walls_m=tuple((w.x1_m, w.y1_m, w.x2_m, w.y2_m) for w in m.walls),
            aps=tuple(ApInfo(a.id, a.x_m, a.y_m) for a in sc.aps),
            robots=tuple(
                RobotInfo(r.id, r.start.x_m, r.start.y_m, r.start.yaw_rad, r.target.x_m, r.target.y_m)
                for r in sc.robots
            ),
            obstacles=tuple(
                Obstacle(id=b.id, cx_m=b.cx_m, cy_m=b.cy_m, w_m=b.w_m, h_m=b.h_m, height_m=b.height_m)
                for b in sc.obstacles
            ),
            dt_s=sc.dt_s,
            robot_radius_m=sc.robot_model.radius_m,
            target_radius_m=sc.robot_model.target_radius_m,
        )

    def ap_index(self, ap_id: str) -> int:
        """1-based position of an AP in the scenario (the association plot's y value); 0 if unknown."""
        for k, a in enumerate(self.aps):
            if a.id == ap_id:
                return k + 1
        return 0


def packed(rgb: Sequence[int], alpha: int = 255) -> np.ndarray:
    """0xRRGGBBAA as a one-element uint32 array: rerun's fast path (no per-call colour parsing)."""
    r, g, b = (int(c) for c in rgb[:3])
    a = int(rgb[3]) if len(rgb) > 3 else alpha
    return np.array([(r << 24) | (g << 16) | (b << 8) | a], dtype=np.uint32)


def robot_rgb(robot_id: str, scene: SceneInfo | None = None) -> tuple[int, int, int]:
    ids = [r.id for r in scene.robots] if scene is not None else []
    k = ids.index(robot_id) if robot_id in ids else sum(map(ord, robot_id))
    return ROBOT_PALETTE[k % len(ROBOT_PALETTE)]


def log_static_scene(rec: rr.RecordingStream, scene: SceneInfo) -> None:
    """Floor, walls, APs and the y-up display flip, once, `static=True`: facts of the run, not of a tick."""
    rec.log("world", rr.Transform3D(mat3x3=[[1, 0, 0], [0, -1, 0], [0, 0, 1]]), static=True)
    x0, x1, y0, y1 = scene.bounds_m
    floor = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    strips = [floor] + [[[a, b], [c, d]] for a, b, c, d in scene.walls_m]
    rec.log(
        map_path(),
        rr.LineStrips2D(strips, colors=[WALL_RGB], radii=[0.03], draw_order=10.0),
        static=True,
    )
    for ap in scene.aps:
        rec.log(
            ap_path(ap.id),
            rr.Points2D([[ap.x_m, ap.y_m]], radii=[0.09], colors=[AP_RGB], labels=[ap.id], draw_order=40.0),
            static=True,
        )


def snr_rgb(snr_db: np.ndarray, lo_db: float = 0.0, hi_db: float = 30.0) -> np.ndarray:
    """A dark-blue -> green -> yellow ramp over [lo, hi] dB (Table 4 spans about 0-30 dB)."""
    anchors = np.array([[30, 20, 90], [30, 120, 160], [60, 190, 90], [250, 230, 40]], dtype=np.float64)
    u = np.clip((np.asarray(snr_db, dtype=np.float64) - lo_db) / (hi_db - lo_db), 0.0, 1.0)
    pos = u * (len(anchors) - 1)
    k = np.minimum(pos.astype(np.int64), len(anchors) - 2)
    frac = (pos - k)[..., None]
    return (anchors[k] * (1.0 - frac) + anchors[k + 1] * frac).astype(np.uint8)


def log_heatmaps(
    rec: rr.RecordingStream,
    ap_ids: Sequence[str],
    xs_m: np.ndarray,
    ys_m: np.ndarray,
    mean_db: np.ndarray,
    outage_db: float | None = None,
) -> None:
    """One static SNR heat map per AP (mean of the campaign's samples per grid point, Fig. 7).

    `mean_db` is (n_ap, nx, ny) as `twin.replay.RadioTwin.mean_map_db`. Each AP's map is an RGB
    image, one pixel per grid cell, scaled into metres by a transform; cells in outage (Eq. 12:
    mean SNR < lambda) are drawn at a third of their brightness so the dead zones read at a glance.
    """
    xs = np.asarray(xs_m, dtype=np.float64)
    ys = np.asarray(ys_m, dtype=np.float64)
    grid = np.asarray(mean_db, dtype=np.float64)
    if grid.shape != (len(ap_ids), xs.size, ys.size):
        raise ValueError(
            f"heat map shape {grid.shape} does not match {len(ap_ids)} APs x {xs.size} x {ys.size} grid"
        )
    if not np.isfinite(grid).all():
        raise ValueError("heat map holds non-finite SNR values")
    if (
        xs.size > 1
        and not np.allclose(np.diff(xs), xs[1] - xs[0])
        or ys.size > 1
        and not np.allclose(np.diff(ys), ys[1] - ys[0])
    ):
        raise ValueError("heat map grid must be evenly spaced in x and in y")
    dx = float(xs[1] - xs[0]) if xs.size > 1 else 0.5
    dy = float(ys[1] - ys[0]) if ys.size > 1 else 0.5
    # One pixel per grid point, placed by a transform: pixel (u, v) covers the cell around
    # (xs[u], ys[v]), so image row v is the v-th y (the flip on "world" puts high y on top).
    to_metres = rr.Transform3D(translation=[xs[0] - dx / 2, ys[0] - dy / 2, 0.0], scale=[dx, dy, 1.0])
    for k, aid in enumerate(ap_ids):
        snr = grid[k].T  # (ny, nx)
        rgb = snr_rgb(snr)
        if outage_db is not None:
            rgb = np.where((snr < outage_db)[..., None], (rgb // 3).astype(np.uint8), rgb)
        rec.log(heatmap_path(aid), to_metres, rr.Image(rgb, draw_order=-10.0), static=True)
