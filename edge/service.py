"""The edge service: gate -> Module 1 -> Module 2 -> Module 3 -> safety stop -> commands (Sec. 4).

Two layers, in the house style (pure core, imperative shell):

- `EdgeCore` owns the state of the edge and does one tick's work on decoded messages: the link
  gate (`edge.gate`), Module 1 (`twin.detect.detect_frame` on every frame that passes, folded into
  the twin instance by `twin.twin_instance.update`), Module 2 (`twin.similarity.Trigger`),
  Module 3 (`edge.state.build_state` from the uplink's *odometry* pose and the float32 sensor
  arrays as received, the per-AP SNR from the link states, the previous executed command; one
  batched actor pass for all robots; `edge.policy.command_from_action`, the decision path the
  training env shares: decode, AP strategy, 25 cm safety stop), and the
  background retrainer (`edge.retrain`). It returns the messages to publish; it opens no session
  and reads no clock except `time.perf_counter` for the stage timings it reports.
- `EdgeService` is the zenoh shell: a `proto.runtime.Inbox` (callbacks only append; the loop
  blocks on it until something arrives and drains it with `try_recv`), liveliness of robots and
  APs, the lockstep wait, publishers, clean close.

The edge never subscribes to robot truth or to the world keeper's layout: the twin learns only
from sensor frames (docs/architecture.md, "Module placement in the edge").

Lockstep (docs/architecture.md, step 4): after `Clock(t)` the edge waits until every live robot's
uplink of `t` and every live AP's link state for (robot, `t`) have arrived, or `tick_timeout_s`
passed (a newer clock tick also closes `t` at once), then gates and serves every robot, publishes
`Command(for_tick=t+1)` where the downlink is usable (and `Association` when a robot's chosen AP
changes), and finally `Ack(role="edge")`. A robot whose liveliness token vanishes is dead: the edge stops waiting for
it, publishes an "error" event naming it and serves the others. A robot that misses two deadlines
in a row without a token is not waited for until it sends again (one slow robot cannot halve the
run's tick rate).
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from edge import gate as gate_mod
from edge.gate import FrameEvent, Gate, GateResult
from edge.policy import Policy, command_from_action, encode_action
from edge.retrain import SAFETY_BUDGET_STEPS, TRIGGER_BUDGET_STEPS, Retrainer, RetrainJob, RetrainResult
from edge.reward_report import ScoredFrame, step_reward
from edge.safety import STOP
from edge.safety import Command as DriveCommand
from edge.state import CAMERA_BINS, LASER_RAYS, build_state, state_size, target_error
from edge.strategies import STRATEGIES, ap_distances_m
from proto import keys
from proto.codec import ProtoError, decode
from proto.messages import (
    Ack,
    Association,
    Clock,
    Command,
    EdgeEvent,
    LinkBatch,
    LinkState,
    Obstacle,
    Uplink,
    _Msg,
)
from proto.stamp import Freshness, Stamper
from twin import twin_instance as twin_mod
from twin.detect import StaticMap, detect_frame, params_for, walls_array
from twin.link import boot_ap_ids
from twin.localize import LocalizeParams, Localizer, LocalizeResult, LocalMap
from twin.scenario import Point2D, Pose2D, Scenario
from twin.sensors import CAMERA_MAX_M
from twin.similarity import DEFAULT_TOLERANCE, Trigger

log = logging.getLogger("darwin.edge")

DEFAULT_TICK_TIMEOUT_S = 1.0  # below the clock's 2 s ack timeout, so the edge acks before it gives up
MISSED_DEADLINES_BEFORE_ABSENT = 2
MAX_TWIN_BACKLOG_TICKS = 20  # ticks of frames waiting for Modules 1-2 before the oldest are shed
# Longest block on the inbox with nothing arriving: bounds how late a stop signal is seen.
MAX_WAIT_S = 0.1
# The edge's main thread is busy most of a K = 16 tick (Modules 1-3). zenoh's receive thread runs
# the inbox callbacks and needs the GIL for each sample: at the default 5 ms switch interval a busy
# main thread lets in about one sample per 5 ms (a K = 16 tick brings ~150 uplinks and link states).
SWITCH_INTERVAL_S = 0.0005


@dataclass
class _TwinBucket:
    """One closed tick's passing frames on their way through Module 1 (see EdgeCore.twin_step)."""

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


class EdgeConfigError(ValueError):
    """The edge cannot start as asked (policy, strategy or scenario do not fit)."""


@dataclass(frozen=True)
class EdgeSettings:
    run: str
    scenario: Scenario
    strategy: str  # closest | best | learned (edge.strategies)
    policy_path: Path | None = None  # None: the deterministic go-to-target controller (tests)
    seed: int = 0
    retrain: bool = True
    tick_timeout_s: float = DEFAULT_TICK_TIMEOUT_S
    detect_method: str = "improved"  # twin.detect: "paper" or "improved"
    trigger_tolerance: float = DEFAULT_TOLERANCE  # Module 2 tolerance (twin.similarity)
    trigger_cooldown_ticks: int = 10  # one change spread over a few ticks raises one trigger
    # ... and the reference follows the twin during the cooldown, so the rest of that change,
    # folded in by the tracker after the firing, does not fire again (twin.similarity.Trigger)
    trigger_follow_in_cooldown: bool = True
    # The first ticks the edge serves build the twin from nothing: every shelf "appears". Firings
    # then rebase the trigger's reference without retraining (the policy was trained on this floor).
    trigger_warmup_ticks: int = 5
    # RL fine-tuning budgets in env steps (edge.retrain): Sec. 4.2's "one trial" after a trigger
    # and "a few trials" after a safety stop
    trigger_budget_steps: int = TRIGGER_BUDGET_STEPS
    safety_budget_steps: int = SAFETY_BUDGET_STEPS
    safety_retrain_cooldown_ticks: int = 50
    retrain_max_steps: int | None = None  # per retraining trial; None: the scenario's max_steps
    twin_event_every: int = 1  # publish the twin instance every N ticks (similarity: every tick)
    # Either way each robot is served as soon as its frame and link states are in, and every robot
    # that is ready at that moment is served in the same call, before any twin work. False
    # (default): one (1, N) actor pass per robot, bit-identical to single-robot inference (lockstep
    # reproduces the env). True: one batched pass for the robots ready together (16 robots of the
    # 3 x 500 actor: ~0.3 ms instead of ~3 ms; bits differ ~1e-9 with the batch's size). `darwin up
    # --rtf` turns it on: in real time the robots' frames come in a burst and nothing is replayed.
    batch_inference: bool = False
    # None (default): retraining runs in wall-clock time beside the run and swaps when it is done.
    # N: it is modelled as taking N ticks: a job started between ticks t and t + 1 swaps in right
    # before tick t + 1 + N, which waits for it (lockstep runs with retraining stay reproducible;
    # give the clock an ack timeout above the retraining time).
    retrain_hold_ticks: int | None = None
    # True: from the moment a retraining job is asked for until it is swapped in (or fails), every
    # robot is held (lv = av = 0) and resumes on the retrained policy. `darwin demo` turns it on so
    # that its story (move, detection, retraining, swap, the route finished on the new policy) does
    # not depend on how fast the machine trains; default off (Sec. 4.2: the old policy keeps serving).
    hold_while_retraining: bool = False
    # ...but not again within this many ticks of a release: a held robot's twin keeps changing a
    # little (odometry heading drift at rest moves the boxes it registers) and re-triggers, and each
    # new hold would stop it again (measured in the demo: a trigger every 40-70 s while held)
    hold_cooldown_ticks: int = 600
    # Localization before Module 1 (twin.localize): each robot's pose from its odometry and laser
    # against the walls and the twin's static obstacles. Module 1, the masks of the other robots
    # and the retraining start use the corrected pose; Module 3's state keeps the odometry pose
    # the policy was trained on (docs/detection.md, "Localization"). False: the odometry pose, as
    # before.
    localize: bool = True
    localize_params: LocalizeParams = LocalizeParams()
    # The twin's static obstacles in the localization map (confirmed at full confidence, seen
    # `localize_min_hits` times, refreshed every `localize_map_every_ticks`). Off by default,
    # measured: on the warehouse (4 robots, 300 ticks) the corrected pose's p99 error was 7.6 cm
    # with them and 0.8 cm with the walls alone (a rack's box comes from the poses that built it
    # and its ends from the size prior, so it drifts with them and pulls along the aisle); on S2
    # the walls are always in view.
    localize_twin_boxes: bool = False
    localize_min_hits: int = 10
    localize_map_every_ticks: int = 10
    # Module 1 masks a robot whose newest frame is n ticks old with its radius grown by
    # n * dt * lv_max (capped at 0.5 m): it may have driven that far (an outage drops its frames,
    # not its motion). False: the radius alone, as before.
    mask_grow_stale: bool = True


