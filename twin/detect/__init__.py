"""Module 1 of DARWIN's edge (Sec. 4.1): obstacle boxes from one robot's laser and depth-camera frame.

Every detection is an axis-aligned box (c_x, c_y, d_1, d_2) in world coordinates, d_1 along x and
d_2 along y (Sec. 4.1.1); `Detection` carries them as `cx_m, cy_m, w_m, h_m` like `twin.scenario.Box`.

The package is laid out by stage; each sensor runs steps 1-4, vectorised over rays / columns:
1. `points`: the laser's polar readings through the robot pose (Eq. 1); the camera's columns
   back-projected through the pinhole model with their z-depths;
2. `static_map`: points within `wall_tol_m` of a known wall removed (Sec. 4.1: the map is known in
   advance), and points on other robots when their positions are passed;
3. `grouping` (and `merge`): a new object starts wherever consecutive rays (columns) are not
   neighbours, or their points are farther apart than a gap that grows with the ray spacing;
   objects whose boxes nearly touch are then merged (a box split by one dropped ray is one box);
4. one box per object, by one of two methods, side by side:
   - `boxes_paper` ("paper"): laser min/max along each axis (Sec. 4.1.1); camera edge pixels
     p1, p2, p3 with Eqs. 2-4 (`camera_box_paper` documents our reading of them);
   - `boxes_improved` ("improved"): the visible faces, the silhouette edges placed within the
     interval to the first ray that missed, and the shelf-size prior (Sec. 5.1: 0.56 x 0.77 m) for
     an axis the sensor cannot see. This fixes the paper's one-visible-face failure (a slim box,
     IoU 0.0192 at (0.75, -1.25) in S2) and the camera's perspective error;
   `pipeline` chains steps 1-4 per sensor (`detect_laser`, `detect_camera`);
5. `fusion` (Sec. 4.1.3): laser at close range, camera at far range, switching at `switch_range_m`
   (measured, docs/detection.md); `detect_frame` runs all of it on one frame.
`params` holds the tuning (`DetectParams`, `params_for`) and the result type (`Detection`).

API (stable; the edge calls it on every frame): import it from `twin.detect`, not from the stage
modules, whose names with a leading underscore are shared inside the package only.
`StaticMap(walls_array(map.all_walls()))` once, then `detect_frame(x, y, yaw, laser (360,),
camera (W,) or None, static_map, method=..., params=..., exclude_circles=other robots (K, 3))
-> list[Detection]`. `detect_laser` / `detect_camera` run one sensor. Bad frames raise ValueError
naming the cause. `twin.twin_instance.observe` wraps all of it for several robots and the tracker.
"""

from __future__ import annotations

from twin.detect.boxes_improved import box_improved
from twin.detect.boxes_paper import box_minmax, camera_box_paper
from twin.detect.fusion import detect_frame, fuse
from twin.detect.grouping import Cluster
from twin.detect.grouping import _gap_m as _gap_m  # the golden tests check the fast paths against it
from twin.detect.grouping import _segment_runs as _segment_runs
from twin.detect.merge import _continues as _continues
from twin.detect.merge import _merge_boxes as _merge_boxes
from twin.detect.params import METHODS, SHELF_SIZE_M, Detection, DetectParams, Method, params_for
from twin.detect.pipeline import camera_objects, detect_camera, detect_laser, laser_objects
from twin.detect.points import _LASER_STEP_RAD as _LASER_STEP_RAD
from twin.detect.points import camera_points, column_angles, laser_points
from twin.detect.static_map import StaticMap, static_mask, walls_array
from twin.sensors import CAMERA_FOV_RAD as CAMERA_FOV_RAD

__all__ = [
    "METHODS",
    "SHELF_SIZE_M",
    "Cluster",
    "DetectParams",
    "Detection",
    "Method",
    "StaticMap",
    "box_improved",
    "box_minmax",
    "camera_box_paper",
    "camera_objects",
    "camera_points",
    "column_angles",
    "detect_camera",
    "detect_frame",
    "detect_laser",
    "fuse",
    "laser_objects",
    "laser_points",
    "params_for",
    "static_mask",
    "walls_array",
]
