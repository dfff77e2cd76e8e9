"""The robot's tick logic without I/O: command selection, watchdog, physics, sensing, odometry.

`RobotCore` is what one `python -m robot_agent` process runs each tick (docs/architecture.md, "The
lockstep tick"); the zenoh shell in `robot_agent/service.py` only feeds it decoded messages and
publishes what it returns. Keeping it pure lets tests drive it tick by tick in-process.

Command rules (Sec. 4.3.5, and what a safe robot refuses):
- a command is accepted only if it is for this robot and this run and newer, by the edge's
  (boot, seq), than every command seen before (`proto.stamp.Freshness`): a replayed or reordered
  frame is dropped and counted;
- a command older than the watchdog window (for_tick more than cmd_timeout_s of sim time before
  the current tick) is stale, e.g. part of a burst delivered when an outage heals: dropped, counted;
- at tick t the newest accepted command with for_tick <= t is applied; commands for later ticks
  wait; with none new the robot keeps its last command (the link rule of Sec. 4.3.5);
- a command for more than MAX_LEAD_TICKS ahead is refused (`cmd_future_tick`);
- a command naming an AP the scenario does not have is refused (`cmd_unknown_ap`);
- `Command.stop` (safety stop, Sec. 4.2, or edge shutdown) applies a zero linear velocity and the
  command's own turn (0 for a full stop); a later command resumes;
- watchdog: when no command has been received for cmd_timeout_s of sim time the robot stops
  (`stopped_by_watchdog` in the truth) until a new command arrives;
- roaming (`twin.link.RoamRule`, [rf] roam_after_s, 0 = off): the radio measures, once per tick it
  reports, the SNR vector the APs draw for that tick (its own copy of the replay stream
  `stream(seed, "rf", rid)` on its own `RadioTwin`, kept on the world keeper's layout as the APs'
  is); after roam_after_s of consecutive outage on its AP it re-associates by itself to the
  strongest AP that is not in outage, from the next tick on (counted as `roams`). A command applied
  on that tick wins: the edge's AP choice is kept whenever it can be delivered.
  The draws equal the APs' as long as both saw every tick alike: a restarted robot process starts
  its stream afresh while the APs go on, and a world update applied between the robot's tick and
  the APs' handling of its truth shifts one tick; the robot then hears other samples of the same
  map, and the rule stays sound (it only picks which AP to try).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from proto.messages import Command, Header, RobotTruth, Uplink, float32_bin
from proto.stamp import Freshness
from twin.layout import from_wire
from twin.link import RoamRule, boot_ap_ids, boot_ap_index
from twin.odometry import Odometry, OdomReading
from twin.replay import RadioTwin
from twin.scenario import Box, Pose2D, Scenario
from twin.seeds import stream
from twin.world import World

MAX_CATCH_UP_TICKS = 100  # a jump of the clock by more than this is stepped as this many ticks
# A command for a tick further ahead than this is refused: the edge only ever sends for t + 1, and
# an unbounded backlog of future commands would grow without limit.
MAX_LEAD_TICKS = 50


@dataclass
class CoreCounters:
    """Why input was refused, per reason (published in the final summary line)."""

    counts: dict[str, int] = field(default_factory=dict)

    def add(self, reason: str, n: int = 1) -> None:
        self.counts[reason] = self.counts.get(reason, 0) + n

    def get(self, reason: str) -> int:
        return self.counts.get(reason, 0)


@dataclass(frozen=True)
class TickOutput:
    """What one tick produced: the truth and the uplink the shell publishes (headers added there)."""

    tick: int
    truth: dict
    uplink: dict


class RobotCore:
    """One robot: its World (self driven, other robots kinematic), odometry, command state."""

    def __init__(self, scenario: Scenario, robot_id: str, run: str, seed: int | None = None):
        self.scenario = scenario
        self.spec = scenario.robot(robot_id)
        self.rid = robot_id
        self.run = run
        self.seed = scenario.seed if seed is None else int(seed)
        self.model = scenario.robot_model
        self.dt_s = scenario.dt_s
        self.world = World(scenario)
        self.world.add_robot(robot_id, self.spec.start, self.spec.target)
        self.odometry = Odometry(self.model, self.spec.start)
        self.rng_sensors = stream(self.seed, "sensors", robot_id)
        self.rng_odom = stream(self.seed, "odom", robot_id)
        self.freshness = Freshness(run)
        self.counters = CoreCounters()
        self.pending: list[Command] = []
        self.lv_mps = 0.0  # the command in force
        self.av_radps = 0.0
        self.cmd_seq = 0
        self._ap_ids = frozenset(a.id for a in scenario.aps)
        self._ap_order = tuple(a.id for a in scenario.aps)
        # Roaming needs the radio map the APs replay (twin.replay.RadioTwin of the scenario seed's
        # "rf"/"map" stream, as ap_emulator.core builds it) and the robot's own "rf" stream.
        self.roam = RoamRule.for_scenario(scenario)
        self.radio: RadioTwin | None = None
        self.roam_to: str | None = None  # the AP the radio roams to on the next tick, if any
        self.roams = 0
        self.heard_snr_db: list[float] | None = None  # the SNR vector the radio heard on the last tick
        if self.roam.enabled and scenario.aps:
            self.radio = RadioTwin(scenario, stream(scenario.seed, "rf", "map"))
            self.rng_rf = stream(self.seed, "rf", robot_id)
            start = self.spec.start
            self.ap_id = self._ap_order[boot_ap_index(self.radio.mean_snr_db(start.x_m, start.y_m))]
        else:
            self.ap_id = boot_ap_ids(scenario)[robot_id]
        self.tick: int | None = None  # last tick processed
        self.last_cmd_tick: int | None = None  # tick at which the newest command was received
        self.stopped_by_watchdog = False
        self.stopped_by_command = False
        self.collided = False
        self.reached = False
        self.layout_revision = 0
        self.last_odom: OdomReading | None = None
        self.other_ticks: dict[str, int] = {}

    @property
    def watchdog_ticks(self) -> int:
        return max(1, math.ceil(self.model.cmd_timeout_s / self.dt_s - 1e-9))

    # -- inputs ----------------------------------------------------------------------------------
    def offer_command(self, cmd: Command) -> str | None:
        """Accept or refuse a decoded command; returns the refusal reason (also counted) or None."""
        reason = None
        if cmd.robot_id != self.rid:
            reason = "foreign_robot"
        elif self._ap_ids and cmd.ap_id not in self._ap_ids:
            reason = "unknown_ap"  # the radio cannot associate with an AP the floor does not have
        else:
            now = self.tick if self.tick is not None else 0
            if self.tick is not None and cmd.for_tick + self.watchdog_ticks < now:
                reason = "stale_tick"
            elif cmd.for_tick > now + MAX_LEAD_TICKS:
                reason = "future_tick"
            else:
                reason = self.freshness.check(cmd.h, "cmd")
        if reason is not None:
            self.counters.add(f"cmd_{reason}")
            return reason
        self.pending.append(cmd)
        self.last_cmd_tick = self.tick if self.tick is not None else 0
        return None

    def set_layout(self, revision: int, obstacles: list) -> bool:
        """Apply a WorldLayout revision incrementally; older or equal revisions are ignored."""
        if revision <= self.layout_revision:
            return False
        boxes = [from_wire(o) if not isinstance(o, Box) else o for o in obstacles]
        new = {b.id: b for b in boxes}
        old = {b.id: b for b in self.world.obstacles()}
        for bid in old.keys() - new.keys():
            self.world.remove_obstacle(bid)
        for bid, b in new.items():
            o = old.get(bid)
            if o is None:
                self.world.add_obstacle(b)
            elif (o.w_m, o.h_m, o.height_m) != (b.w_m, b.h_m, b.height_m):
                self.world.remove_obstacle(bid)
                self.world.add_obstacle(b)
            elif (o.cx_m, o.cy_m) != (b.cx_m, b.cy_m):
                self.world.move_obstacle(bid, b.cx_m, b.cy_m)
        if self.radio is not None and tuple(boxes) != self.radio.obstacles:
            self.radio.set_obstacles(boxes)  # the shadows the APs' replay uses (ap_emulator.core)
        self.layout_revision = revision
        return True

    def other_truth(self, t: RobotTruth) -> bool:
        """Another robot's truth: it becomes (or moves) a kinematic circle. Returns True if used."""
        if t.robot_id == self.rid:
            return False
        if t.h.run != self.run:
            self.counters.add("truth_foreign_run")
            return False
        last = self.other_ticks.get(t.robot_id)
        if last is not None and t.h.tick < last:
            self.counters.add("truth_out_of_order")
            return False
        self.other_ticks[t.robot_id] = t.h.tick
        pose = Pose2D(t.x_m, t.y_m, t.yaw_rad)
        if t.robot_id in self.world.robot_ids():
            self.world.set_robot_pose(t.robot_id, pose)
        else:
            self.world.add_robot(t.robot_id, pose, kinematic=True)
        return True

    def forget_robot(self, rid: str) -> None:
        """Another robot left the run (its liveliness token went away)."""
        if rid != self.rid and rid in self.world.robot_ids():
            self.world.remove_robot(rid)
        self.other_ticks.pop(rid, None)

    # -- the tick ----------------------------------------------------------------------------------
    def step_to(self, tick: int, dt_s: float | None = None) -> dict | None:
        """Physics for tick `tick`: apply the command, step, return truth fields (None if not newer).

        The first tick seen is the start: no physics step, the truth is the start pose (the edge
        needs the frame of that tick to send the first command). A jump of n ticks is stepped as n
        ticks so that sim time stays authoritative.
        """
        dt = self.dt_s if dt_s is None else float(dt_s)
        if self.tick is not None and tick <= self.tick:
            self.counters.add("clock_stale_tick")
            return None
        n = 0 if self.tick is None else tick - self.tick
        if n > 1:
            self.counters.add("clock_skipped_ticks", n - 1)
        first = self.tick is None
        if first:
            self.last_cmd_tick = tick if self.last_cmd_tick is None else self.last_cmd_tick
        for k in range(min(n, MAX_CATCH_UP_TICKS)):
            t = tick - min(n, MAX_CATCH_UP_TICKS) + 1 + k
            self._apply_commands(t)
            res = self.world.step({self.rid: (self.lv_mps, self.av_radps)}, dt)[self.rid]
            self.collided = res.collided
            self.reached = res.reached
            self.last_odom = self.odometry.update(res.pose, dt, self.rng_odom)
            self.tick = t
        if first:
            self._apply_commands(tick)
        self.tick = tick
        pose = self.world.robot_pose(self.rid)
        if self.radio is not None:
            self._measure_link(pose)
        lv, av = (0.0, 0.0) if self.collided else self.world.clip_command(self.lv_mps, self.av_radps)
        return {
            "robot_id": self.rid,
            "x_m": pose.x_m,
            "y_m": pose.y_m,
            "yaw_rad": pose.yaw_rad,
            "lv_mps": lv if n else 0.0,
            "av_radps": av if n else 0.0,
            "collided": self.collided,
            "reached": self.reached,
            "cmd_seq": self.cmd_seq,
            "stopped_by_watchdog": self.stopped_by_watchdog,
            "ap_id": self.ap_id,
        }

    def _apply_commands(self, t: int) -> None:
        due = [c for c in self.pending if c.for_tick <= t]
        if due:
            self.pending = [c for c in self.pending if c.for_tick > t]
            if len(due) > 1:
                self.counters.add("cmd_superseded", len(due) - 1)
            cmd = due[-1]  # accepted in (boot, seq) order, so the last is the newest
            self.cmd_seq = cmd.h.seq
            self.ap_id = cmd.ap_id
            self.stopped_by_command = bool(cmd.stop)
            self.stopped_by_watchdog = False
            # a stop (Sec. 4.2 safety stop) zeroes the linear velocity and keeps the turn the
            # edge sends, so a robot stopped at a wall can turn away (edge.policy.Decision)
            self.lv_mps, self.av_radps = (0.0, cmd.av_radps) if cmd.stop else (cmd.lv_mps, cmd.av_radps)
            self.roam_to = None  # the edge's AP choice wins
            return
        if self.roam_to is not None:
            self.ap_id, self.roam_to = self.roam_to, None  # the radio roams (twin.link.RoamRule)
            self.roams += 1
            self.counters.add("roams")
        if self.last_cmd_tick is not None and t - self.last_cmd_tick >= self.watchdog_ticks:
            if not self.stopped_by_watchdog:
                self.stopped_by_watchdog = True
                self.counters.add("watchdog_stops")
            self.lv_mps, self.av_radps = 0.0, 0.0

    def _measure_link(self, pose: Pose2D) -> None:
        """The radio hears this tick's beacons: the SNR vector every AP draws for the truth at `pose`
        (one draw of the robot's "rf" stream per reported tick, as each AP makes), then the roam rule."""
        assert self.radio is not None
        self.heard_snr_db = snr_db = self.radio.snr_db(pose.x_m, pose.y_m, self.rng_rf).tolist()
        to = self.roam.observe(self._ap_order.index(self.ap_id), snr_db)
        self.roam_to = None if to is None else self._ap_order[to]

    def sense(self) -> dict:
        """Laser, camera (float32 on the wire), odometry and IMU for the current tick: Uplink fields."""
        laser, camera = self.world.sense(self.rid, self.rng_sensors)
        odo = self.last_odom
        est = self.odometry.estimate
        return {
            "robot_id": self.rid,
            "odom_x_m": est.x_m,
            "odom_y_m": est.y_m,
            "odom_yaw_rad": est.yaw_rad,
            "lv_mps": odo.lv_mps if odo else 0.0,
            "av_radps": odo.av_radps if odo else 0.0,
            "imu_wz_radps": odo.imu_wz_radps if odo else 0.0,
            "imu_ax_mps2": odo.imu_ax_mps2 if odo else 0.0,
            "laser_n": int(laser.shape[0]),
            "laser": float32_bin(laser),
            "camera_n": int(camera.shape[0]),
            "camera": float32_bin(camera),
            "cmd_seq": self.cmd_seq,
        }


def truth_msg(h: Header, fields: dict) -> RobotTruth:
    return RobotTruth(h=h, **fields)


def uplink_msg(h: Header, fields: dict) -> Uplink:
    return Uplink(h=h, **fields)
