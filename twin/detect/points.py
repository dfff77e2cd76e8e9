"""Step 1 (Sec. 4.1): each sensor's readings to world points.

The laser's polar readings go through the robot pose (Eq. 1); the camera's columns are
back-projected through the pinhole model with their z-depths. Points are kept as rows (2, n),
x and y each contiguous, all the way through static map removal, grouping and boxes.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from twin.sensors import CAMERA_MAX_M, LASER_MAX_M, LASER_MIN_M, LASER_RAYS, camera_column_angles

_LASER_STEP_RAD = 2.0 * math.pi / LASER_RAYS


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
