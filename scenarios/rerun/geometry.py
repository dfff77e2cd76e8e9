"""Sensor frames -> world points for drawing: pure functions of a pose and the ranges received.

A reading at a sensor's cap (twin/sensors.py: LDS-01 3.5 m, depth camera 100 m) means "nothing
within range" and is not drawn. The camera row is decimated to at most CAMERA_MAX_POINTS columns,
so a 1920-column row keeps the .rrd small.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from twin.sensors import CAMERA_FOV_RAD, CAMERA_MAX_M, LASER_MAX_M

CAMERA_MAX_POINTS = 240


def laser_points(x_m: float, y_m: float, yaw_rad: float, ranges_m: np.ndarray) -> np.ndarray:
    """(n_hits, 2) world points of a scan whose ray k points at yaw + k * 360/n degrees, CCW."""
    ranges = np.asarray(ranges_m, dtype=np.float64)
    angles = yaw_rad + np.arange(ranges.size) * (2.0 * math.pi / max(ranges.size, 1))
    hit = ranges < LASER_MAX_M - 1e-4
    r, a = ranges[hit], angles[hit]
    return np.stack([x_m + r * np.cos(a), y_m + r * np.sin(a)], axis=1)


@lru_cache(maxsize=8)
def camera_columns(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Decimated column indices of an n-column row and their ray tangents (pinhole, column 0 on
    the left). Cached per width: the arrays are shared, do not write to them."""
    stride = max(1, math.ceil(n / CAMERA_MAX_POINTS))
    idx = np.arange(0, n, stride)
    focal_px = (n / 2.0) / math.tan(CAMERA_FOV_RAD / 2.0)
    return idx, (n / 2.0 - (idx + 0.5)) / focal_px


def camera_points(x_m: float, y_m: float, yaw_rad: float, depth_m: np.ndarray) -> np.ndarray:
    """(n_hits, 2) world points of a depth row (z-depth per column, left to right)."""
    depth = np.asarray(depth_m, dtype=np.float64)
    idx, tans = camera_columns(depth.size)
    z = depth[idx]
    ok = z < CAMERA_MAX_M - 1e-3
    z, t = z[ok], tans[ok]
    # Column ray (1, tan) in the robot frame; its parameter is the z-depth (twin/sensors.py).
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.stack([x_m + z * (c - t * s), y_m + z * (s + t * c)], axis=1)
