"""Steps 1-4 per sensor: the laser's and the camera's objects, and their boxes by either method."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from twin.detect.boxes_improved import _box_improved
from twin.detect.boxes_paper import camera_box_paper
from twin.detect.grouping import Cluster, _clusters, _Object, _public
from twin.detect.params import _DEFAULT_PARAMS, METHODS, Detection, DetectParams, Method, _camera_params
from twin.detect.points import _LASER_STEP_RAD, _camera_points, _laser_points, column_angles
from twin.detect.static_map import StaticMap, _kept
from twin.sensors import CAMERA_FOV_RAD, CAMERA_MAX_M, LASER_MAX_M, LASER_MIN_M, LASER_RAYS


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
