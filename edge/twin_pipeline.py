"""Modules 1 and 2 as a pipeline: localization, detection and the twin instance, then the trigger.

A tick's passing frames go in when they are served (`add`) and wait in a bucket; the tick's
close stamps every robot's pose on it (`close`). `step` then does one slice of work: localize one
frame (`twin.localize`, before Module 1, so that each robot is masked out of the others' frames
at its corrected pose), detect one frame (`twin.detect.detect_frame`), or, once a tick's frames
are all done, fold them into the twin instance D_t (`twin.twin_instance.update`) and run
Module 2 (`twin.similarity.Trigger`). Module 3 reads the raw frame, never the twin, so this runs
after the tick's commands and ack and changes none of them (docs/edge.md, "One tick").

If the twin falls `MAX_TWIN_BACKLOG_TICKS` behind (overload), the oldest ticks' frames are shed.
What a firing or a safety stop asks of the retrainer is retrain control's job
(edge.retrain_control): `step` hands it the folded tick (`Folded`). Pure but for
`time.perf_counter` (stage timings).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from edge.events import EdgeEvents, obstacles
from edge.records import EdgeSettings, Published, RobotRecord, StageTimes
from edge.state import CAMERA_BINS, LASER_RAYS
from proto.messages import Uplink
from twin import twin_instance as twin_mod
from twin.detect import StaticMap, detect_frame, params_for, walls_array
from twin.localize import Localizer, LocalMap
from twin.scenario import Pose2D, Scenario
from twin.sensors import CAMERA_MAX_M
from twin.similarity import Trigger

MAX_TWIN_BACKLOG_TICKS = 20  # ticks of frames waiting for Modules 1-2 before the oldest are shed


@dataclass
class TwinBucket:
    """One closed tick's passing frames on their way through Module 1 (see `TwinPipeline.step`)."""

    tick: int
    entries: list = field(default_factory=list)  # (GateResult, laser_m, camera_m)
    poses: dict | None = None  # every robot's odometry pose at the tick's close; None while open
    detections: list = field(default_factory=list)
    views: list = field(default_factory=list)
    next_i: int = 0
    loc_i: int = 0  # entries localized so far (localization runs before Module 1, entry by entry)
    located: dict = field(default_factory=dict)  # robot -> LocalizeResult of this tick
    circles: dict | None = None  # robot -> (x, y, radius): where Module 1 masks each robot out
    pose_ticks: dict = field(default_factory=dict)  # robot -> tick of its pose in `poses`


class Folded(NamedTuple):
    """A tick folded into D_t: Module 2's firing (or None) and the poses the twin was built with."""

    tick: int
    fired: object | None
    poses: dict | None


