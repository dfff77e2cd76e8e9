"""What Module 1 is tuned by and what it returns: `DetectParams`, `params_for` and `Detection`."""

from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass, replace
from typing import Literal

from twin.scenario import Scenario

Method = Literal["paper", "improved"]
METHODS: tuple[Method, ...] = ("paper", "improved")
SHELF_SIZE_M = (0.56, 0.77)  # Sec. 5.1: shelves are 0.56 x 0.77 x 0.88 m (w along x, h along y in S1-S4)


@dataclass(frozen=True)
class DetectParams:
    """Tuning of Module 1. Defaults are measured on S2 (docs/detection.md) unless they cite the paper."""

    wall_tol_m: float = 0.05  # 5 sigma of the LDS-01's 1 cm noise: a wall point is never kept
    robot_tol_m: float = 0.05  # margin around other robots' circles
    # Grouping: the adaptive breakpoint rule (Borges & Aldon 2004): neighbouring points of one face seen
    # at incidence lambda lie r sin(dphi) / sin(lambda - dphi) apart; farther means a new object.
    gap_min_m: float = 0.12  # below a TurtleBot's width: no robot fits between two parts of one object
    gap_lambda_rad: float = math.radians(6.0)  # faces seen more obliquely than this may split
    gap_max_m: float = 0.45  # ... but never join across an aisle a robot could use
    noise_m: float = 0.01  # LDS-01 ranging noise, 1 sigma (RobotModel.laser_noise_m); 3 sigma is added
    merge_m: float = 0.06  # boxes closer than this are one object
    min_points: int = 3  # fewer points are noise (a far shelf still returns ~9 rays at 3.4 m)
    camera_min_columns: int = 12  # 1920 columns are dense: a shelf at 10 m still covers ~80
    size_prior_m: tuple[float, float] | None = SHELF_SIZE_M  # improved method only; None: no prior
    snap_tol_m: float = 0.04  # a measured extent this close to the prior is taken as the prior
    face_tol_m: float = 0.03  # points this close to a face line belong to that face (3 sigma)
    max_edge_extension_m: float = 0.15  # cap on the silhouette-edge correction at grazing rays
    # Sec. 4.1.3: laser below, camera above. Measured on S2 (`darwin experiment fig9`, docs/detection.md):
    # with 1 cm camera noise the camera's median IoU passes the laser's from 0.5 m, but by < 0.01
    # up to 3 m; with 3 cm it never does within 3.5 m. Beyond 3 m the laser's faces thin out (grazing
    # rays, the 3.5 m cap) and the camera leads clearly, so the switch sits there.
    switch_range_m: float = 3.0

    def __post_init__(self) -> None:
        for name in ("wall_tol_m", "robot_tol_m", "gap_min_m", "merge_m", "snap_tol_m", "face_tol_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"DetectParams.{name} = {value!r}: must be finite and >= 0")
        if not math.isfinite(self.switch_range_m) or self.switch_range_m < 0.0:
            raise ValueError(f"DetectParams.switch_range_m = {self.switch_range_m!r}: must be >= 0")
        if self.min_points < 1:
            raise ValueError(f"DetectParams.min_points = {self.min_points!r}: must be >= 1")
        if self.size_prior_m is not None and not all(s > 0.0 for s in self.size_prior_m):
            raise ValueError(f"DetectParams.size_prior_m = {self.size_prior_m!r}: sizes must be > 0")


def params_for(scenario: Scenario, **overrides: object) -> DetectParams:
    """DetectParams whose size prior is the scenario's most common obstacle footprint.

    The prior stands for the shelf catalogue known in advance (Sec. 5.1: one shelf type in S1-S4);
    a warehouse of 1.2 x 4.0 m racks needs its own. Without obstacles the S1-S4 shelf is kept.
    Footprints are counted without orientation (the improved box tries both).
    """
    sizes = Counter(tuple(sorted((round(b.w_m, 3), round(b.h_m, 3)))) for b in scenario.obstacles)
    prior = SHELF_SIZE_M
    if sizes:
        a, b = sizes.most_common(1)[0][0]
        prior = (a, b)
    return replace(DetectParams(size_prior_m=prior), **overrides)  # type: ignore[arg-type]


_DEFAULT_PARAMS = DetectParams()  # frozen: one shared instance saves its validation per frame


@functools.lru_cache(maxsize=16)
def _camera_params(p: DetectParams) -> DetectParams:
    """The camera's grouping needs more columns per object than the laser needs rays."""
    return replace(p, min_points=max(p.min_points, p.camera_min_columns))


@dataclass(frozen=True)
class Detection:
    """One detected obstacle: centre, extents along x (d_1) and y (d_2), and where it came from."""

    cx_m: float
    cy_m: float
    w_m: float  # d_1, along x
    h_m: float  # d_2, along y
    source: Literal["laser", "camera"]
    method: Method
    range_m: float  # distance from the robot to the object's nearest point
    n_points: int
    # The box is only a lower bound: the object runs off the camera image, or (improved method) an
    # extent is open on a side and the prior did not fit (occluded on both sides, a few far points).
    # The tracker takes it as evidence of presence only; fusion prefers the other sensor's box.
    partial: bool = False

    @property
    def d1_m(self) -> float:
        return self.w_m

    @property
    def d2_m(self) -> float:
        return self.h_m

    def as_dict(self) -> dict[str, float | str]:
        return {"cx": self.cx_m, "cy": self.cy_m, "d1": self.w_m, "d2": self.h_m, "source": self.source}