# ---------------------------------------------------------------------------------------------
# Module 3 decision


def goto_target(
    x_m: float, y_m: float, yaw_rad: float, target: Point2D, lv_max_mps: float, av_max_radps: float
) -> tuple[float, float]:
    """`--policy none`: a deterministic go-to-target controller (no learning, no obstacle logic).

    Turn toward the target with av = 1.5 x heading error (clipped to av_max); drive at
    lv_max x cos(heading error) when facing within 90 degrees, slowing inside 0.5 m. It exists so
    the service can be tested and benchmarked without a trained policy; the safety stop still
    applies on top of it.
    """
    dist_m, err_rad = target_error(x_m, y_m, yaw_rad, target.x_m, target.y_m)
    av = float(np.clip(1.5 * err_rad, -av_max_radps, av_max_radps))
    lv = lv_max_mps * max(0.0, math.cos(err_rad)) * min(1.0, dist_m / 0.5)
    return float(lv), av


@dataclass
class _Robot:
    rid: str
    target: Point2D
    prev_cmd: DriveCommand = STOP
    pose: Pose2D | None = None  # newest odometry pose
    pose_tick: int = -1  # the tick of the frame that brought it
    ap_id: str = ""  # the AP the edge last commanded
    assoc_sent: str = ""  # the AP of the last Association published (sent on a change only)
    dead: bool = False
    alive_seen: bool = False
    missed: int = 0  # consecutive lockstep deadlines missed
    last_safety_retrain_tick: int = -(10**9)
    localizer: Localizer | None = None  # created at the robot's first frame in Module 1
    located: LocalizeResult | None = None  # the newest localization result
    located_tick: int = -1  # the tick of that result
    loc_counts: dict = field(default_factory=dict)  # localization statuses seen, counted
    scored: ScoredFrame | None = None  # the last frame whose step reward went out (edge.reward_report)


@dataclass
class StageTimes:
    """Wall seconds spent per stage over the run (benchmarks/bench_edge.py, fig12)."""

    gate_s: float = 0.0
    m1_s: float = 0.0
    m2_s: float = 0.0
    m3_s: float = 0.0
    loc_s: float = 0.0  # localization (before Module 1), also counted in m1_s
    loc_frames: int = 0
    ticks: int = 0
    frames: int = 0
    inferences: int = 0


@dataclass
class TickOutput:
    tick: int
    publish: list[tuple[str, _Msg]] = field(default_factory=list)
    served: list[str] = field(default_factory=list)  # robots a command was sent to


