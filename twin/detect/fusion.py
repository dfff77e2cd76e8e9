"""Step 5 (Sec. 4.1.3): fusion, laser at close range and camera at far range; Module 1 on one frame."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from twin.detect.params import _DEFAULT_PARAMS, Detection, DetectParams, Method
from twin.detect.pipeline import detect_camera, detect_laser
from twin.detect.static_map import StaticMap


def _overlaps(a: Detection, b: Detection, margin_m: float = 0.05) -> bool:
    return (
        abs(a.cx_m - b.cx_m) <= (a.w_m + b.w_m) / 2 + margin_m
        and abs(a.cy_m - b.cy_m) <= (a.h_m + b.h_m) / 2 + margin_m
    )


def fuse(
    laser: Sequence[Detection], camera: Sequence[Detection], *, switch_range_m: float
) -> list[Detection]:
    """Sec. 4.1.3: one detection per object; the laser's below switch_range_m, the camera's above.

    Laser and camera detections of one object are paired by overlap. An object only one sensor
    saw (outside the camera's FoV, or beyond the laser's 3.5 m) keeps that sensor's detection. A
    detection that is only a lower bound (`partial`: cut by the image border, occluded on both sides)
    never replaces a complete one.
    """
    out: list[Detection] = []
    used: set[int] = set()
    for ld in laser:
        match = None
        for j, cd in enumerate(camera):
            if j not in used and _overlaps(ld, cd):
                match = j
                break
        if match is None:
            out.append(ld)
            continue
        used.add(match)
        cd = camera[match]
        if ld.partial != cd.partial:
            out.append(cd if ld.partial else ld)  # a complete box beats a lower bound
        else:
            out.append(ld if min(ld.range_m, cd.range_m) < switch_range_m else cd)
    out.extend(cd for j, cd in enumerate(camera) if j not in used)
    return out


def detect_frame(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    laser_m: np.ndarray,
    camera_m: np.ndarray | None,
    walls: np.ndarray | StaticMap,
    *,
    method: Method = "improved",
    params: DetectParams | None = None,
    exclude_circles: np.ndarray | None = None,
    angles_rad: np.ndarray | None = None,
) -> list[Detection]:
    """Module 1 on one robot frame: laser, camera (optional) and their fusion."""
    p = params or _DEFAULT_PARAMS
    ld = detect_laser(
        x_m, y_m, yaw_rad, laser_m, walls, method=method, params=p, exclude_circles=exclude_circles
    )
    if camera_m is None:
        return ld
    cd = detect_camera(
        x_m,
        y_m,
        yaw_rad,
        camera_m,
        walls,
        method=method,
        params=p,
        exclude_circles=exclude_circles,
        angles_rad=angles_rad,
    )
    return fuse(ld, cd, switch_range_m=p.switch_range_m)
