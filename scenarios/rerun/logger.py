"""Decoded messages -> Rerun archetypes on one recording, on the sim-tick timeline (`VizLogger`).

The sink (`scenarios/rerun/sink.py`) logs what crossed the network through `VizLogger.log`, so the
recording shows exactly the frames the edge could have seen. Everything takes a
`rr.RecordingStream` explicitly (no global recording), so a test or a benchmark can own its stream.

Cost: every SDK call (`rr.log`, `rr.send_columns`) costs ~60-300 µs on the shared test machine,
so the logger buffers time series, poses and sensor hits and sends them in columns
(`columns.ColumnBuffer`), logs constant components static once and skips unchanged boxes
(benchmarks/bench_viz.py). It also caches the time cursor: log through it, not around it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
import rerun as rr

from proto.messages import (
    Clock,
    Command,
    EdgeEvent,
    LinkBatch,
    Obstacle,
    RobotTruth,
    StepReward,
    Uplink,
    WorldLayout,
    WorldOpReply,
)
from scenarios.rerun.columns import ColumnBuffer
from scenarios.rerun.geometry import camera_points, laser_points
from scenarios.rerun.paths import (
    LOG_ERRORS,
    LOG_EVENTS,
    LOG_WORLD,
    REWARD_TERMS,
    edge_path,
    link_path,
    obstacle_path,
    robot_path,
    stats_path,
)
from scenarios.rerun.recording import set_tick
from scenarios.rerun.scene import (
    CAMERA_RGB,
    LASER_RGB,
    TRUTH_RGB,
    TWIN_RGB,
    SceneInfo,
    log_heatmaps,
    log_static_scene,
    packed,
    robot_rgb,
)
from scenarios.rerun.stats import FleetStats, RobotTrack

PATH_MAX_POINTS = 1000  # older points are thinned by 2 when full
PATH_MIN_STEP_M = 0.02  # ~one tick at lv_max (0.22 m/s * 0.1 s): no duplicate points when parked
TRUTH_TICKS_KEPT = 64  # per robot, for the pose error of estimates that arrive a few ticks late
PATH_EVERY_TICKS = 5  # the whole strip is re-logged, so not every tick (the .rrd would grow as n^2)


class VizLogger:
    """Turns decoded messages into archetypes on one recording, on the sim-tick timeline.

    One instance per recording, used from one thread (rerun's time cursor is per thread). It keeps
    the small state that a picture needs: each robot's path, the last odometry pose for the laser,
    which twin boxes and true boxes are on screen (so removed ones are cleared), and the running
    statistics. Rows are buffered (`columns.ColumnBuffer`): call `finish()` before flushing or closing the
    recording, or the last batch is lost.
    """

    def __init__(self, rec: rr.RecordingStream, scene: SceneInfo):
        self.rec = rec
        self.scene = scene
        self.counts: dict[str, int] = {}
        self.stats = FleetStats()
        self._robots: dict[str, RobotTrack] = {}
        self._truth_ids: set[str] = set()
        self._twin_ids: set[str] = set()
        self._layout_revision = -1
        self._boxes_on_screen: dict[str, tuple[float, float, float, float]] = {}
        self._time_tick = -1
        self._stats_tick = -1  # tick of the statistics not yet logged (-1: none pending)
        self._cmd_named: set[str] = set()
        self._columns = ColumnBuffer(scene.dt_s)
        self._static_done: set[str] = set()
        self._colors = {rid: packed(robot_rgb(rid, scene)) for rid in (r.id for r in scene.robots)}

    # -- set-up ---------------------------------------------------------------------------------

    def log_scene(
        self, heatmap: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, outage_db: float | None = None
    ) -> None:
        """Static map and APs, each robot's target, the scenario's own layout at tick 0."""
        log_static_scene(self.rec, self.scene)
        if heatmap is not None:
            xs, ys, mean_db = heatmap
            log_heatmaps(self.rec, [a.id for a in self.scene.aps], xs, ys, mean_db, outage_db)
        set_tick(self.rec, 0, self.scene.dt_s)
        for r in self.scene.robots:
            self._log_target(r.id, r.target_x_m, r.target_y_m)
        self._log_boxes("truth", self.scene.obstacles, self._truth_ids)

    def _log_target(self, rid: str, x_m: float, y_m: float) -> None:
        self.rec.log(
            robot_path(rid, "target"),
            rr.Points2D(
                [[x_m, y_m]],
                radii=[self.scene.target_radius_m],
                colors=[(*robot_rgb(rid, self.scene), 90)],
                labels=[f"{rid} target"],
                draw_order=20.0,
            ),
        )

    # -- dispatch -------------------------------------------------------------------------------

    def log(self, msg: Any) -> None:
        """Log one decoded message at its header's tick. Unknown types are counted, not logged."""
        kind = type(msg).__name__
        self.counts[kind] = self.counts.get(kind, 0) + 1
        handler = _HANDLERS.get(type(msg))
        if handler is None:
            return
        tick = msg.h.tick
        if 0 <= self._stats_tick < tick:
            self.flush_stats()  # the statistics of a tick, once, when the next tick begins
        if self._columns.due(tick):
            self.flush_buffers()
        self._at(tick)
        handler(self, msg)

    def finish(self) -> None:
        """Log what is still pending (the last tick's statistics, buffered series); call before
        flushing the recording."""
        if self._stats_tick >= 0:
            self.flush_stats()
        self.flush_buffers()
        for rid, st in self._robots.items():  # paths not yet drawn in full
            if st.path_dirty and len(st.path) >= 2:
                self._at(st.last_tick)
                path = robot_path(rid, "path")
                self.rec.log(path, rr.LineStrips2D([st.path], colors=self._color(rid), radii=0.01))
                st.path_dirty, st.path_logged_tick = False, st.last_tick

    def _scalar(self, path: str, value: float | list[float]) -> None:
        """A time-series point at the current tick (buffered, see columns.FLUSH_TICKS)."""
        self._columns.scalar(path, self._time_tick, value)

    def _row(
        self, path: str, positions: np.ndarray, color: np.ndarray, vectors: np.ndarray | None = None
    ) -> None:
        """One tick's points (and heading arrows) of an entity at the current tick (buffered)."""
        self._columns.row(path, self._time_tick, positions, color, vectors)

    def _static_once(self, path: str, *archetypes: Any) -> None:
        """Components that never change (radius, label, draw order), logged static the first time."""
        if path not in self._static_done:
            self.rec.log(path, *archetypes, static=True)
            self._static_done.add(path)

    def flush_due(self) -> None:
        """Flush the buffers if their wall-clock deadline passed (the sink calls it when idle)."""
        if self._columns.due():
            self.flush_buffers()

    def flush_buffers(self) -> None:
        """Send every buffered time-series point, pose and sensor row as columns."""
        self._columns.flush(self.rec)

    def _at(self, tick: int) -> None:
        if tick != self._time_tick:
            set_tick(self.rec, tick, self.scene.dt_s)
            self._time_tick = tick

    def _color(self, rid: str) -> np.ndarray:
        c = self._colors.get(rid)
        if c is None:
            c = self._colors[rid] = packed(robot_rgb(rid, self.scene))
        return c

    def log_error(self, text: str, tick: int | None = None) -> None:
        """Malformed frames and sink problems go to the text log, never raise."""
        self.counts["error"] = self.counts.get("error", 0) + 1
        if tick is not None:
            self._at(tick)
        self.rec.log(LOG_ERRORS, rr.TextLog(text[:2000], level=rr.TextLogLevel.ERROR))

    # -- handlers -------------------------------------------------------------------------------

    def _clock(self, msg: Clock) -> None:
        if msg.stop:
            self.rec.log(LOG_EVENTS, rr.TextLog(f"clock: stop at tick {msg.h.tick}", level="INFO"))

    def _robot(self, rid: str) -> RobotTrack:
        st = self._robots.get(rid)
        if st is None:
            st = self._robots[rid] = RobotTrack()
        return st

    def _truth(self, msg: RobotTruth) -> None:
        rid, tick = msg.robot_id, msg.h.tick
        st = self._robot(rid)
        color = _COLLISION_RGBA if msg.collided else self._color(rid)
        r_m = self.scene.robot_radius_m
        # Body and heading on one entity; what never changes is static, the rest buffered.
        pose_path = robot_path(rid, "pose")
        self._static_once(
            pose_path,
            rr.Points2D.from_fields(radii=r_m, labels=rid, draw_order=50.0),
            rr.Arrows2D.from_fields(draw_order=51.0),
        )
        heading = np.array([[2.0 * r_m * math.cos(msg.yaw_rad), 2.0 * r_m * math.sin(msg.yaw_rad)]])
        self._row(pose_path, np.array([[msg.x_m, msg.y_m]]), color, heading)
        st.truths[tick] = (msg.x_m, msg.y_m)  # for the pose errors of the uplink and the edge
        if len(st.truths) > TRUTH_TICKS_KEPT:
            del st.truths[min(st.truths)]
        fs = self.stats
        if st.trial_start_tick is None:
            # The truth of tick t is the pose after that tick's step: a trial whose first truth is
            # at t0 and whose target is reached at t1 took t1 - t0 + 1 steps (as the summary counts).
            st.trial_start_tick = tick
        if tick > st.last_tick:  # count each robot-tick once, even if a truth is repeated
            fs.truth_ticks += 1
            if msg.ap_id:
                fs.ticks_on_ap[msg.ap_id] = fs.ticks_on_ap.get(msg.ap_id, 0) + 1
            st.last_tick = tick
        if msg.collided and not st.collided:
            fs.collisions += 1
            self.rec.log(LOG_EVENTS, rr.TextLog(f"{rid}: collision at tick {tick}", level="WARN"))
        if msg.stopped_by_watchdog and not st.watchdog:  # no command for cmd_timeout_s (Sec. 4.3.5)
            self.rec.log(
                LOG_EVENTS, rr.TextLog(f"{rid}: stopped by its watchdog at tick {tick}", level="WARN")
            )
        st.watchdog = msg.stopped_by_watchdog
        if msg.ap_id and st.ap_id and msg.ap_id != st.ap_id:
            fs.handovers += 1
        if msg.ap_id:
            st.ap_id = msg.ap_id
        arrived = msg.reached and not st.reached
        if arrived:
            steps = tick - st.trial_start_tick + 1
            fs.trials_done += 1
            fs.steps_done += steps
            fs.reward_done += st.reward_sum
            st.reached_tick, st.reward_sum = tick, 0.0
            self._scalar(edge_path("steps", rid), float(steps))
            self.rec.log(LOG_EVENTS, rr.TextLog(f"{rid}: reached its target in {steps} steps", level="INFO"))
        if not msg.reached and st.reached:  # a new trial (new target) starts
            st.trial_start_tick, st.reward_sum = tick, 0.0
        st.collided, st.reached = msg.collided, msg.reached
        self._extend_path(rid, st, msg.x_m, msg.y_m, tick, force=arrived or msg.collided)
        self._stats_tick = max(self._stats_tick, tick)

    def _extend_path(
        self, rid: str, st: RobotTrack, x_m: float, y_m: float, tick: int, force: bool = False
    ) -> None:
        moved = not st.path or math.hypot(x_m - st.path[-1][0], y_m - st.path[-1][1]) >= PATH_MIN_STEP_M
        if moved:
            st.path.append((x_m, y_m))
            st.path_dirty = True
            if len(st.path) > PATH_MAX_POINTS:
                st.path = st.path[::2] if len(st.path) % 2 else st.path[::2] + [st.path[-1]]
        if st.path_dirty and len(st.path) >= 2 and (force or tick - st.path_logged_tick >= PATH_EVERY_TICKS):
            self.rec.log(
                robot_path(rid, "path"), rr.LineStrips2D([st.path], colors=self._color(rid), radii=0.01)
            )
            st.path_dirty, st.path_logged_tick = False, tick

    def flush_stats(self) -> None:
        """Fleet statistics as of the pending tick (Tables 5 and 6 quantities, running values)."""
        tick, self._stats_tick = self._stats_tick, -1
        if tick < 0:
            return
        self._at(tick)
        fs = self.stats
        running = sum(1 for s in self._robots.values() if not s.reached)
        trials = fs.trials(running)
        self._scalar(stats_path("collisions"), float(fs.collisions))
        self._scalar(stats_path("trials"), float(trials))
        if fs.trials_done:
            self._scalar(stats_path("avg_steps"), fs.steps_done / fs.trials_done)
            self._scalar(stats_path("avg_reward"), fs.reward_done / fs.trials_done)
        if trials:
            self._scalar(stats_path("handovers_per_trial"), fs.handovers / trials)
        if fs.truth_ticks:
            for ap in self.scene.aps:
                share = fs.ticks_on_ap.get(ap.id, 0) / fs.truth_ticks
                self._scalar(stats_path("share", ap.id), share)
        if fs.assoc_links:
            # Table 5 outage ratio: share of associated link-ticks with SNR < lambda (Eq. 12).
            self._scalar(stats_path("outage_ratio"), fs.outage_links / fs.assoc_links)

    def _estimate(self, rid: str, tick: int, part: str, x: float, y: float, yaw: float) -> None:
        """A pose estimate of robot `rid` at `tick` (odometry or corrected): a ring with its
        heading, and its distance from the truth of that tick as a series."""
        path = robot_path(rid, part)
        self._static_once(
            path,
            rr.Points2D.from_fields(radii=0.03, labels=f"{rid} {part}", draw_order=52.0),
            rr.Arrows2D.from_fields(draw_order=53.0),
        )
        r_m = self.scene.robot_radius_m
        heading = np.array([[1.5 * r_m * math.cos(yaw), 1.5 * r_m * math.sin(yaw)]])
        color = _ODOM_RGBA if part == "odom" else _CORRECTED_RGBA
        self._row(path, np.array([[x, y]]), color, heading)
        truth = self._robot(rid).truths.get(tick)
        if truth is not None:
            series = "odom_error" if part == "odom" else "pose_error"
            self._scalar(edge_path(series, rid), math.hypot(x - truth[0], y - truth[1]))

    def _uplink(self, msg: Uplink) -> None:
        rid = msg.robot_id
        x, y, yaw = msg.odom_x_m, msg.odom_y_m, msg.odom_yaw_rad
        self._estimate(rid, msg.h.tick, "odom", x, y, yaw)
        if msg.laser_n:
            path = robot_path(rid, "laser")
            self._static_once(path, rr.Points2D.from_fields(radii=0.02, draw_order=30.0))
            self._row(path, laser_points(x, y, yaw, msg.laser_m()), _LASER_RGBA)
        if msg.camera_n:
            path = robot_path(rid, "camera")
            self._static_once(path, rr.Points2D.from_fields(radii=0.015, draw_order=29.0))
            self._row(path, camera_points(x, y, yaw, msg.camera_m()), _CAMERA_RGBA)

    def _command(self, msg: Command) -> None:
        rid = msg.robot_id
        path = link_path(rid, "cmd")
        if rid not in self._cmd_named:  # series names once, static (rerun's SeriesLines)
            self.rec.log(path, rr.SeriesLines(names=["lv_mps", "av_radps"]), static=True)
            self._cmd_named.add(rid)
        self._scalar(path, [msg.lv_mps, msg.av_radps])
        if msg.stop:
            self.rec.log(LOG_EVENTS, rr.TextLog(f"{rid}: stop command for tick {msg.for_tick}", level="WARN"))
        if msg.reward is not None:  # last: it moves the time cursor to the reward's tick
            self._reward(rid, msg.reward)

    def _links(self, msg: LinkBatch) -> None:
        fs = self.stats
        for e in msg.links:
            rid = e.robot_id
            self._scalar(link_path(rid, "snr", msg.ap_id), e.snr_db)
            if e.associated:
                # the association is the radio's (RobotTruth.ap_id, echoed by its AP's entry), not
                # the edge's request (Command.ap_id): a switch lost in an outage, or a roam, shows
                self._scalar(link_path(rid, "assoc"), float(self.scene.ap_index(msg.ap_id)))
                self._scalar(link_path(rid, "outage"), 1.0 if e.outage else 0.0)
                self._scalar(link_path(rid, "handover"), 1.0 if e.in_handover else 0.0)
                fs.assoc_links += 1
                fs.outage_links += int(e.outage)
                self._stats_tick = max(self._stats_tick, msg.h.tick)

    def _world(self, msg: WorldLayout) -> None:
        self._log_boxes("truth", msg.obstacles, self._truth_ids)
        if msg.revision != self._layout_revision:
            self._layout_revision = msg.revision
            cause = f" ({msg.cause})" if msg.cause else ""
            self.rec.log(
                LOG_WORLD,
                rr.TextLog(
                    f"layout revision {msg.revision}{cause}: {len(msg.obstacles)} obstacles",
                    level="INFO",
                ),
            )

    def _world_reply(self, msg: WorldOpReply) -> None:
        if not msg.ok:
            self.rec.log(LOG_WORLD, rr.TextLog(f"obstacle op refused: {msg.error}", level="WARN"))

    def _edge_event(self, msg: EdgeEvent) -> None:
        rec = self.rec
        if msg.kind == "twin_instance":
            self._log_boxes("twin", msg.obstacles, self._twin_ids)
        if msg.kind in ("twin_instance", "similarity"):
            v = msg.values
            for key in v:
                if key.endswith(".x_m"):
                    rid = key[: -len(".x_m")]
                    if f"{rid}.y_m" in v and f"{rid}.yaw_rad" in v:
                        self._estimate(
                            rid, msg.h.tick, "corrected", v[key], v[f"{rid}.y_m"], v[f"{rid}.yaw_rad"]
                        )
        if msg.similarity is not None:
            self._scalar(edge_path("similarity"), msg.similarity)
        if msg.kind == "trigger":
            self._scalar(edge_path("trigger"), 1.0)
        elif msg.kind in ("similarity", "twin_instance") and msg.similarity is not None:
            self._scalar(edge_path("trigger"), 0.0)
        if msg.kind in ("frame_dropped", "frame_delayed") and msg.robot_id:
            st = self._robot(msg.robot_id)
            if msg.kind == "frame_dropped":
                st.dropped += 1
                self._scalar(link_path(msg.robot_id, "dropped"), float(st.dropped))
            else:
                st.delayed += 1
                self._scalar(link_path(msg.robot_id, "delayed"), float(st.delayed))
            return  # one per frame in an outage: plotted, not written to the text log
        if msg.kind in ("twin_instance", "similarity") or (msg.kind == "info" and not msg.text):
            return  # per-frame events: plotted above; the text log keeps the rare ones
        level = {"error": "ERROR", "safety_stop": "WARN", "stall": "WARN", "trigger": "WARN"}.get(
            msg.kind, "INFO"
        )
        who = f" {msg.robot_id}" if msg.robot_id else ""
        parts = [f"{msg.kind}{who}"]
        if msg.similarity is not None:
            parts.append(f"similarity {msg.similarity:.3f}")
        if msg.values:
            parts.append(", ".join(f"{k}={v:g}" for k, v in sorted(msg.values.items())))
        if msg.text:
            parts.append(msg.text)
        rec.log(LOG_ERRORS if msg.kind == "error" else LOG_EVENTS, rr.TextLog(": ".join(parts), level=level))

    def _reward(self, rid: str, r: StepReward) -> None:
        """The step reward f (Eq. 6) the edge computed for the step that ended at `r.tick`, and its
        terms; summed per trial for stats/avg_reward. The sink computes no reward of its own."""
        self._at(r.tick)
        self._scalar(edge_path("reward", rid), r.total)
        terms = edge_path("reward_terms", rid)
        self._static_once(terms, rr.SeriesLines(names=list(REWARD_TERMS)))  # series names, once
        self._scalar(terms, [getattr(r, t) for t in REWARD_TERMS])
        st = self._robot(rid)
        if st.reached and r.tick == st.reached_tick:
            self.stats.reward_done += r.total  # the arrival step belongs to the ended trial
            self._stats_tick = max(self._stats_tick, r.tick)
        else:
            st.reward_sum += r.total

    def _log_boxes(self, source: str, obstacles: Iterable[Obstacle], on_screen: set[str]) -> None:
        """Each box on its own entity (so one can be selected and followed); vanished ones cleared.
        A box logged again with the same geometry is skipped: the twin repeats itself every frame."""
        obstacles = list(obstacles)
        color = _TRUTH_RGBA if source == "truth" else _TWIN_RGBA
        seen = set()
        for o in obstacles:
            seen.add(o.id)
            path = obstacle_path(source, o.id)
            geometry = (o.cx_m, o.cy_m, o.w_m, o.h_m)
            if self._boxes_on_screen.get(path) == geometry and o.id in on_screen:
                continue
            self._boxes_on_screen[path] = geometry
            label = o.id if source == "truth" else f"twin {o.id}"
            self.rec.log(
                obstacle_path(source, o.id),
                rr.Boxes2D(
                    centers=[[o.cx_m, o.cy_m]],
                    sizes=[[o.w_m, o.h_m]],
                    colors=color,
                    labels=[label],
                    # Rerun 0.41 draws box labels without the y flip on "world" (mirrored), so they
                    # show on hover / selection only.
                    show_labels=False,
                    # Truth wider than the twin, so a twin box right on its true box leaves a grey rim.
                    radii=[0.045 if source == "truth" else 0.018],
                    draw_order=15.0 if source == "truth" else 16.0,
                ),
            )
        for gone in on_screen - seen:
            self.rec.log(obstacle_path(source, gone), rr.Clear(recursive=False))
            self._boxes_on_screen.pop(obstacle_path(source, gone), None)
        on_screen.clear()
        on_screen.update(seen)


_COLLISION_RGBA = packed((255, 0, 0))
_LASER_RGBA = packed(LASER_RGB)
_CAMERA_RGBA = packed(CAMERA_RGB, 160)
_ODOM_RGBA = packed((150, 150, 150), 200)  # the robot's odometry pose: grey
_CORRECTED_RGBA = packed((0, 170, 255), 220)  # the edge's localized pose: light blue
_TRUTH_RGBA = packed(TRUTH_RGB)
_TWIN_RGBA = packed(TWIN_RGB)

_HANDLERS = {
    Clock: VizLogger._clock,
    RobotTruth: VizLogger._truth,
    Uplink: VizLogger._uplink,
    Command: VizLogger._command,
    LinkBatch: VizLogger._links,
    WorldLayout: VizLogger._world,
    WorldOpReply: VizLogger._world_reply,
    EdgeEvent: VizLogger._edge_event,
}
