"""The physical world of one run: walls, boxes and robots in a pymunk space, plus their sensors.

Pure and seeded (no I/O, no clock): the robot agent process and the training environment
(`edge/env.py`) drive the same class, so a policy is trained on exactly the world it meets live.

Drive model (TurtleBot3 Burger): a differential-drive robot is a circle of
`robot_model.radius_m`; a command (lv, av) is clipped to lv in [0, lv_max] and av in
[-av_max, av_max] and held for dt_s, so the centre moves along an exact circular arc (unicycle
model). The arc is cut into substeps no longer than a quarter of the radius; at the end of each
substep pymunk's spatial index answers "does the robot's circle overlap anything?" (a point query
at the centre within the radius, which is exact for circles). Because a substep is shorter than the
radius, a centre can never cross a zero-thickness wall between two checks: no pass-through at any
speed. A contact with anything (wall, box, another robot) is a collision: the contact instant is
found by bisection on the substep (to ~1e-8 m), the robot is put there, its velocity becomes zero
and it stays stopped until it is removed and added again (a reset). No impulse solver is run: in
DARWIN a contact ends the trial (Table 3's collision term), so there is nothing to bounce.

Sensing: the laser and camera of `twin/sensors.py` see walls and boxes as segments (prepared once
per layout) and every other robot as a circle of the robot radius.

Determinism: robots move in the order they were added, every computation is plain float64 and the
pymunk queries are read-only, so the same inputs give float-identical outputs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
import pymunk

from twin.geometry import box_segments, wall_segments
from twin.scenario import Box, Point2D, Pose2D, Scenario
from twin.sensors import PreparedSegments, SensorRig, cast_raw, finish_camera, finish_laser

# Longest substep as a fraction of the robot radius: < 1 guarantees that a centre crossing a thin
# wall leaves the circle overlapping it at the next check; 1/4 keeps the bisection bracket small.
SUBSTEP_FRACTION_OF_RADIUS = 0.25
MIN_SUBSTEPS = 2  # even slow motions are checked mid-step
_BISECT_ITERATIONS = 24  # 0.026 m / 2^24 ~ 2e-9 m: the contact pose is exact to far below 1 um
# A robot whose circle comes closer than this to geometry is in contact. A tiny positive margin
# keeps the bisected contact pose on the free side despite rounding.
_CONTACT_EPS_M = 1e-9


@dataclass(frozen=True)
class StepResult:
    """What one robot did in one World.step.

    lv_mps / av_radps are the velocities it executed (clipped to the robot model; zero on the step
    it made contact and after). collided: it is in contact with something (this step or earlier).
    reached: its centre is within target_radius_m of its target at the end of the step.
    """

    pose: Pose2D
    lv_mps: float
    av_radps: float
    collided: bool
    reached: bool


class _Robot:
    __slots__ = ("rid", "body", "shape", "group", "x", "y", "yaw", "target", "kinematic", "collided")

    def __init__(self, rid: str, body: pymunk.Body, shape: pymunk.Circle, group: int, start: Pose2D):
        self.rid = rid
        self.body = body
        self.shape = shape
        self.group = group
        self.x = float(start.x_m)
        self.y = float(start.y_m)
        self.yaw = _wrap(float(start.yaw_rad))
        self.target: Point2D | None = None
        self.kinematic = False
        self.collided = False

    def pose(self) -> Pose2D:
        return Pose2D(self.x, self.y, self.yaw)


def _wrap(a: float) -> float:
    """Angle into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise ValueError(f"{name} must be finite numbers, got {values!r}")


def _check_box(box: Box) -> None:
    if not isinstance(box, Box):
        raise TypeError(f"obstacles must be twin.scenario.Box, got {type(box).__name__}")
    _finite(f"obstacle {box.id!r} centre and size", box.cx_m, box.cy_m, box.w_m, box.h_m)
    if box.w_m <= 0.0 or box.h_m <= 0.0:
        raise ValueError(f"obstacle {box.id!r} needs w_m > 0 and h_m > 0, got {box.w_m} x {box.h_m}")


