"""Step 4, the paper's method (Sec. 4.1.1, 4.1.2): the min/max laser box and the camera's Eqs. 2-4."""

from __future__ import annotations

import math

import numpy as np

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
