"""The whole lockstep system in one process, for tests and benchmarks of the edge's twin.

Each tick, as under `darwin up --lockstep` (docs/architecture.md, "The lockstep tick"): every robot
(`robot_agent.core.RobotCore`) applies its newest command and steps, publishes its truth; each
robot then takes the others' truths (so its sensing sees them where they are, the truth relay),
senses and sends its uplink; every AP (`ap_emulator.core.ApCore`) turns each truth into a link
state; the edge (`edge.service.EdgeCore`) gets them all and runs the whole tick (serve, then
Modules 1-2); its commands go to the robots for the next tick. No zenoh, no clock, no threads:
deterministic for a seed, and ~10 ms a tick for 4 robots on S2.

Layout edits (`edit`) go to every robot and AP as the world keeper's `WorldLayout` would; a kidnap
(`carry`) moves a robot's truth without its wheels turning. The truth is read here only to score
the edge, never given to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ap_emulator.core import ApCore
from edge.policy import Policy
from edge.service import EdgeCore, EdgeSettings
from proto.messages import Command, EdgeEvent, RobotTruth, Uplink, WorldLayout
from proto.stamp import Stamper
from robot_agent.core import RobotCore
from twin.layout import Layout, apply_op, initial_layout, to_wire
from twin.scenario import Pose2D, Scenario


@dataclass
class PoseLog:
    """Per robot and tick: truth, odometry (what the uplink said) and the edge's corrected pose."""

    truth: dict = field(default_factory=dict)  # (rid, tick) -> (x, y, yaw)
    odom: dict = field(default_factory=dict)
    corrected: dict = field(default_factory=dict)

    def errors(self, which: str = "corrected") -> list[tuple[float, float]]:
        """(position error m, |yaw error| rad) for every (robot, tick) with both poses."""
        src = self.corrected if which == "corrected" else self.odom
        out = []
        for key, (x, y, yaw) in src.items():
            t = self.truth.get(key)
            if t is None:
                continue
            dyaw = (yaw - t[2] + math.pi) % (2 * math.pi) - math.pi
            out.append((math.hypot(x - t[0], y - t[1]), abs(dyaw)))
        return out


class InProcessRun:
    def __init__(
        self,
        sc: Scenario,
        *,
        policy: Policy | None = None,
        strategy: str = "best",
        run: str = "inproc",
        **settings_kw,
    ):
        self.sc = sc
        self.run = run
        self.rids = [r.id for r in sc.robots]
        self.robots = {rid: RobotCore(sc, rid, run) for rid in self.rids}
        self.robot_st = {rid: Stamper(run, rid, boot=1) for rid in self.rids}
        self.aps = {a.id: ApCore(sc, a.id, run, Stamper(run, f"ap-{a.id}", boot=1)) for a in sc.aps}
        settings = EdgeSettings(run=run, scenario=sc, strategy=strategy, retrain=False, **settings_kw)
        self.edge = EdgeCore(settings, policy=policy, boot=1)
        self.layout: Layout = initial_layout(sc)
        self.world_st = Stamper(run, "world", boot=1)
        self.tick = 0
        self.events: list[EdgeEvent] = []
        self.poses = PoseLog()
        self.truths: dict[str, RobotTruth] = {}

    @property
    def triggers(self) -> list[EdgeEvent]:
        return [e for e in self.events if e.kind == "trigger"]

    def step(self) -> None:
        t = self.tick
        truths: dict[str, RobotTruth] = {}
        for rid, core in self.robots.items():
            f = core.step_to(t)
            assert f is not None
            truths[rid] = RobotTruth(h=self.robot_st[rid].header(t, "truth"), **f)
            self.poses.truth[(rid, t)] = (f["x_m"], f["y_m"], f["yaw_rad"])
        for core in self.robots.values():
            for tr in truths.values():
                core.other_truth(tr)
        ups = []
        for rid, core in self.robots.items():
            up = Uplink(h=self.robot_st[rid].header(t, "uplink"), **core.sense())
            self.poses.odom[(rid, t)] = (up.odom_x_m, up.odom_y_m, up.odom_yaw_rad)
            ups.append(up)
        now_s = t * self.sc.dt_s
        for ap in self.aps.values():
            for tr in truths.values():
                ls = ap.handle_truth(tr, now_s)
                if ls is not None:
                    self.edge.on_link(ls)
        for up in ups:
            self.edge.on_uplink(up)
        out = self.edge.process_tick(t)
        for _, msg in out.publish:
            if isinstance(msg, Command):
                self.robots[msg.robot_id].offer_command(msg)
            elif isinstance(msg, EdgeEvent):
                self.events.append(msg)
                if msg.kind in ("twin_instance", "similarity"):
                    for rid in self.rids:
                        if f"{rid}.x_m" in msg.values:
                            v = msg.values
                            self.poses.corrected[(rid, msg.h.tick)] = (
                                v[f"{rid}.x_m"], v[f"{rid}.y_m"], v[f"{rid}.yaw_rad"]
                            )  # fmt: skip
        self.truths = truths
        self.tick += 1

    def run_ticks(self, n: int) -> None:
        for _ in range(n):
            self.step()

    def edit(self, op: str, obstacle_id: str, cx_m: float | None = None, cy_m: float | None = None) -> Layout:
        """A `darwin obstacle` op through the world keeper's rule (twin.layout.apply_op), applied
        to every robot and AP before the next tick (LayoutError if the rule refuses it)."""
        robot_xy = {rid: (t.x_m, t.y_m) for rid, t in self.truths.items()}
        self.layout = apply_op(self.layout, op, self.sc, robot_xy, obstacle_id, cx_m, cy_m)
        obstacles = [to_wire(b) for b in self.layout.obstacles]
        for core in self.robots.values():
            core.set_layout(self.layout.revision, obstacles)
        msg = WorldLayout(
            h=self.world_st.header(self.tick, "world"), revision=self.layout.revision, obstacles=obstacles
        )
        for ap in self.aps.values():
            ap.handle_world(msg)
        return self.layout

    def carry(self, rid: str, pose: Pose2D) -> None:
        """Kidnap: the robot is put down at `pose`; its odometry does not notice."""
        core = self.robots[rid]
        target = core.world.robot_target(rid)
        core.world.remove_robot(rid)
        core.world.add_robot(rid, pose, target)
        core.odometry.carried(pose)