def _arc(x: float, y: float, yaw: float, lv: float, av: float, t_s: float) -> tuple[float, float, float]:
    """Unicycle pose after t_s at constant (lv, av): exact arc, straight line when av*t ~ 0."""
    dyaw = av * t_s
    if abs(dyaw) < 1e-9:
        h = yaw + 0.5 * dyaw
        return x + lv * t_s * math.cos(h), y + lv * t_s * math.sin(h), yaw + dyaw
    r = lv / av
    y2 = yaw + dyaw
    return x + r * (math.sin(y2) - math.sin(yaw)), y - r * (math.cos(y2) - math.cos(yaw)), y2


class World:
    """Walls, boxes and robots of one scenario; steps driven robots and casts their sensors.

    Walls are static pymunk segments, boxes static polygons, robots kinematic circles. The space
    is built once; obstacle and robot changes update it incrementally, so a reset (remove and add
    robots) costs microseconds.
    """

    def __init__(self, scenario: Scenario, obstacles: tuple[Box, ...] | None = None):
        self.scenario = scenario
        rm = scenario.robot_model
        self.radius_m = float(rm.radius_m)
        self.lv_max_mps = float(rm.lv_max_mps)
        self.av_max_radps = float(rm.av_max_radps)
        self.target_radius_m = float(rm.target_radius_m)
        self.laser_noise_m = float(rm.laser_noise_m)
        self.camera_noise_m = float(rm.camera_noise_m)
        self._rig = SensorRig(rm.camera_columns)
        self._space = pymunk.Space()
        self._walls = scenario.map.all_walls()
        self._labels: dict[pymunk.Shape, str] = {}
        for i, w in enumerate(self._walls):
            seg = pymunk.Segment(self._space.static_body, (w.x1_m, w.y1_m), (w.x2_m, w.y2_m), 0.0)
            self._space.add(seg)
            self._labels[seg] = f"wall {i} ({w.x1_m:g},{w.y1_m:g})-({w.x2_m:g},{w.y2_m:g})"
        self._wall_segments = wall_segments(self._walls)
        self._boxes: dict[str, Box] = {}
        self._box_shapes: dict[str, pymunk.Poly] = {}
        self._robots: dict[str, _Robot] = {}
        self._next_group = 1
        self._prepared: PreparedSegments | None = None
        self.set_obstacles(scenario.obstacles if obstacles is None else obstacles)

    # -- obstacles ---------------------------------------------------------------------------
    def obstacles(self) -> tuple[Box, ...]:
        """The current boxes, in insertion order."""
        return tuple(self._boxes.values())

    def set_obstacles(self, boxes: Iterable[Box]) -> None:
        """Replace every box by `boxes` (ids must be unique); the walls and robots stay."""
        boxes = tuple(boxes)
        seen: set[str] = set()
        for b in boxes:
            _check_box(b)
            if b.id in seen:
                raise ValueError(f"duplicate obstacle id {b.id!r}")
            seen.add(b.id)
        for bid in list(self._boxes):
            self._remove_box_shape(bid)
        self._boxes = {}
        for b in boxes:
            self._add_box_shape(b)
        self._prepared = None

    def add_obstacle(self, box: Box) -> None:
        _check_box(box)
        if box.id in self._boxes:
            raise ValueError(f"obstacle {box.id!r} already exists; move or remove it instead")
        self._add_box_shape(box)
        self._prepared = None

    def move_obstacle(self, box_id: str, cx_m: float, cy_m: float) -> None:
        if box_id not in self._boxes:
            raise KeyError(f"no obstacle {box_id!r}; known: {sorted(self._boxes)}")
        _finite(f"obstacle {box_id!r} centre", cx_m, cy_m)
        old = self._boxes[box_id]
        new = Box(old.id, float(cx_m), float(cy_m), old.w_m, old.h_m, old.height_m)
        self._remove_box_shape(box_id)
        self._add_box_shape(new)  # the dict keeps the box's place, so sensor segment order holds
        self._prepared = None

    def remove_obstacle(self, box_id: str) -> None:
        if box_id not in self._boxes:
            raise KeyError(f"no obstacle {box_id!r}; known: {sorted(self._boxes)}")
        self._remove_box_shape(box_id)
        del self._boxes[box_id]
        self._prepared = None

    def _add_box_shape(self, b: Box) -> None:
        verts = [
            (b.x_min_m, b.y_min_m),
            (b.x_max_m, b.y_min_m),
            (b.x_max_m, b.y_max_m),
            (b.x_min_m, b.y_max_m),
        ]
        poly = pymunk.Poly(self._space.static_body, verts, radius=0.0)
        self._space.add(poly)
        self._boxes[b.id] = b
        self._box_shapes[b.id] = poly
        self._labels[poly] = f"obstacle {b.id}"

    def _remove_box_shape(self, box_id: str) -> None:
        poly = self._box_shapes.pop(box_id)
        self._space.remove(poly)
        del self._labels[poly]

    def _segments(self) -> PreparedSegments:
        if self._prepared is None:
            parts = [self._wall_segments] + [box_segments(b) for b in self._boxes.values()]
            segs = np.concatenate(parts, axis=0) if parts else np.zeros((0, 4))
            one_sided = np.zeros(segs.shape[0], dtype=bool)
            one_sided[self._wall_segments.shape[0] :] = True  # box edges: back faces are hidden
            self._prepared = PreparedSegments(segs, one_sided)
        return self._prepared

    # -- robots ------------------------------------------------------------------------------
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(self._robots)

    def add_robot(
        self, rid: str, start: Pose2D, target: Point2D | None = None, kinematic: bool = False
    ) -> None:
        """Place a robot. kinematic=True: another robot fed from truth poses, never driven.

        A driven robot must start inside the map and clear of walls and boxes (a start in contact
        would be a collision before the first command); overlapping another robot is allowed and
        shows up as a collision on its first step.
        """
        if not isinstance(rid, str) or not rid:
            raise ValueError(f"robot id must be a non-empty string, got {rid!r}")
        if rid in self._robots:
            raise ValueError(f"robot {rid!r} is already in the world; remove it first")
        _finite(f"robot {rid!r} start pose", start.x_m, start.y_m, start.yaw_rad)
        if target is not None:
            _finite(f"robot {rid!r} target", target.x_m, target.y_m)
        if not kinematic:
            m = self.scenario.map
            if not m.contains(start.x_m, start.y_m):
                raise ValueError(
                    f"robot {rid!r} start ({start.x_m:g}, {start.y_m:g}) is outside the map "
                    f"x [{m.x_min_m:g}, {m.x_max_m:g}], y [{m.y_min_m:g}, {m.y_max_m:g}]"
                )
            hit = self._static_contact(start.x_m, start.y_m)
            if hit is not None:
                raise ValueError(
                    f"robot {rid!r} start ({start.x_m:g}, {start.y_m:g}) overlaps {hit} "
                    f"(robot radius {self.radius_m:g} m)"
                )
        body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        body.position = (float(start.x_m), float(start.y_m))
        shape = pymunk.Circle(body, self.radius_m)
        group = self._next_group
        self._next_group += 1
        shape.filter = pymunk.ShapeFilter(group=group)
        self._space.add(body, shape)
        r = _Robot(rid, body, shape, group, start)
        r.target = target
        r.kinematic = bool(kinematic)
        self._robots[rid] = r
        self._labels[shape] = f"robot {rid}"

    def remove_robot(self, rid: str) -> None:
        r = self._robot(rid)
        self._space.remove(r.body, r.shape)
        del self._labels[r.shape]
        del self._robots[rid]

    def robot_pose(self, rid: str) -> Pose2D:
        return self._robot(rid).pose()

    def robot_collided(self, rid: str) -> bool:
        return self._robot(rid).collided

    def robot_target(self, rid: str) -> Point2D | None:
        return self._robot(rid).target

    def set_robot_target(self, rid: str, target: Point2D | None) -> None:
        if target is not None:
            _finite(f"robot {rid!r} target", target.x_m, target.y_m)
        self._robot(rid).target = target

    def is_kinematic(self, rid: str) -> bool:
        return self._robot(rid).kinematic

    def set_robot_pose(self, rid: str, pose: Pose2D) -> None:
        """Teleport a kinematic robot (another robot's truth pose). Driven robots are refused:
        their pose comes from physics, and a teleport would skip contact checks."""
        r = self._robot(rid)
        if not r.kinematic:
            raise ValueError(f"robot {rid!r} is driven by this world; only kinematic robots can be set")
        _finite(f"robot {rid!r} pose", pose.x_m, pose.y_m, pose.yaw_rad)
        self._place(r, float(pose.x_m), float(pose.y_m), _wrap(float(pose.yaw_rad)))

    def _robot(self, rid: str) -> _Robot:
        try:
            return self._robots[rid]
        except KeyError:
            raise KeyError(f"no robot {rid!r} in the world; known: {list(self._robots)}") from None

    def _place(self, r: _Robot, x: float, y: float, yaw: float) -> None:
        r.x, r.y, r.yaw = x, y, yaw
        r.body.position = (x, y)
        self._space.reindex_shapes_for_body(r.body)

    # -- contact -----------------------------------------------------------------------------
    def _contacts(self, x: float, y: float, group: int) -> list[pymunk.PointQueryInfo]:
        infos = self._space.point_query((x, y), self.radius_m, pymunk.ShapeFilter(group=group))
        return [i for i in infos if i.distance < self.radius_m - _CONTACT_EPS_M]

    def _static_contact(self, x: float, y: float) -> str | None:
        for info in self._contacts(x, y, 0):
            if info.shape.body.body_type == pymunk.Body.STATIC:
                return self._labels.get(info.shape, "geometry")
        return None

    def contact(self, rid: str) -> str | None:
        """What robot `rid` touches now (a description such as 'wall 2 ...' or 'obstacle A'), or None."""
        r = self._robot(rid)
        infos = self._contacts(r.x, r.y, r.group)
        return self._labels.get(infos[0].shape, "geometry") if infos else None

    # -- stepping ----------------------------------------------------------------------------
    def clip_command(self, lv_mps: float, av_radps: float) -> tuple[float, float]:
        """(lv, av) clipped to the robot model: lv in [0, lv_max], av in [-av_max, av_max]."""
        lv = min(max(float(lv_mps), 0.0), self.lv_max_mps)
        av = min(max(float(av_radps), -self.av_max_radps), self.av_max_radps)
        return lv, av

    def step(self, commands: Mapping[str, tuple[float, float]], dt_s: float) -> dict[str, StepResult]:
        """Move every driven robot by dt_s; robots without a command hold still.

        commands: rid -> (lv_mps, av_radps), clipped to the robot model. Returns one StepResult per
        driven robot (kinematic robots are not stepped). Robots move in the order they were added;
        a robot hitting another marks both as collided.
        """
        _finite("dt_s", dt_s)
        if dt_s <= 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        for rid, cmd in commands.items():
            r = self._robot(rid)
            if r.kinematic:
                raise ValueError(f"robot {rid!r} is kinematic (fed from truth poses); it takes no commands")
            try:
                lv, av = cmd
            except (TypeError, ValueError):
                raise ValueError(f"command for {rid!r} must be (lv_mps, av_radps), got {cmd!r}") from None
            _finite(f"command for {rid!r}", lv, av)
        executed: dict[str, tuple[float, float]] = {}
        for rid, r in self._robots.items():
            if r.kinematic:
                continue
            lv, av = self.clip_command(*commands[rid]) if rid in commands else (0.0, 0.0)
            if not r.collided and self._contacts(r.x, r.y, r.group):
                # Something was put onto the robot (an obstacle op, another robot's truth pose).
                self._collide(r, self._contacts(r.x, r.y, r.group))
            if r.collided:
                executed[rid] = (0.0, 0.0)
                continue
            executed[rid] = (lv, av)
            if lv != 0.0 or av != 0.0:
                self._drive(r, lv, av, float(dt_s))
        out: dict[str, StepResult] = {}
        for rid, (lv, av) in executed.items():
            r = self._robots[rid]
            reached = r.target is not None and (
                math.hypot(r.target.x_m - r.x, r.target.y_m - r.y) < self.target_radius_m
            )
            if r.collided:
                lv, av = 0.0, 0.0  # stopped at contact: the velocity at the end of the step
            out[rid] = StepResult(r.pose(), lv, av, r.collided, reached)
        return out

    def _collide(self, r: _Robot, infos: list[pymunk.PointQueryInfo]) -> None:
        r.collided = True
        for info in infos:
            for other in self._robots.values():
                if other.shape is info.shape and not other.kinematic:
                    other.collided = True

    def _drive(self, r: _Robot, lv: float, av: float, dt_s: float) -> None:
        # Substeps: the centre travels at most SUBSTEP_FRACTION_OF_RADIUS * radius between checks.
        n = max(MIN_SUBSTEPS, math.ceil(lv * dt_s / (SUBSTEP_FRACTION_OF_RADIUS * self.radius_m)))
        h = dt_s / n
        x, y, yaw = r.x, r.y, r.yaw
        for _ in range(n):
            nx, ny, nyaw = _arc(x, y, yaw, lv, av, h)
            infos = self._contacts(nx, ny, r.group)
            if infos:
                # Bisect the substep for the last free instant: the robot stops at contact.
                lo, hi = 0.0, h
                for _ in range(_BISECT_ITERATIONS):
                    mid = 0.5 * (lo + hi)
                    mx, my, _y = _arc(x, y, yaw, lv, av, mid)
                    if self._contacts(mx, my, r.group):
                        hi = mid
                    else:
                        lo = mid
                x, y, yaw = _arc(x, y, yaw, lv, av, lo)
                self._place(r, x, y, _wrap(yaw))
                self._collide(r, infos)
                return
            x, y, yaw = nx, ny, nyaw
        self._place(r, x, y, _wrap(yaw))

    # -- sensing -----------------------------------------------------------------------------
    @property
    def camera_columns(self) -> int:
        return self._rig.columns

    def _others(self, rid: str) -> np.ndarray:
        rows = [(o.x, o.y, self.radius_m) for k, o in self._robots.items() if k != rid]
        return np.array(rows, dtype=np.float64).reshape(-1, 3)

    def _raw(self, rid: str, laser: bool, camera: bool) -> tuple[np.ndarray | None, np.ndarray | None]:
        r = self._robot(rid)
        return cast_raw(
            r.x, r.y, r.yaw, self._segments(), self._others(rid), self._rig, laser=laser, camera=camera
        )

    def laser(self, rid: str, rng: np.random.Generator | None, noiseless: bool = False) -> np.ndarray:
        """LDS-01 scan of robot `rid`: (360,) float64 m, ray k at yaw + k deg CCW (twin/sensors.py)."""
        raw, _ = self._raw(rid, True, False)
        assert raw is not None
        return finish_laser(raw, 0.0 if noiseless else self.laser_noise_m, rng)

    def camera(self, rid: str, rng: np.random.Generator | None, noiseless: bool = False) -> np.ndarray:
        """Depth camera of robot `rid`: (W,) float64 z-depth in m, columns left to right."""
        _, raw = self._raw(rid, False, True)
        assert raw is not None
        return finish_camera(raw, 0.0 if noiseless else self.camera_noise_m, rng)

    def sense(
        self, rid: str, rng: np.random.Generator | None, noiseless: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Laser and camera in one ray-casting pass; the same numbers as laser() then camera()."""
        lr, cr = self._raw(rid, True, True)
        assert lr is not None and cr is not None
        laser = finish_laser(lr, 0.0 if noiseless else self.laser_noise_m, rng)
        return laser, finish_camera(cr, 0.0 if noiseless else self.camera_noise_m, rng)
