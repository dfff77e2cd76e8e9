"""Rerun helpers: entity paths, static map logging, the default blueprint, message -> archetype logging.

The lead's design: processes do not log to Rerun themselves. One sink process
(`scenarios/rerun_sink.py`) subscribes to every key of a run and logs what crossed the network
through `VizLogger.log`, so the recording shows exactly the frames the edge could have seen, and a
robot on another host needs no Rerun connection. Everything here takes a `rr.RecordingStream`
explicitly (no global recording) so that a test or a benchmark can own its stream.

Timelines: `tick` (sequence, the message header's sim tick) and `sim_time` (duration, tick * dt_s).
Sim time is authoritative (docs/architecture.md); the wall clock never orders the recording.

Coordinates: every entity is logged in the scenario's metres, x right and y up. Rerun's 2D views
draw y down, so one static `Transform3D` on `world` flips y for display and the map view uses `/`
as its origin; the stored positions stay the true ones (a query of the .rrd reads metres).

Cost: every SDK call (`rr.log`, `rr.send_columns`) costs ~60-300 µs on the shared test machine,
so `VizLogger` buffers time series, poses and sensor hits and sends them in columns (FLUSH_TICKS,
FLUSH_WALL_S), logs constant components static once and skips unchanged boxes
(benchmarks/bench_viz.py). It also caches the time cursor: log through it, not around it.

`proto/` imports no other package of ours: scenario objects are read by duck typing
(`SceneInfo.from_scenario`) and the SNR heat map arrives as plain arrays.
"""

from __future__ import annotations

import math
import time
import uuid
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from proto.messages import (
    Association,
    Clock,
    Command,
    EdgeEvent,
    LinkBatch,
    LinkState,
    Obstacle,
    RobotTruth,
    Uplink,
    WorldLayout,
    WorldOpReply,
)

APP_ID = "darwin-edge"
TICK = "tick"
SIM_TIME = "sim_time"

# Sensor caps (twin/sensors.py: LDS-01 and Sec. 5.1). A reading at the cap means "no hit" and is
# not drawn; they are duplicated here because proto/ may not import twin/.
LASER_MAX_M = 3.5
CAMERA_MAX_M = 100.0
CAMERA_FOV_RAD = 1.3439
CAMERA_MAX_POINTS = 240  # a 1920-column row is decimated for drawing; the .rrd stays small
PATH_MAX_POINTS = 1000  # older points are thinned by 2 when full
PATH_MIN_STEP_M = 0.02  # ~one tick at lv_max (0.22 m/s * 0.1 s): no duplicate points when parked
# Time series, poses and sensor hits are buffered and sent in columns (rr.send_columns): one SDK
# call per entity per batch instead of one per message. A batch goes out after 10 ticks (1 s of
# sim time) or 0.1 s of wall time, whichever comes first: a lockstep run batches 10 ticks, a live
# run at 10 Hz is drawn within ~0.1 s.
FLUSH_TICKS = 10
TRUTH_TICKS_KEPT = 64  # per robot, for the pose error of estimates that arrive a few ticks late
FLUSH_WALL_S = 0.1
PATH_EVERY_TICKS = 5  # the whole strip is re-logged, so not every tick (the .rrd would grow as n^2)

# Colours (RGB). Truth in grey, the twin's boxes in orange, so the two read apart on the map.
WALL_RGB = (200, 200, 200)
TRUTH_RGB = (170, 170, 170)
TWIN_RGB = (255, 140, 0)
AP_RGB = (80, 160, 255)
LASER_RGB = (255, 60, 60)
CAMERA_RGB = (60, 220, 255)
ROBOT_PALETTE = (
    (46, 204, 113),
    (231, 76, 60),
    (155, 89, 182),
    (241, 196, 15),
    (26, 188, 156),
    (230, 126, 34),
    (52, 152, 219),
    (236, 240, 241),
)


# -- entity paths (DESIGN.md "Visualisation"; one place so that tests and blueprint agree) --------


def map_path() -> str:
    return "world/map"


def obstacle_path(source: str, obstacle_id: str) -> str:
    if source not in ("truth", "twin"):
        raise ValueError(f"obstacle source {source!r}: use 'truth' or 'twin'")
    return f"world/obstacles/{source}/{obstacle_id}"