class EdgeCore:
    """Everything the edge does between receiving frames and publishing messages (no zenoh)."""

    def __init__(
        self,
        settings: EdgeSettings,
        *,
        policy: Policy | None,
        boot: int,
        retrainer: Retrainer | None = None,
    ):
        sc = settings.scenario
        if settings.strategy not in STRATEGIES:
            raise EdgeConfigError(f"unknown AP strategy {settings.strategy!r}; allowed: {list(STRATEGIES)}")
        if policy is None and settings.strategy == "learned":
            raise EdgeConfigError(
                "--strategy learned needs a trained policy (its AP outputs); got --policy none"
            )
        self.n_aps = len(sc.aps)
        if policy is not None:
            want = state_size(self.n_aps)
            if policy.obs_dim != want or policy.n_aps != self.n_aps:
                raise EdgeConfigError(
                    f"policy {settings.policy_path}: state size {policy.obs_dim} for {policy.n_aps} APs, "
                    f"but scenario {sc.name} has {self.n_aps} APs (state size {want})"
                )
        self.settings = settings
        self.scenario = sc
        self.policy = policy
        self.retrainer = retrainer
        self.run = settings.run
        self.stamper = Stamper(settings.run, "edge", boot)
        self.ap_ids = tuple(a.id for a in sc.aps)
        self.ap_xy_m = np.array([[a.x_m, a.y_m] for a in sc.aps], dtype=np.float64)
        rm = sc.robot_model
        self.lv_max_mps, self.av_max_radps = rm.lv_max_mps, rm.av_max_radps
        if policy is not None:  # the policy normalises and decodes with what it was trained with
            self.lv_max_mps, self.av_max_radps = policy.lv_max_mps, policy.av_max_radps
        self.radius_m = rm.radius_m
        self.dt_s = sc.dt_s
        self.map_diagonal_m = math.hypot(sc.map.x_max_m - sc.map.x_min_m, sc.map.y_max_m - sc.map.y_min_m)
        self.static_map = StaticMap(walls_array(sc.map.all_walls()))
        # the size prior is the scenario's shelf catalogue (known in advance, like the walls), not
        # the live layout: warehouse racks are 1.2 x 4.0 m, the paper's shelves 0.56 x 0.77 m
        self.detect_params = params_for(sc)
        self.robots: dict[str, _Robot] = {}
        initial_assoc: dict[str, str] = {}
        boot_aps = boot_ap_ids(sc)
        for spec in sc.robots:
            # at start the robot's radio is on the strongest AP at its start (twin.link.boot_ap_id);
            # the gate then follows the AP that reports `associated`
            ap = boot_aps[spec.id]
            self.robots[spec.id] = _Robot(spec.id, spec.target, ap_id=ap)
            initial_assoc[spec.id] = ap
        self.gate = Gate(self.run, list(self.robots), list(self.ap_ids), initial_assoc=initial_assoc)
        self.instance = twin_mod.TwinInstance()
        floor = (sc.map.x_min_m, sc.map.x_max_m, sc.map.y_min_m, sc.map.y_max_m)
        # the localization map: the walls now, the twin's static obstacles as they settle
        self.loc_walls = LocalMap(
            walls_array(sc.map.all_walls()), floor=floor, params=settings.localize_params
        ) if settings.localize else None  # fmt: skip
        self.loc_map = self.loc_walls
        self._loc_map_tick = -(10**9)
        self._loc_boxes: tuple = ()
        # floor: Module 2 ignores tracks centred off the map (a wall registered off itself by the
        # odometry's heading drift, never a layout change: twin.similarity.Trigger, issue #7)
        m = sc.map
        self.trigger = Trigger(
            settings.trigger_tolerance,
            cooldown_ticks=settings.trigger_cooldown_ticks,
            floor=(m.x_min_m, m.x_max_m, m.y_min_m, m.y_max_m),
            follow_in_cooldown=settings.trigger_follow_in_cooldown,
        )
        self.times = StageTimes()
        self.errors: dict[str, int] = {}
        self.triggers = 0
        self.safety_stops = 0
        self.swaps = 0
        self.retrains_failed = 0
        self.policy_version = 0
        self._announced: set[int] = set()  # id() of retrain jobs whose start was published
        self._job_start_tick: dict[int, int] = {}
        self.last_tick = -1
        self._first_tick: int | None = None  # the first tick this edge served (warm-up counts from it)
        # ticks whose passing frames wait for Modules 1-2, oldest first (see `twin_step`)
        self._twin_buckets: deque[_TwinBucket] = deque()
        self.twin_frames_skipped = 0
        self._pending_safety: list[tuple[int, str]] = []  # (stop tick, robot): retrains to submit
        self._swap_at: dict[int, int] = {}  # retrain_hold_ticks: job id -> first tick on new weights
        self._held_results: list[RetrainResult] = []
        self._holding = False  # `hold_while_retraining`: a job was asked for, none has finished since
        self._released_tick: int | None = None  # the tick the last hold ended
        self.held_ticks = 0  # ticks on which the robots were held for a retraining
        self._last_held_tick = -1
        self._open_tick = -1
        self._served: set[str] = set()
        self._commanded: list[str] = []
        self._uplinks_in: set[str] = set()  # robots whose uplink of the open tick was in when served
        self._aps_heard: dict[int, set[str]] = {}  # tick -> APs whose link batch of it arrived

    # -- messages out -------------------------------------------------------------------------------
    def event(
        self, tick: int, kind: str, robot_id: str = "", text: str = "", **kw: Any
    ) -> tuple[str, EdgeEvent]:
        values = {k: float(v) for k, v in kw.pop("values", {}).items()}
        msg = EdgeEvent(
            h=self.stamper.header(tick, "event"),
            kind=kind,
            robot_id=robot_id,
            text=text[:4096],
            values=values,
            **kw,
        )
        return keys.edge_event(self.run), msg

    def error(self, tick: int, text: str, robot_id: str = "", cause: str = "error") -> tuple[str, EdgeEvent]:
        self.errors[cause] = self.errors.get(cause, 0) + 1
        log.warning("%s", text)
        return self.event(tick, "error", robot_id, text)

    def warm_up(self) -> None:
        """Pay the first-use costs before "ready", not in tick 0 (issue 7: tick 0 was the worst
        real-time tick, ~250 ms, and so the whole run's p99): oneDNN builds its matmul primitives
        per batch shape on the first actor pass of that shape (every batch size 1..K occurs with
        `--batch-inference`), and Module 1's numpy paths load on the first frame. Pure: the results
        are thrown away, no state of the edge changes."""
        if self.policy is not None:
            sizes = range(1, len(self.robots) + 1) if self.settings.batch_inference else (1,)
            for n in sizes:
                self.policy.raw(np.zeros((n, self.policy.obs_dim), dtype=np.float32))
        start = next(iter(self.scenario.robots), None)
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
            if self.loc_walls is not None:  # its numpy paths too (a throw-away localizer)
                Localizer((x_m, y_m, 0.0), self.settings.localize_params).update(
                    (x_m, y_m, 0.0), laser, self.loc_walls
                )

    def ack(self, tick: int, without_robots=(), without_aps=()) -> tuple[str, Ack]:
        msg = Ack(
            h=self.stamper.header(tick, "ack"),
            role="edge",
            ident="edge",
            without_robots=list(without_robots),
            without_aps=list(without_aps),
        )
        return keys.ack(self.run, "edge", "edge"), msg

    def _frame_event(self, ev: FrameEvent) -> tuple[str, EdgeEvent]:
        kind = "frame_dropped" if ev.kind == "dropped" else "frame_delayed"
        text = ev.reason if ev.direction == "uplink" else f"downlink:{ev.reason}"
        values: dict[str, float] = {"tick": ev.tick}
        if ev.until_tick is not None:
            values["until_tick"] = ev.until_tick
        return self.event(max(ev.tick, 0), kind, ev.robot_id, text, values=values)

    # -- messages in ----------------------------------------------------------------------------------
    def on_uplink(self, up: Uplink) -> list[tuple[str, _Msg]]:
        if up.robot_id not in self.robots:
            return [
                self.error(
                    up.h.tick,
                    f"uplink from unknown robot {up.robot_id!r} (not in the scenario)",
                    cause="unknown_robot",
                )
            ]
        r = self.robots[up.robot_id]
        if r.dead:
            # in flight when its process died; a restarted robot declares a new token first
            self.errors["uplink_after_death"] = self.errors.get("uplink_after_death", 0) + 1
            return []
        r.missed = 0
        ev = self.gate.offer_uplink(up)
        return [self._frame_event(ev)] if ev is not None else []

    def on_link(self, ls: LinkState) -> list[tuple[str, _Msg]]:
        reason = self.gate.offer_link(ls)
        if reason is None:
            self._aps_heard.setdefault(ls.h.tick, set()).add(ls.ap_id)
        if reason in (gate_mod.DROP_UNKNOWN_ROBOT, "unknown_ap"):
            return [
                self.error(
                    ls.h.tick, f"link state {ls.ap_id}->{ls.robot_id}: {reason}", cause=f"link_{reason}"
                )
            ]
        return []

    def on_links(self, batch: LinkBatch) -> list[tuple[str, _Msg]]:
        """One AP's link states of a tick (issue 7: one message per AP and tick), entry by entry."""
        out: list[tuple[str, _Msg]] = []
        for ls in batch.states():
            out.extend(self.on_link(ls))
        return out

    def mark_alive(self, robot_id: str, alive: bool, tick: int) -> list[tuple[str, _Msg]]:
        r = self.robots.get(robot_id)
        if r is None:
            return []
        if alive:
            r.alive_seen, r.dead, r.missed = True, False, 0
            return []
        if r.dead:
            return []
        r.dead = True
        self.gate.forget(robot_id)
        return [
            self.error(
                tick,
                f"robot {robot_id} is dead (its liveliness token vanished); serving the others",
                robot_id,
                cause="robot_dead",
            )
        ]

    # -- lockstep ------------------------------------------------------------------------------------
    def waited_robots(self) -> list[str]:
        return [
            rid for rid, r in self.robots.items() if not r.dead and r.missed < MISSED_DEADLINES_BEFORE_ABSENT
        ]

    def _served_for(self, tick: int) -> set[str]:
        return self._served if self._open_tick == tick else set()

    def complete(self, tick: int, live_aps: tuple[str, ...] | list[str]) -> bool:
        """Every waited-for robot is served for `tick` or has its uplink and link states in."""
        served = self._served_for(tick)
        return all(
            rid in served or (self.gate.has_uplink(rid, tick) and self.gate.has_links(rid, tick, live_aps))
            for rid in self.waited_robots()
        )

    def missing(self, tick: int, live_aps: tuple[str, ...] | list[str]) -> list[str]:
        out = []
        served = self._served_for(tick)
        for rid in self.waited_robots():
            if rid in served:
                continue
            if not self.gate.has_uplink(rid, tick):
                out.append(f"uplink {rid}")
            for ap in live_aps:
                if not self.gate.has_links(rid, tick, [ap]):
                    out.append(f"link {ap}->{rid}")
        return out

    # -- one tick -------------------------------------------------------------------------------------
    def process_tick(self, tick: int, *, timed_out: bool = False) -> TickOutput:
        """One whole tick: `serve_tick` (commands and ack) then `update_twin` (Modules 1 and 2)."""
        out = self.serve_tick(tick, timed_out=timed_out)
        out.publish.extend(self.update_twin(tick))
        return out

    def unserved(self, tick: int) -> list[str]:
        """Live robots not served yet for `tick`."""
        served = self._served_for(tick)
        return [rid for rid, r in self.robots.items() if not r.dead and rid not in served]

    def awaits_links(self, tick: int, live_aps: tuple[str, ...] | list[str]) -> bool:
        """Some unserved robot has its uplink of `tick` in but not every live AP's link state."""
        return any(
            self.gate.has_uplink(rid, tick) and not self.gate.has_links(rid, tick, live_aps)
            for rid in self.unserved(tick)
        )

    def ready_robots(self, tick: int, live_aps: tuple[str, ...] | list[str]) -> list[str]:
        """Unserved robots whose uplink of `tick` and every live AP's link state have arrived."""
        return [
            rid
            for rid in self.unserved(tick)
            if self.gate.has_uplink(rid, tick) and self.gate.has_links(rid, tick, live_aps)
        ]

    def serve_robots(self, tick: int, robot_ids: list[str]) -> list[tuple[str, _Msg]]:
        """Gate these robots for `tick` and decide for their passing frames (Module 3) now, each
        robot at most once per tick: the service serves a robot as soon as its frame and link states
        are in, so its latency does not wait for the slowest robot. Module 3 reads the raw frame,
        never the twin, so the twin update (`update_twin`) runs after the tick's commands and ack:
        it changes no command of the tick and would only add latency first (docs/edge.md)."""
        if self._open_tick != tick:
            self._open_tick, self._served, self._commanded = tick, set(), []
            self._uplinks_in = set()
            if self._first_tick is None:
                self._first_tick = tick
        todo = [
            rid
            for rid in robot_ids
            if rid in self.robots and rid not in self._served and not self.robots[rid].dead
        ]
        self._served.update(todo)
        self._uplinks_in.update(rid for rid in todo if self.gate.has_uplink(rid, tick))
        pub: list[tuple[str, _Msg]] = []
        t0 = time.perf_counter()
        results: list[GateResult] = []
        for rid in todo:
            res = self.gate.step(rid, tick)
            results.append(res)
            pub.extend(self._frame_event(ev) for ev in res.events)
        t1 = time.perf_counter()
        self.times.gate_s += t1 - t0
        passing: list[tuple[GateResult, np.ndarray, np.ndarray]] = []
        for res in results:
            up = res.frame
            if up is None:
                continue
            laser = np.frombuffer(up.laser, dtype="<f4").astype(np.float64)
            camera = np.frombuffer(up.camera, dtype="<f4").astype(np.float64)
            if laser.shape != (LASER_RAYS,):
                pub.append(
                    self.error(
                        tick,
                        f"uplink {up.robot_id} tick {up.h.tick}: laser has {laser.size} rays, the edge needs {LASER_RAYS}",
                        up.robot_id,
                        "bad_laser",
                    )
                )
                continue
            self.robots[up.robot_id].pose = Pose2D(up.odom_x_m, up.odom_y_m, up.odom_yaw_rad)
            self.robots[up.robot_id].pose_tick = tick
            passing.append((res, laser, camera))
        self.times.frames += len(passing)
        if passing:
            if not self._twin_buckets or self._twin_buckets[-1].tick != tick:
                self._twin_buckets.append(_TwinBucket(tick))
            self._twin_buckets[-1].entries.extend(passing)
        # Module 3 (its time includes decoding the arrays it reads): actor, strategy, safety stop
        if passing:
            pub.extend(self._decide_and_command(tick, passing, self._commanded))
        self.times.m3_s += time.perf_counter() - t1
        return pub

    def serve_tick(
        self, tick: int, *, timed_out: bool = False, live_aps: tuple[str, ...] | list[str] | None = None
    ) -> TickOutput:
        """Close `tick`: serve every robot not served yet (all of them unless `serve_robots` ran),
        count deadlines missed, and end with the ack. The ack names the live robots whose uplink,
        and the live APs (default: all) whose link batch, of `tick` had not come: under
        `Clock(acks="edge")` the clock counts the tick as lost for them (scenarios/clock.py)."""
        out = TickOutput(tick)
        if timed_out:
            served = self._served_for(tick)
            for rid in self.waited_robots():
                if rid not in served and not self.gate.has_uplink(rid, tick):
                    self.robots[rid].missed += 1
        out.publish.extend(self.serve_robots(tick, self.unserved(tick)))
        out.served = list(self._commanded)
        if self._twin_buckets and self._twin_buckets[-1].tick == tick:
            # Module 1 removes the other robots where they were at this tick's close
            self._twin_buckets[-1].poses = {
                rid: r.pose for rid, r in self.robots.items() if r.pose is not None and not r.dead
            }
            self._twin_buckets[-1].pose_ticks = {
                rid: self.robots[rid].pose_tick for rid in self._twin_buckets[-1].poses
            }
        while len(self._twin_buckets) > MAX_TWIN_BACKLOG_TICKS:
            # overload only (never in lockstep unless the twin is 20 ticks behind): shed the oldest
            dropped = self._twin_buckets.popleft()
            self.twin_frames_skipped += len(dropped.entries) - dropped.next_i
            self.errors["twin_backlog"] = self.errors.get("twin_backlog", 0) + 1
        self.times.ticks += 1
        self.last_tick = tick
        without_robots = [rid for rid, r in self.robots.items() if not r.dead and rid not in self._uplinks_in]
        heard = self._aps_heard.get(tick, set())
        without_aps = [a for a in (self.ap_ids if live_aps is None else live_aps) if a not in heard]
        out.publish.append(self.ack(tick, without_robots, without_aps))
        for old in [t for t in self._aps_heard if t <= tick]:
            del self._aps_heard[old]
        return out

    def update_twin(self, tick: int | None = None) -> list[tuple[str, _Msg]]:
        """Modules 1 and 2 on every closed tick still waiting (see `twin_step`)."""
        pub: list[tuple[str, _Msg]] = []
        while True:
            out, more = self.twin_step()
            pub.extend(out)
            if not more:
                return pub

    def twin_pending(self) -> bool:
        return bool(self._twin_buckets) and self._twin_buckets[0].poses is not None

    def twin_step(self) -> tuple[list[tuple[str, _Msg]], bool]:
        """One slice of twin work: Module 1 on one frame, or, once all of a tick's frames are
        detected, the twin instance D_t and Module 2. Ticks are folded in strictly in order, each
        with the other robots' poses as they were when the tick closed, so the twin and the trigger
        are the same whatever the wall-clock interleaving with serving. Returns the events and
        whether more work is waiting. The service runs one slice per pass of its loop, so a frame
        that arrives is served within one detection's time, not after a whole tick's twin."""
        if not self.twin_pending():
            return [], False
        bucket = self._twin_buckets[0]
        pub: list[tuple[str, _Msg]] = []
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
            return pub, True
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
                    self.errors["twin_frame_lost"] = self.errors.get("twin_frame_lost", 0) + 1
                    self.times.m1_s += time.perf_counter() - t0
                    return pub, True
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
                    self.error(
                        bucket.tick,
                        f"Module 1 rejected uplink {up.robot_id} tick {up.h.tick}: {exc}",
                        up.robot_id,
                        "detect",
                    )
                )
            self.times.m1_s += time.perf_counter() - t0
            return pub, True
        self._twin_buckets.popleft()
        tick = bucket.tick
        t1 = time.perf_counter()
        self.instance = twin_mod.update(self.instance, bucket.detections, tick, views=bucket.views)
        t3 = time.perf_counter()
        self.times.m1_s += t3 - t1
        if self.loc_walls is not None and tick - self._loc_map_tick >= self.settings.localize_map_every_ticks:
            self._refresh_loc_map(tick)
        # Module 2: the trigger on the confirmed obstacles of D_t
        confirmed = self.instance.confirmed()
        fired = self.trigger.step(tick, confirmed)
        # One event per tick (issue 7: every put costs ~0.1 ms): the twin instance D_t with its
        # Module 2 similarity, or on the ticks between two twin instances (`twin_event_every`)
        # the similarity alone.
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
            twin = self._obstacles(confirmed)
            pub.append(
                self.event(tick, "twin_instance", similarity=similarity, values=values, obstacles=twin)
            )
        else:
            pub.append(self.event(tick, "similarity", similarity=similarity, values=values))
        # a retraining plans in the twin, so it starts from the poses the twin was built with
        poses = self._twin_poses(bucket)
        if fired is not None:
            pub.extend(self._on_trigger(tick, fired, poses))
        while self._pending_safety and self._pending_safety[0][0] <= tick:
            stop_tick, rid = self._pending_safety.pop(0)
            pub.extend(
                self._submit(tick, "safety_stop", self.settings.safety_budget_steps, self.robots[rid], poses)
            )
        self.times.m2_s += time.perf_counter() - t3
        return pub, self.twin_pending()

    # -- localization (before Module 1) -----------------------------------------------------------
    def _localize(self, bucket: _TwinBucket, up: Uplink, laser: np.ndarray) -> list[tuple[str, _Msg]]:
        """One frame through `twin.localize`: the robot's corrected pose for this tick, and events
        when it is lost, found again, or its laser has no usable return (rare, so few puts)."""
        assert self.loc_walls is not None and self.loc_map is not None
        r = self.robots[up.robot_id]
        tick = bucket.tick
        odom = (up.odom_x_m, up.odom_y_m, up.odom_yaw_rad)
        pub: list[tuple[str, _Msg]] = []
        if r.localizer is None:
            on_floor = self.loc_walls.on_floor(up.odom_x_m, up.odom_y_m)
            if not on_floor:
                x0, x1, y0, y1 = self.loc_walls.floor
                pub.append(
                    self.error(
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
        r.loc_counts[out.status] = r.loc_counts.get(out.status, 0) + 1
        values = {
            "tick": tick,
            "x_m": out.x_m,
            "y_m": out.y_m,
            "yaw_rad": out.yaw_rad,
            "inliers": out.inliers,
        }
        if out.status == "lost" and before != "lost":
            text = f"localization lost {r.rid}: the scan does not fit the map near its odometry; frames left out of the twin"
            pub.append(self.event(tick, "info", r.rid, text, values=values))
        elif out.status == "recovered":
            text = f"localization found {r.rid} again ({out.searched} poses searched); its frames count again"
            pub.append(self.event(tick, "info", r.rid, text, values=values))
        elif out.status == "no_returns" and before != "no_returns":
            self.errors["loc_no_returns"] = self.errors.get("loc_no_returns", 0) + 1
            text = (
                f"laser of {r.rid} has no usable return (all at the cap, zero or invalid): pose on odometry"
            )
            pub.append(self.event(tick, "info", r.rid, text, values=values))
        return pub

    def _mask_circles(self, bucket: _TwinBucket) -> dict[str, tuple[float, float, float]]:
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

    def _twin_poses(self, bucket: _TwinBucket) -> dict | None:
        """Each robot's pose in the twin's frame at the tick: corrected where localized."""
        if bucket.poses is None or self.loc_walls is None:
            return bucket.poses
        out = dict(bucket.poses)
        for rid in out:
            r = self.robots[rid]
            if r.located is not None and r.located.usable:
                out[rid] = Pose2D(r.located.x_m, r.located.y_m, r.located.yaw_rad)
        return out

    def _pose_values(self, bucket: _TwinBucket) -> dict[str, float]:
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
        self._loc_map_tick = tick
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

    def _obstacles(self, boxes) -> list[Obstacle]:
        """Tracks or boxes as wire obstacles: plain floats inside the codec's bounds (msgspec does
        not validate on construction, and numpy scalars do not encode)."""
        out = []
        for b in boxes:
            out.append(
                Obstacle(
                    id=str(b.id),
                    cx_m=float(np.clip(b.cx_m, -1e4, 1e4)),
                    cy_m=float(np.clip(b.cy_m, -1e4, 1e4)),
                    w_m=float(np.clip(b.w_m, 0.01, 1e4)),
                    h_m=float(np.clip(b.h_m, 0.01, 1e4)),
                    confidence=float(np.clip(getattr(b, "confidence", 1.0), 0.0, 1.0)),
                    last_seen_tick=max(int(getattr(b, "last_seen_tick", 0)), 0),
                )
            )
        return out

    def _snr_vector(self, res: GateResult) -> np.ndarray:
        # an AP with no report reads 0 dB: no usable signal (edge.reward.snr_unit clips it to 0)
        return np.array([res.snr_db.get(ap, 0.0) for ap in self.ap_ids], dtype=np.float64)

    def _decide_and_command(self, tick: int, passing, served: list[str]) -> list[tuple[str, _Msg]]:
        pub: list[tuple[str, _Msg]] = []
        states = []
        rows = []
        for res, laser, camera in passing:
            up = res.frame
            r = self.robots[up.robot_id]
            cam = camera if camera.size >= CAMERA_BINS else np.full(CAMERA_BINS, CAMERA_MAX_M)
            snr = self._snr_vector(res)
            states.append(
                build_state(
                    laser_m=laser,
                    camera_m=cam,
                    x_m=up.odom_x_m,
                    y_m=up.odom_y_m,
                    yaw_rad=up.odom_yaw_rad,
                    target_x_m=r.target.x_m,
                    target_y_m=r.target.y_m,
                    prev_lv_mps=r.prev_cmd.lv_mps,
                    prev_av_radps=r.prev_cmd.av_radps,
                    snr_db=snr,
                    lv_max_mps=self.lv_max_mps,
                    av_max_radps=self.av_max_radps,
                    map_diagonal_m=self.map_diagonal_m,
                )
            )
            rows.append((res, laser, snr, r))
        if self.policy is not None:
            if self.settings.batch_inference and len(states) > 1:
                raw = np.atleast_2d(self.policy.raw(np.stack(states)))
            else:
                # one (1, N) pass per robot: bit-identical to a single robot's `Policy.raw(obs)`,
                # whatever other robots' frames pass this tick (a batched matmul differs by ~1e-9)
                raw = np.concatenate([self.policy.raw(x[None, :]) for x in states])
            self.times.inferences += len(states)
        for i, (res, laser, snr, r) in enumerate(rows):
            up = res.frame
            dist_ap = ap_distances_m(up.odom_x_m, up.odom_y_m, self.ap_xy_m)
            if self.policy is not None:
                action = raw[i]
            else:
                lv, av = goto_target(
                    up.odom_x_m, up.odom_y_m, up.odom_yaw_rad, r.target, self.lv_max_mps, self.av_max_radps
                )
                action = encode_action(lv, av, 0, self.n_aps, self.lv_max_mps, self.av_max_radps)
            # the one decision path shared with the training env (edge.policy.command_from_action):
            # decode (Sec. 4.3.2), AP by the strategy, then the 25 cm safety stop (Sec. 4.3.5)
            d = command_from_action(
                action,
                strategy=self.settings.strategy,
                snr_db=snr,
                ap_dist_m=dist_ap,
                laser_m=laser,
                lv_max_mps=self.lv_max_mps,
                av_max_radps=self.av_max_radps,
                dt_s=self.dt_s,
            )
            ap = self.ap_ids[d.ap_index]
            cmd, stopped = DriveCommand(d.lv_mps, d.av_radps), d.safety_stop
            if self.holding_for_retrain and not stopped:
                cmd = DriveCommand(0.0, 0.0)  # hold_while_retraining: wait for the new policy
                if tick != self._last_held_tick:
                    self._last_held_tick = tick
                    self.held_ticks += 1
            lv, av = d.proposed_lv_mps, d.proposed_av_radps
            if not res.downlink_usable:
                continue  # the gate passed the frame (released) but the downlink is not usable
            r.prev_cmd = cmd
            r.ap_id = ap
            # f (Eq. 6) of the step this frame ended, as the edge sees it: the recording plots it
            reward, r.scored = step_reward(
                r.scored, up, laser, ap_id=res.ap_id, snr_db=res.snr_db, target=r.target, scenario=self.scenario
            )
            pub.append(
                (
                    keys.cmd(self.run, r.rid),
                    Command(
                        reward=reward,
                        h=self.stamper.header(tick, f"cmd/{r.rid}"),
                        robot_id=r.rid,
                        lv_mps=cmd.lv_mps,
                        av_radps=cmd.av_radps,
                        ap_id=ap,
                        for_tick=tick + 1,
                        stop=stopped,
                    ),
                )
            )
            if ap != r.assoc_sent:
                # the chosen AP travels in every command; its own record only when it changes
                r.assoc_sent = ap
                pub.append(
                    (
                        keys.assoc(self.run, r.rid),
                        Association(h=self.stamper.header(tick, f"assoc/{r.rid}"), robot_id=r.rid, ap_id=ap),
                    )
                )
            served.append(r.rid)
            if stopped:
                pub.extend(self._on_safety_stop(tick, r, lv, av))
        return pub

    # -- trigger, safety stop, retraining -------------------------------------------------------------
    def _on_trigger(self, tick: int, fired, poses: dict | None = None) -> list[tuple[str, _Msg]]:
        s = self.settings
        text = (
            f"S={fired.similarity:.3f} < {s.trigger_tolerance} against {fired.against}; "
            f"appeared {list(fired.appeared)} vanished {list(fired.vanished)} moved {list(fired.moved)}"
        )
        values = {"tick": tick, "s_previous": fired.s_previous, "s_reference": fired.s_reference}
        if self._first_tick is None or tick < self._first_tick + s.trigger_warmup_ticks:
            # the twin being built is no change to settle: a move right after it must fire
            self.trigger.end_cooldown()
            return [
                self.event(
                    tick,
                    "info",
                    text=f"twin warm-up (first {s.trigger_warmup_ticks} ticks served): reference rebased, no retrain; {text}",
                    values=values,
                )
            ]
        self.triggers += 1
        pub = [
            self.event(
                tick, "trigger", text=text, similarity=float(np.clip(fired.similarity, 0, 1)), values=values
            )
        ]
        pub.extend(self._submit(tick, "trigger", s.trigger_budget_steps, None, poses))
        return pub

    def _on_safety_stop(self, tick: int, r: _Robot, lv: float, av: float) -> list[tuple[str, _Msg]]:
        self.safety_stops += 1
        pub = [
            self.event(
                tick,
                "safety_stop",
                r.rid,
                f"proposed lv={lv:.3f} m/s av={av:.3f} rad/s would come within 0.25 m of an obstacle (Sec. 4.2)",
                values={"tick": tick, "proposed_lv_mps": lv, "proposed_av_radps": av},
            )
        ]
        if tick - r.last_safety_retrain_tick >= self.settings.safety_retrain_cooldown_ticks:
            r.last_safety_retrain_tick = tick
            # submitted once the twin has folded in this tick (`twin_step`), so the job trains on
            # D_tick whatever the wall-clock interleaving of serving and twin work
            self._pending_safety.append((tick, r.rid))
        return pub

    def _submit(
        self, tick: int, cause: str, budget_steps: int, robot: _Robot | None, poses: dict | None = None
    ) -> list[tuple[str, _Msg]]:
        """Ask the retrainer for `budget_steps` env steps of RL on D_tick, around `robot` (default: the first
        live robot) at its pose in `poses` (the snapshot of the tick's close)."""
        if self.retrainer is None:
            why = (
                "retraining is off (--no-retrain)"
                if self.policy is not None
                else "no policy to retrain (--policy none)"
            )
            return [
                self.event(tick, "info", robot.rid if robot else "", f"{cause}: {why}", values={"tick": tick})
            ]
        poses = poses if poses is not None else {rid: r.pose for rid, r in self.robots.items() if r.pose}
        if robot is None:
            # the robot to train around: the first live one with a pose
            robot = next((r for r in self.robots.values() if not r.dead and r.rid in poses), None)
        job = RetrainJob(
            cause=cause,
            tick=tick,
            layout=self.instance.as_boxes(),
            budget_steps=budget_steps,
            robot_id=robot.rid if robot else "",
            start=poses.get(robot.rid) if robot else None,
            target=robot.target if robot else None,
            max_steps=self.settings.retrain_max_steps,
        )
        status = self.retrainer.submit(job)
        cooled = (
            self._released_tick is None or tick - self._released_tick >= self.settings.hold_cooldown_ticks
        )
        if status in ("started", "queued", "replaced") and cooled:
            self._holding = True
        if status == "started":
            return [self._retrain_started(tick, job)]
        return [
            self.event(
                tick,
                "info",
                job.robot_id,
                f"retrain for {cause} at tick {tick} {status} behind the running one",
                values={"tick": tick},
            )
        ]

    def _retrain_started(self, tick: int, job: RetrainJob) -> tuple[str, EdgeEvent]:
        self._announced.add(id(job))
        self._job_start_tick[id(job)] = tick
        if self.settings.retrain_hold_ticks is not None:
            self._swap_at[id(job)] = tick + 1 + self.settings.retrain_hold_ticks
        return self.event(
            tick,
            "retrain_start",
            job.robot_id,
            f"{job.cause}: RL fine-tuning for up to {job.budget_steps} env steps on {len(job.layout)} "
            "detected obstacle(s)",
            values={
                "tick": tick,
                "cause_tick": job.tick,
                "budget_steps": job.budget_steps,
                "obstacles": len(job.layout),
            },
            obstacles=self._obstacles(job.layout),
        )

    def poll_retrain(self, tick: int) -> list[tuple[str, _Msg]]:
        """Between ticks: announce started jobs, swap finished weights in (atomic w.r.t. inference)."""
        if self.retrainer is None:
            return []
        pub: list[tuple[str, _Msg]] = []
        hold = self.settings.retrain_hold_ticks
        for res in self.retrainer.poll():
            if hold is None:
                pub.extend(self._finish(tick, res))
            else:
                self._held_results.append(res)
        if hold is not None:
            # modelled retraining time: weights swap in right before tick start + hold is served
            next_tick = self.last_tick + 1
            keep = []
            for res in self._held_results:
                if self._swap_at.get(id(res.job), next_tick) <= next_tick:
                    pub.extend(self._finish(tick, res))
                else:
                    keep.append(res)
            self._held_results = keep
        running = self.retrainer.running
        if running is not None and id(running) not in self._announced:
            pub.append(self._retrain_started(tick, running))
        return pub

    def holding(self, tick: int) -> bool:
        """With `retrain_hold_ticks`: tick `tick` may not be served before every job due to swap
        by it has finished (lockstep: the retraining takes exactly that many ticks of sim time)."""
        if self.settings.retrain_hold_ticks is None or self.retrainer is None:
            return False
        # the twin of earlier ticks first: a trigger it raises must start its job on time
        if any(b.tick < tick for b in self._twin_buckets):
            return True
        return any(at <= tick for at in self._swap_at.values())

    @property
    def holding_for_retrain(self) -> bool:
        """`hold_while_retraining` and no job has finished since one was asked for: robots get
        (0, 0). The first job to finish (swapped in, or failed) releases them, even if a newer one
        waits: a held robot's twin keeps changing a little (odometry heading drift at rest moves
        the boxes it registers), so waiting for every re-trigger could hold it for good."""
        return self.settings.hold_while_retraining and self._holding

    def _finish(self, tick: int, res: RetrainResult) -> list[tuple[str, _Msg]]:
        job = res.job
        if self._holding:
            self._holding, self._released_tick = False, tick
        self._swap_at.pop(id(job), None)
        start_tick = self._job_start_tick.pop(id(job), tick)
        self._announced.discard(id(job))
        values = {
            "tick": tick,
            "cause_tick": job.tick,
            "start_tick": start_tick,
            "end_tick": tick,
            "wall_s": res.wall_s,
            "trials": res.trials_done,
            "env_steps": res.env_steps,
            "updates": res.updates,
            "held_ticks": self.held_ticks,
        }
        if not res.ok or res.actor_state is None:
            self.retrains_failed += 1
            return [
                self.error(
                    tick,
                    f"retrain for {job.cause} at tick {job.tick} failed: {res.error}",
                    job.robot_id,
                    "retrain",
                )
            ]
        pub = [
            self.event(
                tick,
                "retrain_end",
                job.robot_id,
                f"{job.cause}: {res.env_steps} env steps ({res.trials_done} twin trials), {res.updates} updates "
                f"in {res.wall_s:.2f} s",
                values=values,
            )
        ]
        assert self.policy is not None
        self.policy.actor.load_state_dict(res.actor_state)
        self.policy.actor.eval()
        self.policy_version += 1
        self.swaps += 1
        # the policy now in use was trained on this layout: Module 2 compares against it from now on
        self.trigger.rebase(tuple(self.instance.confirmed()))
        pub.append(
            self.event(
                tick,
                "swap",
                job.robot_id,
                f"policy v{self.policy_version} in use from tick {tick + 1} (retrained after {job.cause} at tick {job.tick}; "
                f"{res.winner} actor kept: new {res.guard.get('new_arrived', 0):.0f} vs serving "
                f"{res.guard.get('current_arrived', 0):.0f} arrivals of {res.guard.get('new_rollouts', 0):.0f} twin rollouts)",
                values={**values, **res.guard, "swap_tick": tick, "version": self.policy_version},
            )
        )
        return pub

    def summary(self) -> dict[str, Any]:
        return {
            "ticks": self.times.ticks,
            "frames": self.times.frames,
            "triggers": self.triggers,
            "safety_stops": self.safety_stops,
            "swaps": self.swaps,
            "retrains_failed": self.retrains_failed,
            "held_ticks": self.held_ticks,
            "twin_frames_shed": self.twin_frames_skipped,
            "errors": dict(self.errors),
            "gate": {rid: self.gate.counts(rid) for rid in self.robots},
            "dead": [rid for rid, r in self.robots.items() if r.dead],
            "localization": {rid: dict(r.loc_counts) for rid, r in self.robots.items() if r.loc_counts},
        }


# ---------------------------------------------------------------------------------------------
# Loading


def load_policy(path: Path | None) -> Policy | None:
    if path is None:
        return None
    from edge.ddpg import CheckpointError

    try:
        return Policy.load(path)
    except CheckpointError as exc:
        raise EdgeConfigError(f"cannot load policy: {exc}") from None


def default_policy_path(scenario: Scenario, repo: Path | None = None) -> Path | None:
    """The shipped policy: scenarios/policies/<scenario>.pt or <scenario>_best.pt, else S2's."""
    base = (repo or Path(__file__).resolve().parent.parent) / "scenarios" / "policies"
    for name in dict.fromkeys((scenario.name.lower(), "s2")):
        for p in (base / f"{name}.pt", base / f"{name}_best.pt"):
            if p.is_file():
                return p
    return None


# ---------------------------------------------------------------------------------------------
# The zenoh shell


class EdgeService:
    """Subscribes, waits for each tick's frames, runs `EdgeCore`, publishes, acks (see module doc)."""

    def __init__(
        self, session: Any, core: EdgeCore, stop: threading.Event, *, out: Callable[[str], None] = print
    ):
        self.session = session
        self.core = core
        self.stop = stop
        self.out = out
        self.run = core.run
        self.clock_fresh = Freshness(core.run)
        self._pubs: dict[str, Any] = {}
        self.live_aps: set[str] = set(core.ap_ids)  # assumed up until a token says otherwise
        self._ap_dead: set[str] = set()
        self.malformed = 0
        # header rules and reject counts (docs/architecture.md "Header rules"), reported at exit
        from proto.runtime import Rejects

        self.rejects = Rejects(log)
        self.stopped_by_clock = False
        self._dt_warned = False
        self._clock_sub: Any = None

    def _pub(self, key: str) -> Any:
        p = self._pubs.get(key)
        if p is None:
            from proto.runtime import reliable_publisher

            p = self._pubs[key] = reliable_publisher(self.session, key)
        return p

    def publish(self, items: list[tuple[str, _Msg]]) -> None:
        """Encode and put every message. A message that cannot be encoded is a bug in the edge, not
        a reason to stop serving: it is logged, counted and reported as an error event."""
        from proto.codec import encode

        for key, msg in items:
            try:
                data = encode(msg)
            except (TypeError, ValueError, OverflowError) as exc:
                self.core.errors["encode"] = self.core.errors.get("encode", 0) + 1
                log.error("cannot encode %s for %s: %s", type(msg).__name__, key, exc)
                if not isinstance(msg, EdgeEvent) or msg.kind != "error":
                    tick = max(msg.h.tick, 0)
                    self.publish(
                        [
                            self.core.event(
                                tick,
                                "error",
                                text=f"edge bug: cannot encode {type(msg).__name__} for {key}: {exc}",
                            )
                        ]
                    )
                continue
            self._pub(key).put(data)

    def _decode(self, sample: Any, cls: type, tick_hint: int) -> Any:
        key = str(sample.key_expr)
        try:
            parsed = keys.parse(key)
            return decode(cls, sample.payload.to_bytes(), robot_id=parsed.robot_id, ap_id=parsed.ap_id)
        except (ProtoError, keys.KeyExprError) as exc:
            self.malformed += 1
            from proto.runtime import kind_of

            if self.rejects.add(kind_of(key), "malformed") > self.rejects.LOGGED:
                return None  # counted; a broken or fuzzing sender must not flood the event key
            self.publish(
                [self.core.error(max(tick_hint, 0), f"malformed frame on {key}: {exc}", cause="malformed")]
            )
            return None

    def serve(self) -> int:
        from proto import runtime

        core, run = self.core, self.run
        n_robots = max(len(core.robots), 1)
        inbox = runtime.Inbox()
        subs = {
            "clock": inbox.subscribe(self.session, keys.clock(run), 4096),
            # sensor frames and link states keep the newest (a ring): the oldest are dropped
            "uplink": inbox.subscribe(self.session, keys.all_uplink(run), 64 * n_robots),
            # link batches (one per AP a tick) wake the loop only while a frame waits for them
            # (below); otherwise the next clock or uplink drains them
            "link": inbox.subscribe(self.session, keys.all_links(run), 64 * max(core.n_aps, 1), wake=False),
        }
        alive_robots = inbox.liveliness(self.session, f"{keys.run_prefix(run)}/alive/robot/*")
        alive_aps = inbox.liveliness(self.session, f"{keys.run_prefix(run)}/alive/ap/*")
        token = runtime.declare_alive(self.session, run, "edge", "edge")
        self._clock_sub = subs["clock"]
        clocks: list[Clock] = []
        current: Clock | None = None
        deadline = 0.0
        switch_s = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_s, SWITCH_INTERVAL_S))
        try:
            core.warm_up()
            self.out("edge ready")
            while not self.stop.is_set():
                got = False
                tick_hint = current.h.tick if current else core.last_tick
                for sample in runtime.drain(alive_robots):
                    got = True
                    self._on_alive(sample, "robot", tick_hint)
                for sample in runtime.drain(alive_aps):
                    got = True
                    self._on_alive(sample, "ap", tick_hint)
                got |= self._drain_clocks(clocks, tick_hint)
                for sample in runtime.drain(subs["link"]):
                    got = True
                    batch = self._decode(sample, LinkBatch, tick_hint)
                    if batch is not None and self._in_window(batch.h.tick, "links", tick_hint):
                        self.publish(core.on_links(batch))
                for sample in runtime.drain(subs["uplink"]):
                    got = True
                    up = self._decode(sample, Uplink, tick_hint)
                    if up is not None and self._in_window(up.h.tick, "uplink", tick_hint):
                        self.publish(core.on_uplink(up))
                # between ticks: swap in retrained weights, announce retrains
                held = current is not None and core.holding(current.h.tick)
                if current is None or held:
                    self.publish(core.poll_retrain(max(core.last_tick, 0)))
                if held:
                    # --retrain-hold-ticks: this tick waits for the earlier ticks' twin and for the
                    # retraining due by it
                    deadline = time.monotonic() + self.core.settings.tick_timeout_s
                    if core.twin_pending():
                        out, _ = core.twin_step()
                        self.publish(out)
                    else:
                        inbox.wait(0.001)  # the retrainer's thread does not wake the inbox
                    continue
                # the current tick closes when complete, on timeout, or when a newer tick arrives
                if current is None and clocks:
                    if len(clocks) > 1 and not any(c.stop for c in clocks[:-1]):
                        # behind (real time, or the clock timed out on us): serve the newest tick;
                        # the skipped ticks' frames are dropped as late, the clock counts them lost
                        skipped = clocks[:-1]
                        clocks = clocks[-1:]
                        core.errors["ticks_skipped"] = core.errors.get("ticks_skipped", 0) + len(skipped)
                        log.info("behind: skipping ticks %d..%d", skipped[0].h.tick, skipped[-1].h.tick)
                    current = clocks.pop(0)
                    if current.stop:
                        self.stopped_by_clock = True
                        log.info("clock stop at tick %d", current.h.tick)
                        break
                    if current.h.tick <= core.last_tick:
                        core.errors["clock_old_tick"] = core.errors.get("clock_old_tick", 0) + 1
                        current = None
                        continue
                    deadline = time.monotonic() + self.core.settings.tick_timeout_s
                if current is not None:
                    t = current.h.tick
                    aps = tuple(a for a in core.ap_ids if a in self.live_aps)
                    ready = core.ready_robots(t, aps)
                    if ready:  # serve each robot as soon as its frame and link states are in
                        self.publish(core.serve_robots(t, ready))
                        got = True
                    done = core.complete(t, aps)
                    newer = bool(clocks)
                    late = time.monotonic() >= deadline
                    if done or newer or late:
                        timed_out = not done
                        if timed_out:
                            log.info(
                                "tick %d closed without %s", t, ", ".join(core.missing(t, aps)) or "nothing"
                            )
                        # commands and ack first; the twin (Modules 1, 2) does not change them
                        self.publish(core.serve_tick(t, timed_out=timed_out, live_aps=aps).publish)
                        current = None
                        got = True
                # one slice of twin work (one frame's Module 1, or D_t + Module 2) per pass, so a
                # robot's frame that arrives meanwhile is served after at most one detection
                if core.twin_pending():
                    out, _ = core.twin_step()
                    self.publish(out)
                    got = True
                link_ch = subs["link"]
                link_ch.wake = current is not None and core.awaits_links(current.h.tick, aps)
                if link_ch.wake and len(link_ch):
                    got = True  # arrived before it could wake us: drain it now
                if not got:
                    # nothing to do: block until a frame arrives, or the open tick's deadline; a
                    # finished retraining (real time) is picked up by the next wake-up
                    wait_s = MAX_WAIT_S if current is None else deadline - time.monotonic()
                    inbox.wait(min(wait_s, MAX_WAIT_S))
        finally:
            if core.retrainer is not None:
                core.retrainer.close()
            summary = core.summary()
            try:
                self.publish(
                    [core.event(max(core.last_tick, 0), "info", text=f"edge stopped: {summary}"[:4096])]
                )
            except Exception:  # noqa: BLE001 - the session may already be closing
                pass
            sys.setswitchinterval(switch_s)
            token.undeclare()
            if dropped := inbox.dropped():
                log.warning("inbox overflow, oldest dropped: %s", dropped)
            inbox.close()
            for p in self._pubs.values():
                p.undeclare()
            self.out(f"edge stopped: {summary}")
            self.out(self.rejects.report_line("edge"))
        return 0

    def _in_window(self, tick: int, kind: str, current: int) -> bool:
        """A frame's tick within TICK_WINDOW of the clock's (proto.stamp.tick_window), else counted."""
        from proto.stamp import tick_window

        reason = tick_window(tick, current)
        if reason is not None:
            self.rejects.add(kind, reason, f"tick {tick}")
        return reason is None

    def _drain_clocks(self, clocks: list[Clock], tick_hint: int) -> bool:
        """Move waiting Clock messages into `clocks` (fresh ones only); True if any sample came."""
        from proto import runtime

        core = self.core
        got = False
        for sample in runtime.drain(self._clock_sub):
            got = True
            c = self._decode(sample, Clock, tick_hint)
            if c is None:
                continue
            from proto.stamp import clock_tick_window

            newest = clocks[-1].h.tick if clocks else core.last_tick
            # the window first: Freshness records what it accepts, so a refused frame must not
            # reach it (a forged restart's boot would lock the real clock out)
            reason = (None if c.stop else clock_tick_window(c.h.tick, newest)) or (
                self.clock_fresh.check(c.h, "clock")
            )
            if reason is not None:
                core.errors[f"clock_{reason}"] = core.errors.get(f"clock_{reason}", 0) + 1
                self.rejects.add("clock", reason, f"tick {c.h.tick} boot {c.h.boot}")
                continue
            if not self._dt_warned and abs(c.dt_s - core.dt_s) > 1e-9:
                self._dt_warned = True
                self.publish(
                    [
                        core.error(
                            c.h.tick,
                            f"clock dt_s {c.dt_s:g} differs from scenario {core.scenario.name}'s dt_s "
                            f"{core.dt_s:g}: the edge predicts motion (safety stop) with the scenario's",
                            cause="clock_dt",
                        )
                    ]
                )
            clocks.append(c)
        return got

    def _on_alive(self, sample: Any, role: str, tick: int) -> None:
        import zenoh

        try:
            ident = keys.parse(str(sample.key_expr)).ident or ""
        except keys.KeyExprError:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        if role == "robot":
            self.publish(self.core.mark_alive(ident, alive, max(tick, 0)))
        elif ident in self.core.ap_ids:
            if alive:
                self.live_aps.add(ident)
                self._ap_dead.discard(ident)
            elif ident not in self._ap_dead:
                self._ap_dead.add(ident)
                self.live_aps.discard(ident)
                self.publish(
                    [
                        self.core.error(
                            max(tick, 0),
                            f"AP {ident} is dead (its liveliness token vanished)",
                            cause="ap_dead",
                        )
                    ]
                )