class TwinPipeline:
    """The twin instance D_t, the trigger and the ticks waiting for them, oldest first."""

    def __init__(
        self,
        settings: EdgeSettings,
        robots: dict[str, RobotRecord],
        events: EdgeEvents,
        times: StageTimes,
        *,
        lv_max_mps: float,
    ) -> None:
        sc: Scenario = settings.scenario
        self.settings = settings
        self.robots = robots
        self.events = events
        self.times = times
        self.lv_max_mps = lv_max_mps  # the masks grow by how far a robot can have driven
        self.radius_m = sc.robot_model.radius_m
        self.dt_s = sc.dt_s
        self.static_map = StaticMap(walls_array(sc.map.all_walls()))
        # the size prior is the scenario's shelf catalogue (known in advance, like the walls), not
        # the live layout: warehouse racks are 1.2 x 4.0 m, the paper's shelves 0.56 x 0.77 m
        self.detect_params = params_for(sc)
        self.instance = twin_mod.TwinInstance()
        floor = (sc.map.x_min_m, sc.map.x_max_m, sc.map.y_min_m, sc.map.y_max_m)
        # the localization map: the walls now, the twin's static obstacles as they settle
        self.loc_walls = LocalMap(
            walls_array(sc.map.all_walls()), floor=floor, params=settings.localize_params
        ) if settings.localize else None  # fmt: skip
        self.loc_map = self.loc_walls
        self.loc_map_tick = -(10**9)
        self._loc_boxes: tuple = ()
        # floor: Module 2 ignores tracks centred off the map (a wall registered off itself by the
        # odometry's heading drift is never a layout change: twin.similarity.Trigger)
        self.trigger = Trigger(
            settings.trigger_tolerance,
            cooldown_ticks=settings.trigger_cooldown_ticks,
            floor=floor,
            follow_in_cooldown=settings.trigger_follow_in_cooldown,
        )
        self.buckets: deque[TwinBucket] = deque()

    def warm_up(self) -> None:
        """Load Module 1's numpy paths (and localization's) on throw-away frames, not in tick 0.
        Pure: the results are thrown away."""
        start = next(iter(self.settings.scenario.robots), None)
        x_m, y_m = (start.start.x_m, start.start.y_m) if start is not None else (0.0, 0.0)
        for range_m in (1.0, 100.0):  # a wall of hits all around, then nothing in range
            laser = np.full(LASER_RAYS, range_m, dtype=np.float32)
            camera = np.full(CAMERA_BINS, min(range_m, CAMERA_MAX_M), dtype=np.float32)
            dets = detect_frame(
                x_m, y_m, 0.0, laser, camera, self.static_map,
                method=self.settings.detect_method,  # type: ignore[arg-type]
                params=self.detect_params,
            )  # fmt: skip
            views = [twin_mod.LaserView(x_m, y_m, 0.0, laser)]
            twin_mod.update(twin_mod.TwinInstance(), dets, 0, views=views)
            if self.loc_walls is not None:  # a throw-away localizer
                Localizer((x_m, y_m, 0.0), self.settings.localize_params).update(
                    (x_m, y_m, 0.0), laser, self.loc_walls
                )

    # -- frames in ---------------------------------------------------------------------------------
    def add(self, tick: int, passing: list) -> None:
        """The passing frames of `tick` served just now: (GateResult, laser_m, camera_m) each."""
        if not passing:
            return
        if not self.buckets or self.buckets[-1].tick != tick:
            self.buckets.append(TwinBucket(tick))
        self.buckets[-1].entries.extend(passing)

    def close(self, tick: int) -> None:
        """`tick` closed: stamp every live robot's pose on its bucket (Module 1 removes the other
        robots where they were at this tick's close), then shed the oldest ticks if overloaded."""
        if self.buckets and self.buckets[-1].tick == tick:
            live = {rid: r.pose for rid, r in self.robots.items() if r.pose is not None and not r.dead}
            self.buckets[-1].poses = live
            self.buckets[-1].pose_ticks = {rid: self.robots[rid].pose_tick for rid in live}
        while len(self.buckets) > MAX_TWIN_BACKLOG_TICKS:
            # overload only (never in lockstep unless the twin is 20 ticks behind): shed the oldest
            dropped = self.buckets.popleft()
            self.events.counts["twin_frames_shed"] += len(dropped.entries) - dropped.next_i
            self.events.errors["twin_backlog"] += 1

    # -- work ------------------------------------------------------------------------------------------
    def pending(self) -> bool:
        """A closed tick waits for its twin work."""
        return bool(self.buckets) and self.buckets[0].poses is not None

    def waits_before(self, tick: int) -> bool:
        """Frames of a tick before `tick` are still waiting (closed or not)."""
        return any(b.tick < tick for b in self.buckets)

    def step(self) -> tuple[Published, Folded | None]:
        """One slice of twin work: Module 1 on one frame, or, once all of a tick's frames are
        detected, the twin instance D_t and Module 2. Ticks are folded in strictly in order, each
        with the other robots' poses as they were when the tick closed, so the twin and the trigger
        are the same whatever the wall-clock interleaving with serving. Returns the events and,
        on the slice that folds a tick in, what retrain control needs (`Folded`). The service
        runs one slice per pass of its loop, so a frame that arrives is served within one
        detection's time, not after a whole tick's twin."""
        if not self.pending():
            return [], None
        bucket = self.buckets[0]
        pub: Published = []
        if self.loc_walls is not None and bucket.loc_i < len(bucket.entries):
            # localization, before Module 1: every frame of the tick first, so that each robot is
            # masked out of the others' frames at its corrected pose
            t0 = time.perf_counter()
            res, laser, _ = bucket.entries[bucket.loc_i]
            bucket.loc_i += 1
            pub.extend(self._localize(bucket, res.frame, laser))
            dt = time.perf_counter() - t0
            self.times.loc_s += dt
            self.times.loc_frames += 1
            return pub, None
        if bucket.circles is None:
            bucket.circles = self._mask_circles(bucket)
        if bucket.next_i < len(bucket.entries):
            t0 = time.perf_counter()
            res, laser, camera = bucket.entries[bucket.next_i]
            bucket.next_i += 1
            up = res.frame
            assert up is not None and bucket.poses is not None
            x_m, y_m, yaw_rad = up.odom_x_m, up.odom_y_m, up.odom_yaw_rad
            if self.loc_walls is not None:
                located = bucket.located.get(up.robot_id)
                if located is None or not located.usable:
                    # lost: its pose is a guess, its boxes would be wrong; left out of the twin
                    self.events.errors["twin_frame_lost"] += 1
                    self.times.m1_s += time.perf_counter() - t0
                    return pub, None
                x_m, y_m, yaw_rad = located.x_m, located.y_m, located.yaw_rad
            others = np.array(
                [c for oid, c in bucket.circles.items() if oid != up.robot_id], dtype=np.float64
            ).reshape(-1, 3)
            cam = camera if camera.size >= 2 else None
            try:
                bucket.detections.extend(
                    detect_frame(
                        x_m,
                        y_m,
                        yaw_rad,
                        laser,
                        cam,
                        self.static_map,
                        method=self.settings.detect_method,  # type: ignore[arg-type]
                        params=self.detect_params,
                        exclude_circles=others if len(others) else None,
                    )
                )
                bucket.views.append(twin_mod.LaserView(x_m, y_m, yaw_rad, laser))
            except ValueError as exc:
                pub.append(
                    self.events.error(
                        bucket.tick,
                        f"Module 1 rejected uplink {up.robot_id} tick {up.h.tick}: {exc}",
                        up.robot_id,
                        "detect",
                    )
                )
            self.times.m1_s += time.perf_counter() - t0
            return pub, None
        self.buckets.popleft()
        tick = bucket.tick
        t1 = time.perf_counter()
        self.instance = twin_mod.update(self.instance, bucket.detections, tick, views=bucket.views)
        t3 = time.perf_counter()
        self.times.m1_s += t3 - t1
        if self.loc_walls is not None and tick - self.loc_map_tick >= self.settings.localize_map_every_ticks:
            self._refresh_loc_map(tick)
        # Module 2: the trigger on the confirmed obstacles of D_t
        confirmed = self.instance.confirmed()
        fired = self.trigger.step(tick, confirmed)
        # One event per tick (every put costs ~0.1 ms): the twin instance D_t with its Module 2
        # similarity, or on the ticks between two twin instances (`twin_event_every`) the
        # similarity alone.
        s = min(self.trigger.last_s_previous, self.trigger.last_s_reference)
        values = {
            "tick": tick,
            "s_previous": self.trigger.last_s_previous,
            "s_reference": self.trigger.last_s_reference,
        }
        values.update(self._pose_values(bucket))
        similarity = float(np.clip(s, 0.0, 1.0))
        if tick % max(1, self.settings.twin_event_every) == 0:
            values["obstacles"] = len(confirmed)
            twin = obstacles(confirmed)
            pub.append(
                self.events.event(tick, "twin_instance", similarity=similarity, values=values, obstacles=twin)
            )
        else:
            pub.append(self.events.event(tick, "similarity", similarity=similarity, values=values))
        self.times.m2_s += time.perf_counter() - t3
        # a retraining plans in the twin, so it starts from the poses the twin was built with
        return pub, Folded(tick, fired, self._twin_poses(bucket))

    # -- localization (before Module 1) -----------------------------------------------------------
    def _localize(self, bucket: TwinBucket, up: Uplink, laser: np.ndarray) -> Published:
        """One frame through `twin.localize`: the robot's corrected pose for this tick, and events
        when it is lost, found again, or its laser has no usable return (rare, so few puts)."""
        assert self.loc_walls is not None and self.loc_map is not None
        r = self.robots[up.robot_id]
        tick = bucket.tick
        odom = (up.odom_x_m, up.odom_y_m, up.odom_yaw_rad)
        pub: Published = []
        if r.localizer is None:
            on_floor = self.loc_walls.on_floor(up.odom_x_m, up.odom_y_m)
            if not on_floor:
                x0, x1, y0, y1 = self.loc_walls.floor
                pub.append(
                    self.events.error(
                        tick,
                        f"robot {r.rid} starts off the map at ({up.odom_x_m:.2f}, {up.odom_y_m:.2f}) "
                        f"(floor x {x0:g}..{x1:g}, y {y0:g}..{y1:g}): lost, its frames stay out of "
                        "the twin until the edge finds it on the map",
                        r.rid,
                        "off_map",
                    )
                )
            r.localizer = Localizer(odom, self.settings.localize_params, lost=not on_floor)
        before = r.located.status if r.located is not None else ("lost" if r.localizer.lost else "")
        out = r.localizer.update(odom, laser, self.loc_map)
        r.located, r.located_tick = out, tick
        bucket.located[r.rid] = out
        r.loc_counts[out.status] += 1
        values = {
            "tick": tick,
            "x_m": out.x_m,
            "y_m": out.y_m,
            "yaw_rad": out.yaw_rad,
            "inliers": out.inliers,
        }
        if out.status == "lost" and before != "lost":
            text = f"localization lost {r.rid}: the scan does not fit the map near its odometry; frames left out of the twin"
            pub.append(self.events.event(tick, "info", r.rid, text, values=values))
        elif out.status == "recovered":
            text = f"localization found {r.rid} again ({out.searched} poses searched); its frames count again"
            pub.append(self.events.event(tick, "info", r.rid, text, values=values))
        elif out.status == "no_returns" and before != "no_returns":
            self.events.errors["loc_no_returns"] += 1
            text = (
                f"laser of {r.rid} has no usable return (all at the cap, zero or invalid): pose on odometry"
            )
            pub.append(self.events.event(tick, "info", r.rid, text, values=values))
        return pub

    def _mask_circles(self, bucket: TwinBucket) -> dict[str, tuple[float, float, float]]:
        """Where each robot is masked out of the others' frames at this tick: its corrected pose
        (its odometry pose without localization) with the robot's radius, grown by how far it
        can have driven since the edge last had its frame (a robot in an outage still moves:
        at the radius alone its points in the others' scans were boxed as an obstacle), capped
        at 0.5 m; a lost robot's guess gets 0.2 m more."""
        assert bucket.poses is not None
        out: dict[str, tuple[float, float, float]] = {}
        for rid, pose in bucket.poses.items():
            r = self.robots[rid]
            x_m, y_m, seen = pose.x_m, pose.y_m, bucket.pose_ticks.get(rid, bucket.tick)
            extra = 0.0
            if self.loc_walls is not None and r.located is not None:
                x_m, y_m, seen = r.located.x_m, r.located.y_m, r.located_tick
                extra = 0.0 if r.located.usable else 0.2
            age = bucket.tick - seen if seen >= 0 else 0
            grow = min(age * self.dt_s * self.lv_max_mps, 0.5) if self.settings.mask_grow_stale else 0.0
            out[rid] = (x_m, y_m, self.radius_m + grow + extra)
        return out

    def _twin_poses(self, bucket: TwinBucket) -> dict | None:
        """Each robot's pose in the twin's frame at the tick: corrected where localized."""
        if bucket.poses is None or self.loc_walls is None:
            return bucket.poses
        out = dict(bucket.poses)
        for rid in out:
            r = self.robots[rid]
            if r.located is not None and r.located.usable:
                out[rid] = Pose2D(r.located.x_m, r.located.y_m, r.located.yaw_rad)
        return out

    def _pose_values(self, bucket: TwinBucket) -> dict[str, float]:
        """The corrected poses of the tick for Rerun (`<rid>.x_m`, `.y_m`, `.yaw_rad`, `.lost`),
        for as many robots as fit the event's 64 values (20)."""
        out: dict[str, float] = {}
        for rid in sorted(bucket.located)[:20]:
            res = bucket.located[rid]
            out[f"{rid}.x_m"], out[f"{rid}.y_m"], out[f"{rid}.yaw_rad"] = res.x_m, res.y_m, res.yaw_rad
            if not res.usable:
                out[f"{rid}.lost"] = 1.0
        return out

    def _refresh_loc_map(self, tick: int) -> None:
        """The localization map's static twin obstacles: confirmed at full confidence, seen at
        least `localize_min_hits` times, centred on the floor (rounded to 1 cm, so a box that
        only jitters does not rebuild it)."""
        assert self.loc_walls is not None
        self.loc_map_tick = tick
        if not self.settings.localize_twin_boxes:
            return
        keep = self.trigger.on_floor(
            [
                t
                for t in self.instance.confirmed()
                if t.confidence >= 1.0 - 1e-9 and t.hits >= self.settings.localize_min_hits
            ]
        )
        key = tuple(
            sorted((t.id, round(t.cx_m, 2), round(t.cy_m, 2), round(t.w_m, 2), round(t.h_m, 2)) for t in keep)
        )
        if key != self._loc_boxes:
            self._loc_boxes = key
            self.loc_map = self.loc_walls.with_boxes(keep)
