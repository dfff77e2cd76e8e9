"""The edge process over Zenoh: the test is the router and plays clock, robots and APs.

It checks what crosses processes: a command for t + 1 arrives only when the robot's link is usable
at t (outage and handover withhold it), every tick is acked, dropped and delayed frames are
published as events at their ticks, a malformed or foreign uplink is survived (an "error" event),
a dead robot is reported and does not stall the others, and the process exits cleanly.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from proto import keys, runtime
from proto.codec import decode_any, encode
from proto.messages import Clock, Command, EdgeEvent, LinkBatch, LinkEntry, Uplink, float32_bin
from proto.stamp import Stamper
from tests.helpers import free_port, port_is_free

pytestmark = pytest.mark.process


def open_field_uplink(st: Stamper, tick: int, robot_id: str, x_m: float = 0.0) -> Uplink:
    """A robot in open floor: nothing within laser range, far camera depths (no safety stop)."""
    return Uplink(
        h=st.header(tick, "uplink"),
        robot_id=robot_id,
        odom_x_m=x_m,
        odom_y_m=0.0,
        odom_yaw_rad=0.0,
        lv_mps=0.0,
        av_radps=0.0,
        imu_wz_radps=0.0,
        imu_ax_mps2=0.0,
        laser_n=360,
        laser=float32_bin(np.full(360, 3.5)),
        camera_n=1920,
        camera=float32_bin(np.full(1920, 100.0)),
    )


class Player:
    """The test's side of the run: one router session that publishes and collects everything."""

    def __init__(self, session, run: str, robots: list[str]):
        self.s, self.run, self.robots = session, run, robots
        self.clock = Stamper(run, "clock", boot=1)
        self.robot_st = {r: Stamper(run, r, boot=1) for r in robots}
        self.ap_st = {a: Stamper(run, a, boot=1) for a in ("ap1", "ap2")}
        self.inbox = runtime.fifo_subscriber(session, f"{keys.run_prefix(run)}/**", 100_000)
        self.tokens = {r: runtime.declare_alive(session, run, "robot", r) for r in robots}
        self.tokens.update({a: runtime.declare_alive(session, run, "ap", a) for a in ("ap1", "ap2")})
        self.cmds: list[Command] = []
        self.events: list[EdgeEvent] = []
        self.acks: set[int] = set()

    def put(self, key: str, msg) -> None:
        self.s.put(key, encode(msg))

    def links(
        self, tick: int, rid: str, assoc: str, outage: bool, handover_until: int | None, aps=("ap1", "ap2")
    ) -> None:
        for ap in aps:
            mine = ap == assoc
            in_ho = mine and handover_until is not None and tick < handover_until
            # one batch per robot (an AP sends a late robot's link in a batch of its own)
            entry = LinkEntry(
                robot_id=rid,
                snr_db=4.0 if (mine and outage) else (25.0 if ap == "ap1" else 18.0),
                associated=mine,
                outage=mine and outage,
                in_handover=in_ho,
                until_tick=handover_until if in_ho else tick,
            )
            batch = LinkBatch(h=self.ap_st[ap].header(tick, "links"), ap_id=ap, links=[entry])
            self.put(keys.links(self.run, ap), batch)

    def collect(self, until=lambda: False, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while True:
            for sample in runtime.drain(self.inbox):
                kind = keys.parse(str(sample.key_expr)).kind
                if kind not in ("cmd", "edge_event", "ack"):
                    continue
                msg = decode_any(sample.payload.to_bytes())
                if kind == "cmd":
                    self.cmds.append(msg)
                elif kind == "edge_event":
                    self.events.append(msg)
                elif msg.role == "edge":
                    self.acks.add(msg.h.tick)
            if until():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)

    def tick(self, t: int, link_of=lambda t, rid: {}, uplinks: list[str] | None = None) -> float:
        """Publish clock, uplinks and link states for t; return the seconds until the edge's ack."""
        t0 = time.monotonic()
        self.put(keys.clock(self.run), Clock(h=self.clock.header(t), dt_s=0.1))
        for rid in self.robots if uplinks is None else uplinks:
            self.put(keys.uplink(self.run, rid), open_field_uplink(self.robot_st[rid], t, rid))
            kw = {"assoc": "ap1", "outage": False, "handover_until": None, **link_of(t, rid)}
            self.links(t, rid, **kw)
        assert self.collect(lambda: t in self.acks, timeout_s=8.0), f"no edge ack for tick {t}"
        return time.monotonic() - t0

    def stop_clock(self, t: int) -> None:
        self.put(keys.clock(self.run), Clock(h=self.clock.header(t), dt_s=0.1, stop=True))

    def close(self) -> None:
        for tok in self.tokens.values():
            tok.undeclare()
        self.inbox.undeclare()


