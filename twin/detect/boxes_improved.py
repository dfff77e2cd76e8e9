"""Step 4, the improved method: a box from the visible faces, silhouette edges and the size prior."""

from __future__ import annotations

import math

import numpy as np

from twin.detect.boxes_paper import _col_min_max
from twin.detect.params import DetectParams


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
    xf, yf, has_x, has_y = _faces(xs, ys, bounds, x_side, y_side, tol2)
    if not has_x and not has_y:
        return (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, False  # box_minmax
    first, last = (float(xs[0]), float(ys[0])), (float(xs[-1]), float(ys[-1]))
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


def _faces(
    xs: np.ndarray,
    ys: np.ndarray,
    bounds: tuple[float, float, float, float],
    x_side: int,
    y_side: int,
    tol2: float,
) -> tuple[float, float, bool, bool]:
    """The faces the robot sees: each face's line (x = xf, y = yf; NaN: none) and whether it is real.

    x_side / y_side: -1 when the low face (west / south) faces the robot, 1 the high one, 0 none.
    A face point lies within tol2 of the extreme coordinate on that side.
    """
    x0, x1, y0, y1 = bounds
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
    return xf, yf, has_x, has_y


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