# pose: the truth's body (Points2D) + heading (Arrows2D); odom: the pose the robot reports (uplink);
# corrected: the edge's localized pose (twin event values `<rid>.x_m`, `.y_m`, `.yaw_rad`)
ROBOT_PARTS = ("pose", "laser", "camera", "path", "target", "odom", "corrected")


def robot_path(robot_id: str, part: str) -> str:
    if part not in ROBOT_PARTS:
        raise ValueError(f"robot part {part!r}: use one of {ROBOT_PARTS}")
    return f"world/robots/{robot_id}/{part}"


def ap_path(ap_id: str) -> str:
    return f"world/aps/{ap_id}"


def heatmap_path(ap_id: str) -> str:
    return f"world/aps/{ap_id}/snr_map"


# cmd: [lv_mps, av_radps] as two series; dropped / delayed: the edge gate's running counts.
LINK_PARTS = ("assoc", "outage", "handover", "cmd", "dropped", "delayed")


def link_path(robot_id: str, part: str, ap_id: str | None = None) -> str:
    """links/<rid>/snr/<aid> (SNR per AP), or links/<rid>/{assoc,outage,handover}."""
    if part == "snr":
        if not ap_id:
            raise ValueError("links/<rid>/snr needs an AP id")
        return f"links/{robot_id}/snr/{ap_id}"
    if part not in LINK_PARTS:
        raise ValueError(f"link part {part!r}: use snr or one of {LINK_PARTS}")
    return f"links/{robot_id}/{part}"


# pose_error / odom_error: per robot, the distance (m) of the edge's corrected pose / the robot's
# odometry pose from the truth of the same tick (the sink has the truth; the edge never does)
EDGE_SERIES = ("similarity", "trigger", "reward", "steps", "pose_error", "odom_error")


def edge_path(name: str, robot_id: str | None = None) -> str:
    if name not in EDGE_SERIES:
        raise ValueError(f"edge series {name!r}: use one of {EDGE_SERIES}")
    return f"edge/{name}/{robot_id}" if robot_id else f"edge/{name}"


# Fleet statistics, the quantities of the paper's Tables 5 and 6, as running values.
STATS = ("collisions", "avg_steps", "avg_reward", "outage_ratio", "handovers_per_trial", "trials")


def stats_path(name: str, ap_id: str | None = None) -> str:
    if name == "share":
        if not ap_id:
            raise ValueError("stats/share needs an AP id")
        return f"stats/share/{ap_id}"
    if name not in STATS:
        raise ValueError(f"stats series {name!r}: use share or one of {STATS}")
    return f"stats/{name}"


LOG_EVENTS = "log/events"
LOG_ERRORS = "log/errors"
LOG_WORLD = "log/world"


# -- the static scene ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ApInfo:
    id: str
    x_m: float
    y_m: float


@dataclass(frozen=True)
class RobotInfo:
    id: str
    start_x_m: float
    start_y_m: float
    start_yaw_rad: float
    target_x_m: float
    target_y_m: float


