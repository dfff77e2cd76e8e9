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
from proto.messages import Command, EdgeEvent, LinkBatch, RobotTruth, Uplink, WorldLayout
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
        self.uplinks: list[Uplink] = []  # the frames of the last tick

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
            entries = [e for tr in truths.values() if (e := ap.handle_truth(tr, now_s)) is not None]
            self.edge.on_links(LinkBatch(h=ap.stamper.header(t, "links"), ap_id=ap.ap_id, links=entries))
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
        self.uplinks = ups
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


# -- edit campaigns: does every layout change trigger once, soon after a robot sees it? ----------


@dataclass
class EditRecord:
    tick: int  # the edit takes effect from this tick's physics on
    what: str  # e.g. "move D to (1.20, -0.75)"
    seen_tick: int | None = None  # first tick a robot's frame showed the change (None: never)
    seen_by: str = ""
    triggers: list = field(default_factory=list)  # trigger ticks from the edit to the next one

    @property
    def caught(self) -> bool:
        """Triggered exactly once, not before a robot saw the change, within 5 ticks of it."""
        if self.seen_tick is None or len(self.triggers) != 1:
            return False
        return self.seen_tick <= self.triggers[0] <= self.seen_tick + 5


# Shelves closer than this are not generated: Module 1 groups returns less than 0.12 m apart
# (`DetectParams.gap_min_m`) into one object, so two shelves nearly touching are one box from some
# viewpoints and two from others, and the twin's boxes change as the robots drive by (triggers
# with nothing moved). A TurtleBot (0.21 m wide) needs more room than that to pass anyway.
SHELF_GAP_M = 0.3


def _frame_differs(a, b, tol_m: float = 0.05, rays: int = 3) -> bool:
    import numpy as np

    return int(np.count_nonzero(np.abs(np.asarray(a) - np.asarray(b)) > tol_m)) >= rays


def sees_change(run: InProcessRun, before) -> str:
    """The first robot whose noiseless frame of this tick differs from what the layout before the
    edit (`before`, a World with it) would have given: >= 3 laser rays or >= 12 camera columns
    (Module 1's minimum object size) by more than 5 cm. '' if none."""
    from twin.scenario import Pose2D as P

    for rid, tr in run.truths.items():
        before.set_robot_pose(rid, P(tr.x_m, tr.y_m, tr.yaw_rad))
    for rid in run.rids:
        w = run.robots[rid].world
        la, ca = w.sense(rid, None, noiseless=True)
        # the robot's own body is not in its scan: `before` has it as a kinematic circle, so
        # compare with it removed
        tr = run.truths[rid]
        before.remove_robot(rid)
        before.add_robot(rid, P(tr.x_m, tr.y_m, tr.yaw_rad))
        lb, cb = before.sense(rid, None, noiseless=True)
        before.remove_robot(rid)
        before.add_robot(rid, P(tr.x_m, tr.y_m, tr.yaw_rad), kinematic=True)
        if _frame_differs(la, lb) or _frame_differs(ca, cb, rays=12):
            return rid
    return ""


def edit_campaign(run: InProcessRun, edits: int, every_ticks: int, seed: int, warmup_ticks: int = 40):
    """`edits` random layout edits (moves of 0.2-0.5 m, adds of a shelf, removes), one every
    `every_ticks` ticks after a warm-up, each kept 0.35 m clear of every robot; returns an
    EditRecord per edit and the triggers of the warm-up (false ones: nothing changed yet)."""
    import numpy as np

    from twin.layout import LayoutError
    from twin.world import World

    rng = np.random.default_rng(seed)
    m = run.sc.map
    run.run_ticks(warmup_ticks)
    early = [e.h.tick for e in run.triggers]
    records: list[EditRecord] = []
    added = 0
    for _ in range(edits):
        before = World(run.sc, run.layout.obstacles)
        for rid, tr in run.truths.items():
            before.add_robot(rid, Pose2D(tr.x_m, tr.y_m, tr.yaw_rad), kinematic=True)
        what = ""
        for _attempt in range(200):
            boxes = run.layout.obstacles
            op = rng.choice(["move", "add", "remove"], p=[0.6, 0.2, 0.2])
            if (op == "remove" and len(boxes) <= 1) or (op == "add" and len(boxes) >= 4):
                op = "move"
            try:
                if op == "move":
                    b = boxes[int(rng.integers(len(boxes)))]
                    d, a = rng.uniform(0.2, 0.5), rng.uniform(0, 2 * math.pi)
                    cx, cy = b.cx_m + d * math.cos(a), b.cy_m + d * math.sin(a)
                    oid = b.id
                elif op == "add":
                    cx = rng.uniform(m.x_min_m + 0.5, m.x_max_m - 0.5)
                    cy = rng.uniform(m.y_min_m + 0.5, m.y_max_m - 0.5)
                    added += 1
                    oid = f"N{added}"
                else:
                    b = boxes[int(rng.integers(len(boxes)))]
                    oid, cx, cy = b.id, None, None
                if cx is not None and any(
                    max(abs(cx - t.x_m) - 0.28, 0.0) ** 2 + max(abs(cy - t.y_m) - 0.385, 0.0) ** 2 < 0.35**2
                    for t in run.truths.values()
                ):
                    continue  # keep clear of the robots (a shelf dropped on one traps it)
                if cx is not None and any(
                    max(abs(cx - o.cx_m) - (0.28 + o.w_m / 2), 0.0) ** 2
                    + max(abs(cy - o.cy_m) - (0.385 + o.h_m / 2), 0.0) ** 2
                    < SHELF_GAP_M**2
                    for o in boxes
                    if o.id != oid
                ):
                    continue  # an aisle between shelves (see SHELF_GAP_M)
                run.edit(str(op), oid, cx, cy)
                what = f"{op} {oid}" + (f" to ({cx:.2f}, {cy:.2f})" if cx is not None else "")
                break
            except LayoutError:
                continue
        rec = EditRecord(run.tick, what)
        n_before = len(run.triggers)
        for _ in range(every_ticks):
            run.step()
            if rec.seen_tick is None:
                who = sees_change(run, before)
                if who:
                    rec.seen_tick, rec.seen_by = run.tick - 1, who
        rec.triggers = [e.h.tick for e in run.triggers[n_before:]]
        records.append(rec)
    return records, early