def start_edge(children, run: str, endpoint: str, *extra: str):
    edge = children.python(
        "-m", "edge", "--scenario", "s2", "--run", run, "--policy", "none", "--connect", endpoint, *extra
    )
    children.wait_for_line(edge, "edge ready", timeout_s=30)
    return edge


def router(port: int):
    return runtime.open_session(
        runtime.ZenohOptions(mode="router", connect=(), listen=(f"tcp/127.0.0.1:{port}",))
    )


def test_commands_only_over_usable_links_acks_and_a_malformed_uplink_survived(children):
    port = free_port()
    run = "edgesvc"
    with router(port) as session:
        edge = start_edge(children, run, f"tcp/127.0.0.1:{port}", "--tick-timeout", "2")
        p = Player(session, run, ["r0"])
        try:
            time.sleep(0.3)  # let the edge's subscriptions reach the router
            outage, handover = {3, 4}, {7, 8}  # handover to ap2 at tick 7, usable again at 9

            def link_of(t, rid):
                if t in outage:
                    return {"outage": True}
                if t >= 7:
                    return {"assoc": "ap2", "handover_until": 9}
                return {}

            for t in range(6):
                p.tick(t, link_of)
            # a garbage frame and a frame naming another robot, on r0's uplink key: both survived
            session.put(keys.uplink(run, "r0"), b"\xc1not msgpack")
            bad = open_field_uplink(Stamper(run, "r9", boot=1), 6, "r9")
            session.put(keys.uplink(run, "r0"), encode(bad))
            for t in range(6, 11):
                p.tick(t, link_of)
            p.collect(lambda: False, timeout_s=0.3)

            assert p.acks >= set(range(11))
            served = sorted(c.for_tick - 1 for c in p.cmds)
            assert served == [t for t in range(11) if t not in outage | handover]
            assert all(c.robot_id == "r0" and not c.stop for c in p.cmds)
            # go-to-target toward S2's r0 target (2, 0) from (0, 0) heading 0: full speed ahead
            assert all(abs(c.lv_mps - 0.22) < 1e-6 and abs(c.av_radps) < 1e-6 for c in p.cmds)
            assert {c.ap_id for c in p.cmds} == {"ap1"}  # best SNR (Eq. 8)

            def ticks(kind, text):
                return sorted(int(e.values["tick"]) for e in p.events if e.kind == kind and e.text == text)

            assert ticks("frame_dropped", "outage") == sorted(outage)
            assert ticks("frame_dropped", "downlink:outage") == sorted(outage)
            assert ticks("frame_delayed", "handover") == sorted(handover)
            errors = [e.text for e in p.events if e.kind == "error"]
            assert any("malformed frame" in e and "uplink" in e for e in errors), errors
            assert any("r9" in e and "r0" in e for e in errors), errors  # payload names r9, key names r0
            # one twin event per tick (twin_event_every = 1), carrying Module 2's similarity
            twins = [e for e in p.events if e.kind == "twin_instance"]
            assert twins and all(e.similarity is not None and "s_previous" in e.values for e in twins)
            assert len({e.h.tick for e in twins}) == len(twins)
        finally:
            p.close()
        edge.send_signal(signal.SIGTERM)
        assert edge.wait(timeout=10) == 0, edge.stderr.read()
        out = edge.stdout.read()
        assert "edge stopped" in out and "'uplink:outage': 2" in out and "'uplink:handover': 2" in out
    deadline = time.monotonic() + 10  # TIME_WAIT of the last connection may hold it a moment
    while not port_is_free(port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert port_is_free(port)


def test_dead_robots_and_aps_are_reported_and_no_longer_waited_for(children):
    port = free_port()
    run = "edgedead"
    with router(port) as session:
        # a tick timeout far beyond Player.tick's 8 s guard: a tick that closes at all was not
        # waiting for the dead party (an event, not a speed check)
        edge = start_edge(children, run, f"tcp/127.0.0.1:{port}", "--robots", "2", "--tick-timeout", "600")
        p = Player(session, run, ["r0", "r1"])
        try:
            time.sleep(0.3)
            for t in range(3):
                p.tick(t)
            p.tokens.pop("r1").undeclare()  # r1's process died
            assert p.collect(lambda: any(e.kind == "error" and "r1" in e.text for e in p.events), timeout_s=5)
            for t in range(3, 6):  # the edge no longer waits for r1: each tick closes (acked)
                p.tick(t, uplinks=["r0"])
            served = {(c.robot_id, c.for_tick - 1) for c in p.cmds}
            assert {("r0", t) for t in range(6)} <= served
            assert {("r1", t) for t in range(3)} <= served
            assert not {("r1", t) for t in range(3, 6)} & served
            p.tokens.pop("ap2").undeclare()  # and then an AP process died
            assert p.collect(
                lambda: any(e.kind == "error" and "AP ap2" in e.text for e in p.events), timeout_s=5
            )
            for t in range(6, 8):  # no longer waiting for ap2's link states: each tick closes
                p.tick(t, lambda t, rid: {"aps": ("ap1",)}, uplinks=["r0"])
            assert {("r0", 6), ("r0", 7)} <= {(c.robot_id, c.for_tick - 1) for c in p.cmds}
            p.stop_clock(8)
            assert edge.wait(timeout=10) == 0, edge.stderr.read()
        finally:
            p.close()
        assert "'dead': ['r1']" in edge.stdout.read()


def test_bad_arguments_exit_2_with_the_cause(children, tmp_path):
    cases = [
        (["--policy", "/nonexistent/p.pt"], "/nonexistent/p.pt: no such checkpoint"),
        (["--policy", "none", "--strategy", "learned"], "learned needs a trained policy"),
        (["--policy", "none", "--robots", "0"], "robot count must be at least 1"),
        (["--scenario", "nope", "--policy", "none"], "nope"),
    ]
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torch file")
    cases.append((["--policy", str(corrupt)], "corrupt.pt: not a readable checkpoint"))
    procs = [(children.python("-m", "edge", *argv), needle) for argv, needle in cases]
    for proc, needle in procs:
        assert proc.wait(timeout=60) == 2
        assert needle in proc.stderr.read()


def test_fig12_airtime_model_carries_the_edges_real_frame_sizes():
    from scenarios.experiments.common import ArgError
    from scenarios.experiments.fig12 import airtime_us, frame_sizes
    from twin.scenario import load_scenario

    # one full UDP packet at MCS 7 (65 Mb/s): DIFS 28 + backoff 7.5 x 9 + HT PPDU (36 + 48 symbols
    # of 4 us for 1538 PSDU bytes) + SIFS 10 + legacy ACK (20 + 2 symbols at 24 Mb/s) = 361.5 us
    one = airtime_us(1472, 7)
    assert one["packets"] == 1 and one["airtime_us"] == pytest.approx(361.5)
    assert airtime_us(1473, 7)["packets"] == 2
    sizes = frame_sizes(load_scenario("s2"))
    # the uplink carries 360 + 1920 float32 values plus its fields; the command a few fields
    assert 4 * (360 + 1920) < sizes["uplink"] < 4 * (360 + 1920) + 400
    assert 50 < sizes["command"] < 300
    up, down = airtime_us(sizes["uplink"], 4), airtime_us(sizes["command"], 4)
    assert up["packets"] == 7 and down["packets"] == 1
    assert up["airtime_us"] > 10 * down["airtime_us"]
    with pytest.raises(ArgError, match="MCS is 0-7"):
        airtime_us(100, 8)


@pytest.mark.parametrize("batch", [False, True])
def test_edge_commands_are_the_shared_decision_of_each_robots_frame(tmp_path, batch):
    """EdgeCore (in-process) sends what edge.policy.decide gives for each robot's frame as received:
    exactly so with per-robot inference, to float32 rounding with one batch."""
    from edge.env import DarwinEnv
    from edge.policy import Policy, decide
    from edge.service import EdgeCore, EdgeSettings
    from edge.training import untrained_policy
    from scenarios.experiments.fig12 import world_frames
    from twin.scenario import load_scenario, with_robot_count

    sc = with_robot_count(load_scenario("s2"), 3)
    ckpt = tmp_path / "p.pt"
    untrained_policy(DarwinEnv(sc), seed=4, hidden=(64, 64)).save(ckpt)
    policy = Policy.load(ckpt)
    settings = EdgeSettings(run="dec", scenario=sc, strategy="best", policy_path=ckpt, batch_inference=batch)
    core = EdgeCore(settings, policy=policy, boot=1)
    ((ups, links),) = world_frames(sc, "dec", 1)
    for u in ups:
        core.on_uplink(u)
    for lb in links:
        core.on_links(lb)
    cmds = {m.robot_id: m for _, m in core.process_tick(0).publish if isinstance(m, Command)}
    assert set(cmds) == {r.id for r in sc.robots}
    for u in ups:
        spec = next(r for r in sc.robots if r.id == u.robot_id)
        snr = np.array([lb.entry(u.robot_id).snr_db for lb in links])
        d = decide(
            policy,
            laser_m=u.laser_m(),
            camera_m=u.camera_m(),
            x_m=u.odom_x_m,
            y_m=u.odom_y_m,
            yaw_rad=u.odom_yaw_rad,
            target_x_m=spec.target.x_m,
            target_y_m=spec.target.y_m,
            prev_lv_mps=0.0,
            prev_av_radps=0.0,
            snr_db=snr,
            ap_xy_m=np.array([[a.x_m, a.y_m] for a in sc.aps]),
            map_diagonal_m=float(np.hypot(5.0, 3.0)),
            dt_s=sc.dt_s,
            strategy="best",
        )
        c = cmds[u.robot_id]
        assert c.ap_id == sc.aps[d.ap_index].id and c.stop == d.safety_stop
        if batch:
            assert c.lv_mps == pytest.approx(d.lv_mps, abs=1e-6) and c.av_radps == pytest.approx(
                d.av_radps, abs=1e-6
            )
        else:
            assert (c.lv_mps, c.av_radps) == (d.lv_mps, d.av_radps)


@pytest.mark.parametrize("batch", [False, True])
def test_warm_up_before_ready_changes_no_command_and_no_twin(tmp_path, batch):
    """EdgeCore.warm_up (first-use costs paid before "ready", not in tick 0) is pure: a warmed-up
    edge sends the same commands and builds the same twin as a cold one, bit for bit."""
    from edge.env import DarwinEnv
    from edge.policy import Policy
    from edge.service import EdgeCore, EdgeSettings
    from edge.training import untrained_policy
    from scenarios.experiments.fig12 import world_frames
    from twin.scenario import load_scenario, with_robot_count

    sc = with_robot_count(load_scenario("s2"), 3)
    ckpt = tmp_path / "p.pt"
    untrained_policy(DarwinEnv(sc), seed=4, hidden=(64, 64)).save(ckpt)
    settings = EdgeSettings(run="wu", scenario=sc, strategy="best", policy_path=ckpt, batch_inference=batch)
    frames = world_frames(sc, "wu", 3)

    def run(warm: bool):
        core = EdgeCore(settings, policy=Policy.load(ckpt), boot=1)
        if warm:
            core.warm_up()
        cmds = []
        for ups, links in frames:
            for u in ups:
                core.on_uplink(u)
            for lb in links:
                core.on_links(lb)
            out = core.process_tick(ups[0].h.tick).publish
            cmds += [
                (m.robot_id, m.lv_mps, m.av_radps, m.ap_id, m.stop) for _, m in out if isinstance(m, Command)
            ]
        return cmds, [(o.cx_m, o.cy_m, o.w_m, o.h_m) for o in core.instance.confirmed()]

    cold, warm = run(False), run(True)
    assert len(cold[0]) == 3 * len(sc.robots)
    assert warm == cold


def test_each_robot_is_served_as_soon_as_its_frame_is_in_and_once_per_tick():
    from edge.service import EdgeCore, EdgeSettings
    from scenarios.experiments.fig12 import world_frames
    from twin.scenario import load_scenario, with_robot_count

    sc = with_robot_count(load_scenario("s2"), 2)
    core = EdgeCore(EdgeSettings(run="inc", scenario=sc, strategy="best"), policy=None, boot=1)
    ((ups, links),) = world_frames(sc, "inc", 1)
    r0_up = next(u for u in ups if u.robot_id == "r0")
    core.on_uplink(r0_up)
    for lb in links:
        core.on_links(lb)
    aps = ("ap1", "ap2")
    assert core.ready_robots(0, aps) == ["r0"] and not core.complete(0, aps)
    first = core.serve_robots(0, core.ready_robots(0, aps))
    assert [m.robot_id for _, m in first if isinstance(m, Command)] == ["r0"]
    assert not any(type(m).__name__ == "Ack" for _, m in first)  # the tick is still open
    assert core.ready_robots(0, aps) == [] and core.serve_robots(0, ["r0"]) == []  # once per tick
    core.on_uplink(next(u for u in ups if u.robot_id == "r1"))
    assert core.complete(0, aps) and core.ready_robots(0, aps) == ["r1"]
    out = core.serve_tick(0)
    assert [m.robot_id for _, m in out.publish if isinstance(m, Command)] == ["r1"]
    assert type(out.publish[-1][1]).__name__ == "Ack" and out.served == ["r0", "r1"]


def test_module1_size_prior_is_the_scenarios_shelf_catalogue():
    """Warehouse racks (1.2 x 4.0 m) need their own prior; the paper floor keeps its shelf."""
    from edge.service import EdgeCore, EdgeSettings
    from twin.detect import SHELF_SIZE_M
    from twin.scenario import load_scenario

    warehouse = EdgeCore(
        EdgeSettings(run="wh", scenario=load_scenario("warehouse"), strategy="best"), policy=None, boot=1
    )
    assert sorted(warehouse.detect_params.size_prior_m) == [1.2, 4.0]
    paper = EdgeCore(
        EdgeSettings(run="s2", scenario=load_scenario("s2"), strategy="best"), policy=None, boot=1
    )
    assert sorted(paper.detect_params.size_prior_m) == sorted(SHELF_SIZE_M)


def test_the_edge_ack_names_the_robots_and_aps_it_closed_the_tick_without():
    """Under Clock(acks="edge") the clock counts a tick as lost for whom the edge's ack names."""
    from edge.service import EdgeCore, EdgeSettings
    from proto.messages import Ack
    from scenarios.experiments.fig12 import world_frames
    from twin.scenario import load_scenario, with_robot_count

    sc = with_robot_count(load_scenario("s2"), 2)
    core = EdgeCore(EdgeSettings(run="acks", scenario=sc, strategy="best"), policy=None, boot=1)
    (ups0, links0), (ups1, links1) = world_frames(sc, "acks", 2)
    for u in ups0:
        core.on_uplink(u)
    for lb in links0:
        core.on_links(lb)
    (ack,) = [m for _, m in core.serve_tick(0, live_aps=("ap1", "ap2")).publish if isinstance(m, Ack)]
    assert ack.without_robots == [] and ack.without_aps == []
    core.on_uplink(next(u for u in ups1 if u.robot_id == "r0"))  # r1's frame and ap2's links lost
    for lb in links1:
        if lb.ap_id == "ap1":
            core.on_links(lb)
    out = core.serve_tick(1, timed_out=True, live_aps=("ap1", "ap2")).publish
    (ack,) = [m for _, m in out if isinstance(m, Ack)]
    assert ack.h.tick == 1 and ack.without_robots == ["r1"] and ack.without_aps == ["ap2"]