@dataclass(frozen=True)
class SceneInfo:
    """What the recording needs to know of a scenario, as plain data (proto/ cannot import twin/)."""

    name: str
    bounds_m: tuple[float, float, float, float]  # x_min, x_max, y_min, y_max
    walls_m: tuple[tuple[float, float, float, float], ...]  # interior walls x1, y1, x2, y2
    aps: tuple[ApInfo, ...]
    robots: tuple[RobotInfo, ...]
    obstacles: tuple[Obstacle, ...]  # the scenario's own layout (world keeper's revision 0)
    dt_s: float = 0.1
    robot_radius_m: float = 0.105
    target_radius_m: float = 0.2

    def __post_init__(self) -> None:
        x0, x1, y0, y1 = self.bounds_m
        if not (x0 < x1 and y0 < y1) or not all(math.isfinite(v) for v in self.bounds_m):
            raise ValueError(f"scene {self.name}: bounds_m {self.bounds_m} must be finite with min < max")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"scene {self.name}: dt_s {self.dt_s} must be > 0")
        ap_ids = [a.id for a in self.aps]
        if len(set(ap_ids)) != len(ap_ids):
            raise ValueError(f"scene {self.name}: duplicate AP ids {ap_ids}")

    @classmethod
    def from_scenario(cls, sc: Any) -> SceneInfo:
        """Read a `twin.scenario.Scenario` by its attributes (no import of twin/ from proto/)."""
        m = sc.map
        return cls(
            name=sc.name,
            bounds_m=(m.x_min_m, m.x_max_m, m.y_min_m, m.y_max_m),
            walls_m=tuple((w.x1_m, w.y1_m, w.x2_m, w.y2_m) for w in m.walls),
            aps=tuple(ApInfo(a.id, a.x_m, a.y_m) for a in sc.aps),
            robots=tuple(
                RobotInfo(r.id, r.start.x_m, r.start.y_m, r.start.yaw_rad, r.target.x_m, r.target.y_m)
                for r in sc.robots
            ),
            obstacles=tuple(
                Obstacle(id=b.id, cx_m=b.cx_m, cy_m=b.cy_m, w_m=b.w_m, h_m=b.h_m, height_m=b.height_m)
                for b in sc.obstacles
            ),
            dt_s=sc.dt_s,
            robot_radius_m=sc.robot_model.radius_m,
            target_radius_m=sc.robot_model.target_radius_m,
        )

    def ap_index(self, ap_id: str) -> int:
        """1-based position of an AP in the scenario (the association plot's y value); 0 if unknown."""
        for k, a in enumerate(self.aps):
            if a.id == ap_id:
                return k + 1
        return 0


def packed(rgb: Sequence[int], alpha: int = 255) -> np.ndarray:
    """0xRRGGBBAA as a one-element uint32 array: rerun's fast path (no per-call colour parsing)."""
    r, g, b = (int(c) for c in rgb[:3])
    a = int(rgb[3]) if len(rgb) > 3 else alpha
    return np.array([(r << 24) | (g << 16) | (b << 8) | a], dtype=np.uint32)


def robot_rgb(robot_id: str, scene: SceneInfo | None = None) -> tuple[int, int, int]:
    ids = [r.id for r in scene.robots] if scene is not None else []
    k = ids.index(robot_id) if robot_id in ids else sum(map(ord, robot_id))
    return ROBOT_PALETTE[k % len(ROBOT_PALETTE)]


# -- recordings ------------------------------------------------------------------------------------


def new_recording(run: str, recording_id: str | None = None) -> rr.RecordingStream:
    """One recording per run: the application id is fixed, the recording id derives from the run id
    so that every tool that names the run (sink, launcher, a later viewer) finds the same one."""
    rid = recording_id or str(uuid.uuid5(uuid.NAMESPACE_URL, f"darwin-edge/{run}"))
    return rr.RecordingStream(APP_ID, recording_id=rid)


def set_tick(rec: rr.RecordingStream, tick: int, dt_s: float) -> None:
    """Both timelines from the sim tick; set_time is per thread, so call it where you log."""
    rec.set_time(TICK, sequence=int(tick))
    rec.set_time(SIM_TIME, duration=float(tick) * dt_s)


def box_arrays(obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray]:
    centers = np.array([[o.cx_m, o.cy_m] for o in obstacles], dtype=np.float64).reshape(-1, 2)
    sizes = np.array([[o.w_m, o.h_m] for o in obstacles], dtype=np.float64).reshape(-1, 2)
    return centers, sizes


def log_static_scene(rec: rr.RecordingStream, scene: SceneInfo) -> None:
    """Floor, walls, APs and the y-up display flip, once, `static=True` (STYLE.md 9)."""
    rec.log("world", rr.Transform3D(mat3x3=[[1, 0, 0], [0, -1, 0], [0, 0, 1]]), static=True)
    x0, x1, y0, y1 = scene.bounds_m
    floor = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    strips = [floor] + [[[a, b], [c, d]] for a, b, c, d in scene.walls_m]
    rec.log(
        map_path(),
        rr.LineStrips2D(strips, colors=[WALL_RGB], radii=[0.03], draw_order=10.0),
        static=True,
    )
    for ap in scene.aps:
        rec.log(
            ap_path(ap.id),
            rr.Points2D([[ap.x_m, ap.y_m]], radii=[0.09], colors=[AP_RGB], labels=[ap.id], draw_order=40.0),
            static=True,
        )


def snr_rgb(snr_db: np.ndarray, lo_db: float = 0.0, hi_db: float = 30.0) -> np.ndarray:
    """A dark-blue -> green -> yellow ramp over [lo, hi] dB (Table 4 spans about 0-30 dB)."""
    anchors = np.array([[30, 20, 90], [30, 120, 160], [60, 190, 90], [250, 230, 40]], dtype=np.float64)
    u = np.clip((np.asarray(snr_db, dtype=np.float64) - lo_db) / (hi_db - lo_db), 0.0, 1.0)
    pos = u * (len(anchors) - 1)
    k = np.minimum(pos.astype(np.int64), len(anchors) - 2)
    frac = (pos - k)[..., None]
    return (anchors[k] * (1.0 - frac) + anchors[k + 1] * frac).astype(np.uint8)


def log_heatmaps(
    rec: rr.RecordingStream,
    ap_ids: Sequence[str],
    xs_m: np.ndarray,
    ys_m: np.ndarray,
    mean_db: np.ndarray,
    outage_db: float | None = None,
) -> None:
    """One static SNR heat map per AP (mean of the campaign's samples per grid point, Fig. 7).

    `mean_db` is (n_ap, nx, ny) as `twin.replay.RadioTwin.mean_map_db`. Each AP's map is an RGB
    image, one pixel per grid cell, scaled into metres by a transform; cells in outage (Eq. 12:
    mean SNR < lambda) are drawn at a third of their brightness so the dead zones read at a glance.
    """
    xs = np.asarray(xs_m, dtype=np.float64)
    ys = np.asarray(ys_m, dtype=np.float64)
    grid = np.asarray(mean_db, dtype=np.float64)
    if grid.shape != (len(ap_ids), xs.size, ys.size):
        raise ValueError(
            f"heat map shape {grid.shape} does not match {len(ap_ids)} APs x {xs.size} x {ys.size} grid"
        )
    if not np.isfinite(grid).all():
        raise ValueError("heat map holds non-finite SNR values")
    if (
        xs.size > 1
        and not np.allclose(np.diff(xs), xs[1] - xs[0])
        or ys.size > 1
        and not np.allclose(np.diff(ys), ys[1] - ys[0])
    ):
        raise ValueError("heat map grid must be evenly spaced in x and in y")
    dx = float(xs[1] - xs[0]) if xs.size > 1 else 0.5
    dy = float(ys[1] - ys[0]) if ys.size > 1 else 0.5
    # One pixel per grid point, placed by a transform: pixel (u, v) covers the cell around
    # (xs[u], ys[v]), so image row v is the v-th y (the flip on "world" puts high y on top).
    to_metres = rr.Transform3D(translation=[xs[0] - dx / 2, ys[0] - dy / 2, 0.0], scale=[dx, dy, 1.0])
    for k, aid in enumerate(ap_ids):
        snr = grid[k].T  # (ny, nx)
        rgb = snr_rgb(snr)
        if outage_db is not None:
            rgb = np.where((snr < outage_db)[..., None], (rgb // 3).astype(np.uint8), rgb)
        rec.log(heatmap_path(aid), to_metres, rr.Image(rgb, draw_order=-10.0), static=True)


def default_blueprint(scene: SceneInfo, robot_ids: Sequence[str] | None = None) -> rrb.Blueprint:
    """The one default blueprint (STYLE.md 9): map with heat-map tabs, link plots, edge plots, log."""
    rids = list(robot_ids) if robot_ids is not None else [r.id for r in scene.robots]
    x0, x1, y0, y1 = scene.bounds_m
    pad = 0.3
    # The map views use "/" as origin so that the y flip on "world" applies; their y range is
    # therefore the negated one.
    bounds = rrb.VisualBounds2D(x_range=[x0 - pad, x1 + pad], y_range=[-y1 - pad, -y0 + pad])
    hide_maps = [f"- {heatmap_path(a.id)}" for a in scene.aps]
    map_view = rrb.Spatial2DView(
        origin="/", contents=["+ world/**", *hide_maps], name="map", visual_bounds=bounds
    )
    heat_views = [
        rrb.Spatial2DView(
            origin="/",
            contents=[
                "+ world/**",
                *[h for h in hide_maps if h != f"- {heatmap_path(a.id)}"],
                # Entity filters take no wildcard inside a path: name each robot's sensor hits.
                *[f"- {robot_path(r, part)}" for r in rids for part in ("laser", "camera")],
            ],
            name=f"SNR {a.id}",
            visual_bounds=bounds,
        )
        for a in scene.aps
    ]
    snr_view = rrb.TimeSeriesView(
        origin="/", contents=[f"+ links/{r}/snr/**" for r in rids], name="SNR per AP (dB)"
    )
    link_view = rrb.TimeSeriesView(
        origin="/",
        contents=[f"+ links/{r}/{p}" for r in rids for p in ("assoc", "outage", "handover")],
        name="association / outage / handover",
    )
    gate_view = rrb.TimeSeriesView(
        origin="/",
        contents=[f"+ links/{r}/{p}" for r in rids for p in ("dropped", "delayed")],
        name="frames dropped / delayed by the gate",
    )
    edge_view = rrb.TimeSeriesView(
        origin="/", contents=["+ edge/similarity", "+ edge/trigger"], name="similarity and trigger"
    )
    pose_view = rrb.TimeSeriesView(
        origin="/",
        contents=["+ edge/pose_error/**", "+ edge/odom_error/**"],
        name="pose error vs truth (m): corrected / odometry",
    )
    reward_view = rrb.TimeSeriesView(
        origin="/", contents=["+ edge/reward/**", "+ stats/avg_reward"], name="reward"
    )
    counts_view = rrb.TimeSeriesView(
        origin="/",
        contents=["+ stats/collisions", "+ stats/avg_steps", "+ stats/trials", "+ edge/steps/**"],
        name="collisions and steps",
    )
    ratios_view = rrb.TimeSeriesView(
        origin="/",
        contents=["+ stats/share/**", "+ stats/outage_ratio", "+ stats/handovers_per_trial"],
        name="AP share, outage ratio, handovers per trial",
    )
    log_view = rrb.TextLogView(origin="/", contents=["+ log/**"], name="edge events and errors")
    left = rrb.Vertical(map_view, rrb.Tabs(*heat_views, name="SNR heat maps"), row_shares=[3.0, 2.0])
    right = rrb.Vertical(
        rrb.Horizontal(snr_view, link_view),
        rrb.Horizontal(edge_view, pose_view, reward_view),
        rrb.Horizontal(counts_view, ratios_view, gate_view),
        log_view,
        row_shares=[1.0, 1.0, 1.0, 1.0],
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[1.2, 1.0]),
        rrb.TimePanel(timeline=TICK, expanded=False),
        collapse_panels=True,
    )


# -- message -> archetype ----------------------------------------------------------------------------


@dataclass
class _RobotStats:
    trial_start_tick: int | None = None
    last_tick: int = -1
    collided: bool = False
    reached: bool = False
    ap_id: str = ""
    path: list[tuple[float, float]] = field(default_factory=list)
    path_dirty: bool = False
    path_logged_tick: int = -(10**9)
    reward_sum: float = 0.0
    dropped: int = 0
    delayed: int = 0
    reached_tick: int = -1
    watchdog: bool = False
    truths: dict[int, tuple[float, float]] = field(default_factory=dict)  # recent ticks' true x, y


@dataclass
class _Rows:
    """Buffered rows of one Points2D (+ Arrows2D) entity: per tick, its points and one colour."""

    ticks: list[int] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    colors: list[int] = field(default_factory=list)
    vectors: list[np.ndarray] = field(default_factory=list)


@dataclass
class FleetStats:
    """Running totals behind the stats/* series (Tables 5 and 6 quantities), over all robots."""

    collisions: int = 0
    trials_done: int = 0
    steps_done: int = 0
    reward_done: float = 0.0
    handovers: int = 0
    truth_ticks: int = 0
    ticks_on_ap: dict[str, int] = field(default_factory=dict)
    assoc_links: int = 0
    outage_links: int = 0

    def trials(self, robots_running: int) -> int:
        return self.trials_done + robots_running


class VizLogger:
    """Turns decoded messages into archetypes on one recording, on the sim-tick timeline.

    One instance per recording, used from one thread (rerun's time cursor is per thread). It keeps
    the small state that a picture needs: each robot's path, the last odometry pose for the laser,
    which twin boxes and true boxes are on screen (so removed ones are cleared), and the running
    statistics. Rows are buffered (FLUSH_TICKS): call `finish()` before flushing or closing the
    recording, or the last batch is lost.
    """

    def __init__(self, rec: rr.RecordingStream, scene: SceneInfo):
        self.rec = rec
        self.scene = scene
        self.counts: dict[str, int] = {}
        self.stats = FleetStats()
        self._robots: dict[str, _RobotStats] = {}
        self._truth_ids: set[str] = set()
        self._twin_ids: set[str] = set()
        self._layout_revision = -1
        self._cam_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._boxes_on_screen: dict[str, tuple[float, float, float, float]] = {}
        self._time_tick = -1
        self._stats_tick = -1  # tick of the statistics not yet logged (-1: none pending)
        self._cmd_named: set[str] = set()
        self._series: dict[str, tuple[list[int], list]] = {}
        self._rows: dict[str, _Rows] = {}
        self._buf_first_tick: int | None = None
        self._buf_first_wall = 0.0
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
        if self._buf_first_tick is not None and (
            tick - self._buf_first_tick >= FLUSH_TICKS
            or time.monotonic() - self._buf_first_wall >= FLUSH_WALL_S
        ):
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

    def _buffered(self) -> None:
        if self._buf_first_tick is None:
            self._buf_first_tick = self._time_tick
            self._buf_first_wall = time.monotonic()

    def _scalar(self, path: str, value: float | list[float]) -> None:
        """A time-series point at the current tick (buffered, see FLUSH_TICKS)."""
        ticks, values = self._series.setdefault(path, ([], []))
        ticks.append(self._time_tick)
        values.append(value)
        self._buffered()

    def _row(
        self, path: str, positions: np.ndarray, color: np.ndarray, vectors: np.ndarray | None = None
    ) -> None:
        """One tick's points (and heading arrows) of an entity (buffered, see FLUSH_TICKS); an
        empty `positions` clears what the entity showed."""
        rows = self._rows.get(path)
        if rows is None:
            rows = self._rows[path] = _Rows()
        rows.ticks.append(self._time_tick)
        rows.positions.append(positions)
        rows.colors.append(int(color[0]))
        if vectors is not None:
            rows.vectors.append(vectors)
        self._buffered()

    def _static_once(self, path: str, *archetypes: Any) -> None:
        """Components that never change (radius, label, draw order), logged static the first time."""
        if path not in self._static_done:
            self.rec.log(path, *archetypes, static=True)
            self._static_done.add(path)

    def flush_due(self) -> None:
        """Flush the buffers if their wall-clock deadline passed (the sink calls it when idle)."""
        if self._buf_first_tick is not None and time.monotonic() - self._buf_first_wall >= FLUSH_WALL_S:
            self.flush_buffers()

    def flush_buffers(self) -> None:
        """Send every buffered time-series point, pose and sensor row as columns."""
        dt_s = self.scene.dt_s
        for path, (ticks, values) in self._series.items():
            t = np.asarray(ticks, dtype=np.int64)
            v = np.asarray(values, dtype=np.float64)
            if v.ndim == 1:
                cols = rr.Scalars.columns(scalars=v)
            else:
                cols = rr.Scalars.columns(scalars=v.ravel()).partition([v.shape[1]] * v.shape[0])
            index = [rr.TimeColumn(TICK, sequence=t), rr.TimeColumn(SIM_TIME, duration=t * dt_s)]
            self.rec.send_columns(path, indexes=index, columns=cols)
        for path, rows in self._rows.items():
            t = np.asarray(rows.ticks, dtype=np.int64)
            lengths = [len(p) for p in rows.positions]
            pos = np.concatenate(rows.positions) if sum(lengths) else np.zeros((0, 2))
            colors = np.asarray(rows.colors, dtype=np.uint32)
            cols = [
                *rr.Points2D.columns(positions=pos).partition(lengths),
                *rr.Points2D.columns(colors=colors),
            ]
            if rows.vectors:
                cols += [
                    *rr.Arrows2D.columns(origins=pos, vectors=np.concatenate(rows.vectors)).partition(
                        lengths
                    ),
                    *rr.Arrows2D.columns(colors=colors),
                ]
            index = [rr.TimeColumn(TICK, sequence=t), rr.TimeColumn(SIM_TIME, duration=t * dt_s)]
            self.rec.send_columns(path, indexes=index, columns=cols)
        self._series.clear()
        self._rows.clear()
        self._buf_first_tick = None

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

    def _robot(self, rid: str) -> _RobotStats:
        st = self._robots.get(rid)
        if st is None:
            st = self._robots[rid] = _RobotStats()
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
        self, rid: str, st: _RobotStats, x_m: float, y_m: float, tick: int, force: bool = False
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
            ranges = np.frombuffer(msg.laser, dtype="<f4").astype(np.float64)
            angles = yaw + np.arange(msg.laser_n) * (2.0 * math.pi / msg.laser_n)
            hit = ranges < LASER_MAX_M - 1e-4  # the cap means "nothing within range"
            r, a = ranges[hit], angles[hit]
            pts = np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1)
            path = robot_path(rid, "laser")
            self._static_once(path, rr.Points2D.from_fields(radii=0.02, draw_order=30.0))
            self._row(path, pts, _LASER_RGBA)
        if msg.camera_n:
            depth = np.frombuffer(msg.camera, dtype="<f4").astype(np.float64)
            idx, tans = self._camera_columns(msg.camera_n)
            z = depth[idx]
            ok = z < CAMERA_MAX_M - 1e-3
            z, t = z[ok], tans[ok]
            # Column ray (1, tan) in the robot frame; its parameter is the z-depth (twin/sensors.py).
            c, s = math.cos(yaw), math.sin(yaw)
            pts = np.stack([x + z * (c - t * s), y + z * (s + t * c)], axis=1)
            path = robot_path(rid, "camera")
            self._static_once(path, rr.Points2D.from_fields(radii=0.015, draw_order=29.0))
            self._row(path, pts, _CAMERA_RGBA)

    def _camera_columns(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Decimated column indices and their ray tangents (pinhole, column 0 on the left)."""
        cached = self._cam_cache.get(n)
        if cached is None:
            stride = max(1, math.ceil(n / CAMERA_MAX_POINTS))
            idx = np.arange(0, n, stride)
            focal_px = (n / 2.0) / math.tan(CAMERA_FOV_RAD / 2.0)
            cached = (idx, (n / 2.0 - (idx + 0.5)) / focal_px)
            self._cam_cache[n] = cached
        return cached

    def _command(self, msg: Command) -> None:
        rid = msg.robot_id
        path = link_path(rid, "cmd")
        if rid not in self._cmd_named:  # series names once, static (rerun's SeriesLines)
            self.rec.log(path, rr.SeriesLines(names=["lv_mps", "av_radps"]), static=True)
            self._cmd_named.add(rid)
        self._scalar(path, [msg.lv_mps, msg.av_radps])
        # the chosen AP travels in every command (the edge's Association only on a change)
        self._scalar(link_path(rid, "assoc"), float(self.scene.ap_index(msg.ap_id)))
        if msg.stop:
            self.rec.log(LOG_EVENTS, rr.TextLog(f"{rid}: stop command for tick {msg.for_tick}", level="WARN"))

    def _link(self, msg: LinkState) -> None:
        rid = msg.robot_id
        self._scalar(link_path(rid, "snr", msg.ap_id), msg.snr_db)
        if msg.associated:
            self._scalar(link_path(rid, "outage"), 1.0 if msg.outage else 0.0)
            self._scalar(link_path(rid, "handover"), 1.0 if msg.in_handover else 0.0)
            fs = self.stats
            fs.assoc_links += 1
            fs.outage_links += int(msg.outage)
            self._stats_tick = max(self._stats_tick, msg.h.tick)

    def _links(self, msg: LinkBatch) -> None:
        for ls in msg.states():
            self._link(ls)

    def _assoc(self, msg: Association) -> None:
        self._scalar(link_path(msg.robot_id, "assoc"), float(self.scene.ap_index(msg.ap_id)))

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
        if "reward" in msg.values and msg.robot_id:
            self.log_reward(msg.robot_id, msg.h.tick, msg.values["reward"])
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
        level = {"error": "ERROR", "safety_stop": "WARN", "trigger": "WARN"}.get(msg.kind, "INFO")
        who = f" {msg.robot_id}" if msg.robot_id else ""
        parts = [f"{msg.kind}{who}"]
        if msg.similarity is not None:
            parts.append(f"similarity {msg.similarity:.3f}")
        if msg.values:
            parts.append(", ".join(f"{k}={v:g}" for k, v in sorted(msg.values.items())))
        if msg.text:
            parts.append(msg.text)
        rec.log(LOG_ERRORS if msg.kind == "error" else LOG_EVENTS, rr.TextLog(": ".join(parts), level=level))

    def log_reward(self, robot_id: str, tick: int, reward: float) -> None:
        """One step's reward f (Eq. 6) for a robot at `tick`; summed per trial for stats/avg_reward.
        The sink computes it from what crossed the network (scenarios.rerun_sink.RewardTracker)."""
        if not math.isfinite(reward):
            self.log_error(f"{robot_id}: non-finite reward {reward} at tick {tick} not plotted", tick)
            return
        self._at(tick)
        self._scalar(edge_path("reward", robot_id), float(reward))
        st = self._robot(robot_id)
        if st.reached and tick == st.reached_tick:
            self.stats.reward_done += float(reward)  # the arrival step belongs to the ended trial
            self._stats_tick = max(self._stats_tick, tick)
        else:
            st.reward_sum += float(reward)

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
    LinkState: VizLogger._link,
    LinkBatch: VizLogger._links,
    Association: VizLogger._assoc,
    WorldLayout: VizLogger._world,
    WorldOpReply: VizLogger._world_reply,
    EdgeEvent: VizLogger._edge_event,
}


# -- reading a recording back -----------------------------------------------------------------


@dataclass
class RrdRows:
    """Every row logged on one entity: tick (None when static) and component values by column."""

    ticks: list[int | None] = field(default_factory=list)
    values: dict[str, list] = field(default_factory=lambda: defaultdict(list))

    def at(self, tick: int, column: str) -> Any:
        """The value of `column` logged at `tick` (the last one if several); KeyError if none."""
        col = self.values.get(column, [])
        hits = [k for k, t in enumerate(self.ticks) if t == tick and k < len(col) and col[k] is not None]
        if not hits:
            raise KeyError(f"nothing in {column} at tick {tick}; ticks {self.ticks}")
        return self.values[column][hits[-1]]

    def series(self, column: str = "Scalars:scalars") -> dict[int, float]:
        return {
            t: v[0]
            for t, v in zip(self.ticks, self.values.get(column, [None] * len(self.ticks)), strict=True)
            if t is not None and v is not None
        }


def read_rrd(path: str | Path) -> dict[str, RrdRows]:
    """Every entity of the first recording in an .rrd, by path without the leading "/" (for tests
    and quick analysis; rerun.dataframe is gone in 0.41, so this reads chunks with RrdReader)."""
    from rerun.chunk import RrdReader

    out: dict[str, RrdRows] = defaultdict(RrdRows)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n not in ("rerun.controls.RowId", "log_time", "sim_time")]
        cols = {n: batch.column(n).to_pylist() for n in names}
        rows = out[chunk.entity_path.lstrip("/")]
        ticks = cols.pop("tick", [None] * batch.num_rows)
        start = len(rows.ticks)
        rows.ticks.extend(ticks)
        for n, v in cols.items():
            col = rows.values[n]
            col.extend([None] * (start - len(col)))
            col.extend(v)
        for col in rows.values.values():
            col.extend([None] * (len(rows.ticks) - len(col)))
    return dict(out)
