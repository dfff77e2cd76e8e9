"""robot_agent: the tick core in-process, then the process over zenoh with a router, a test clock
and a scripted test "edge"."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from proto import keys, runtime
from proto.codec import decode, encode
from proto.messages import (
    SCHEMA_VERSION,
    Ack,
    Clock,
    Command,
    Header,
    Obstacle,
    RobotTruth,
    Uplink,
    WorldOp,
    WorldOpReply,
)
from proto.stamp import Stamper
from robot_agent.core import RobotCore, truth_msg
from tests.helpers import REPO, free_port
from twin.link import boot_ap_ids
from twin.scenario import Pose2D, load_scenario, with_robot_count

RUN = "rat"


def _s2_watchdog_1s() -> str:
    """S2 with a 1 s watchdog (10 ticks): S2 ships 5 s (longer than its dead-zone crossing, Sec.
    4.3.5); these tests count watchdog and staleness ticks at 1 s. A file, so processes read it too."""
    import tempfile
    from pathlib import Path

    text = (REPO / "scenarios" / "s2.toml").read_text()
    for old, new in (
        ("cmd_timeout_s = 5.0", "cmd_timeout_s = 1.0"),
        ('data = "rf/s2.csv"', f'data = "{REPO / "scenarios" / "rf" / "s2.csv"}"'),
    ):
        assert old in text, old
        text = text.replace(old, new, 1)
    path = Path(tempfile.gettempdir()) / "darwin_test_s2_watchdog_1s.toml"
    path.write_text(text)
    return str(path)


S2 = _s2_watchdog_1s()


def _cmd(
    stamper: Stamper, for_tick: int, lv: float, av: float, ap: str = "ap2", stop: bool = False, rid="r0"
):
    return Command(
        h=stamper.header(for_tick, "cmd"),
        robot_id=rid,
        lv_mps=lv,
        av_radps=av,
        ap_id=ap,
        for_tick=for_tick,
        stop=stop,
    )


# -- in-process core -----------------------------------------------------------------------------


def test_core_applies_the_newest_due_command_and_holds_future_ones():
    core = RobotCore(load_scenario(S2), "r0", RUN)
    edge = Stamper(RUN, "edge", boot=1)
    assert core.step_to(0)["x_m"] == 0.0  # the first tick is the start: no step
    assert core.offer_command(_cmd(edge, 1, 0.1, 0.0)) is None
    assert core.offer_command(_cmd(edge, 1, 0.2, 0.0)) is None  # newer, same tick: wins
    assert core.offer_command(_cmd(edge, 3, 0.0, 1.0)) is None  # for later
    t1 = core.step_to(1)
    assert t1["x_m"] == pytest.approx(0.02) and t1["lv_mps"] == 0.2
    assert core.counters.get("cmd_superseded") == 1
    t2 = core.step_to(2)
    assert t2["x_m"] == pytest.approx(0.04)  # kept: nothing new due
    t3 = core.step_to(3)
    assert t3["yaw_rad"] == pytest.approx(0.1) and t3["x_m"] == pytest.approx(0.04)
    # A replay of an old frame and a frame of another run are refused and counted.
    old = Command(h=Header(v=SCHEMA_VERSION, run=RUN, sender="edge", boot=1, tick=1, seq=1), robot_id="r0",
                  lv_mps=0.2, av_radps=0.0, ap_id="ap1", for_tick=4)  # fmt: skip
    assert core.offer_command(old) == "stale_seq"
    other = Stamper("other-run", "edge", boot=1)
    assert core.offer_command(_cmd(other, 4, 0.2, 0.0)) == "foreign_run"
    assert core.offer_command(_cmd(edge, 4, 0.2, 0.0, rid="r1")) == "foreign_robot"
    assert core.offer_command(_cmd(edge, 4, 0.2, 0.0, ap="ap9")) == "unknown_ap"
    assert core.offer_command(_cmd(edge, 10**6, 0.2, 0.0)) == "future_tick"
    # A command far older than the watchdog window (a burst after an outage) is stale.
    for t in range(4, 30):
        core.step_to(t)
    assert core.offer_command(_cmd(edge, 5, 0.2, 0.0)) == "stale_tick"
    assert core.counters.get("cmd_stale_seq") == 1 and core.counters.get("cmd_foreign_run") == 1


def test_core_stop_command_zeroes_lv_and_keeps_the_turn():
    """Sec. 4.2 safety stop as the edge sends it (edge.policy.Decision): lv 0, the turn kept, so a
    robot stopped at a wall can turn away; the env (edge/env.py) executes the same command."""
    core = RobotCore(load_scenario(S2), "r0", RUN)
    edge = Stamper(RUN, "edge", boot=1)
    core.step_to(0)
    assert core.offer_command(_cmd(edge, 1, 0.2, 0.5, stop=True)) is None
    t1 = core.step_to(1)
    assert (t1["x_m"], t1["y_m"]) == (0.0, 0.0) and t1["yaw_rad"] == pytest.approx(0.05)
    assert (t1["lv_mps"], t1["av_radps"]) == (0.0, pytest.approx(0.5))


def test_core_watchdog_stop_and_layout_updates():
    sc = load_scenario(S2)
    core = RobotCore(sc, "r0", RUN)
    edge = Stamper(RUN, "edge", boot=1)
    core.step_to(0)
    core.offer_command(_cmd(edge, 1, 0.22, 0.0))
    xs = [core.step_to(t)["x_m"] for t in range(1, 16)]
    w = core.watchdog_ticks  # cmd_timeout_s / dt_s = 10
    assert w == 10
    assert xs[w - 2] == pytest.approx(0.022 * (w - 1))  # moved through tick 9
    assert all(x == xs[w - 2] for x in xs[w - 1 :])  # stopped from tick 10
    assert core.stopped_by_watchdog
    core.offer_command(_cmd(edge, 16, 0.0, 0.0, stop=True))
    assert core.step_to(16)["stopped_by_watchdog"] is False
    # Layout: add a box in front of the robot, move it, remove it; the laser follows.
    ahead = Obstacle(id="X", cx_m=1.0, cy_m=0.0, w_m=0.2, h_m=0.2)
    assert core.set_layout(2, [*[_wire(b) for b in sc.obstacles], ahead])
    laser0 = core.world.laser("r0", None, noiseless=True)[0]
    assert laser0 == pytest.approx(0.9 - xs[-1], abs=1e-9)
    assert not core.set_layout(2, [])  # same revision: ignored
    moved = Obstacle(id="X", cx_m=1.5, cy_m=0.0, w_m=0.2, h_m=0.2)
    core.set_layout(3, [moved])
    assert [b.id for b in core.world.obstacles()] == ["X"]
    assert core.world.laser("r0", None, noiseless=True)[0] == pytest.approx(1.4 - xs[-1], abs=1e-9)


# A robot parked at (1.0, -1.0) in S2: every campaign sample of ap2 there is below lambda = 10 dB
# (mean 9.4 dB), every one of ap1 above it (mean 14.7 dB); the boot AP there is ap1 (the strongest).
PARKED = Pose2D(1.0, -1.0, 0.0)


def _parked_scenario(roam_after_s: float | None = None):
    sc = load_scenario(S2)
    sc = replace(sc, robots=(replace(sc.robots[0], start=PARKED),))
    return sc if roam_after_s is None else replace(sc, rf=replace(sc.rf, roam_after_s=roam_after_s))


def test_core_parked_in_an_outage_roams_to_the_strongest_ap():
    """The edge moves the robot onto ap2 (in outage there) and nothing reaches it any more: after
    roam_after_s = 1 s (10 ticks of outage: ticks 1..10) its radio re-associates with ap1 on tick 11
    by itself. With roam_after_s = 0 it stays on ap2 for good (the paper's literal
    Sec. 4.3.5)."""
    edge = Stamper(RUN, "edge", boot=1)
    core = RobotCore(_parked_scenario(), "r0", RUN)
    assert core.roam.roam_after_ticks == 10
    assert core.step_to(0)["ap_id"] == "ap1"  # boot: the strongest beacon
    core.offer_command(_cmd(edge, 1, 0.0, 0.0, ap="ap2"))
    aps = [core.step_to(t)["ap_id"] for t in range(1, 30)]
    assert aps[:10] == ["ap2"] * 10 and aps[10:] == ["ap1"] * 19, aps
    assert core.roams == 1 and core.counters.get("roams") == 1
    # a command that reaches the robot still sets the AP: back onto ap2, and the count restarts
    core.offer_command(_cmd(edge, 30, 0.0, 0.0, ap="ap2"))
    aps = [core.step_to(t)["ap_id"] for t in range(30, 45)]
    assert aps[:10] == ["ap2"] * 10 and aps[10:] == ["ap1"] * 5, aps
    assert core.roams == 2

    off = RobotCore(_parked_scenario(0.0), "r0", RUN)
    assert off.radio is None  # no map, no draws: bit-identical to the robot without roaming
    off.step_to(0)
    off.offer_command(_cmd(edge, 1, 0.0, 0.0, ap="ap2"))
    assert {off.step_to(t)["ap_id"] for t in range(1, 60)} == {"ap2"} and off.roams == 0


def test_core_a_due_command_wins_over_a_pending_roam():
    edge = Stamper(RUN, "edge", boot=1)
    core = RobotCore(_parked_scenario(), "r0", RUN)
    core.step_to(0)
    core.offer_command(_cmd(edge, 1, 0.0, 0.0, ap="ap2"))
    for t in range(1, 11):
        core.step_to(t)
    assert core.roam_to == "ap1"  # decided on tick 10, for tick 11
    core.offer_command(_cmd(edge, 11, 0.0, 0.0, ap="ap2"))
    assert core.step_to(11)["ap_id"] == "ap2" and core.roams == 0


def test_core_hears_what_the_aps_draw_also_after_a_world_update():
    """The robot's radio draws the SNR vector each AP draws for its truth (same "rf" stream, same
    map), and follows WorldLayout revisions as ap_emulator.core does (RadioTwin.set_obstacles)."""
    from ap_emulator.core import ApCore
    from proto.messages import WorldLayout

    sc = _parked_scenario()
    core = RobotCore(sc, "r0", RUN)
    ap = ApCore(sc, "ap1", RUN, Stamper(RUN, "ap-ap1", boot=1))
    robot = Stamper(RUN, "robot-r0", boot=1)
    heard = []
    before_db = core.radio.mean_map_db.copy()
    moved = [_wire(b) for b in sc.obstacles]
    moved[-1] = Obstacle(id=moved[-1].id, cx_m=1.0, cy_m=0.0, w_m=0.56, h_m=0.77)  # a shelf moved
    for t in range(12):
        if t == 6:
            assert core.set_layout(2, moved)
            layout = WorldLayout(h=Stamper(RUN, "world", boot=1).header(t, "world"), revision=2,
                                 obstacles=moved)  # fmt: skip
            assert ap.handle_world(layout)
        fields = core.step_to(t)
        heard.append(core.heard_snr_db)
        link = ap.handle_truth(truth_msg(robot.header(t, "truth"), fields), now_s=0.0)
        assert link is not None and link.snr_db == heard[-1][0], (t, link.snr_db, heard[-1])
    assert len(heard) == 12
    assert np.array_equal(core.radio.mean_map_db, ap.radio.mean_map_db)
    assert not np.array_equal(core.radio.mean_map_db, before_db)  # the move did change the shadows


def _wire(b):
    return Obstacle(id=b.id, cx_m=b.cx_m, cy_m=b.cy_m, w_m=b.w_m, h_m=b.h_m, height_m=b.height_m)


def test_core_sees_other_robots_from_their_truth():
    core = RobotCore(load_scenario(S2), "r0", RUN)
    core.step_to(0)
    other = Stamper(RUN, "r1", boot=1)
    t = RobotTruth(h=other.header(0, "truth"), robot_id="r1", x_m=1.0, y_m=0.0, yaw_rad=0.0, lv_mps=0.0,
                   av_radps=0.0, collided=False, reached=False)  # fmt: skip
    assert core.other_truth(t)
    up = core.sense()
    laser = np.frombuffer(up["laser"], dtype="<f4")
    assert laser[0] == pytest.approx(1.0 - 0.105, abs=0.05)  # noisy LDS, sigma 0.01
    core.forget_robot("r1")
    assert core.world.robot_ids() == ("r0",)


# -- the process -----------------------------------------------------------------------------------


class ScriptedSide:
    """A client session with a clock publisher, a scripted edge and subscribers for what the robot says."""

    def __init__(self, session, rid: str = "r0"):
        self.session = session
        self.rid = rid
        self.clock = Stamper(RUN, "clock", boot=1)
        self.edge = Stamper(RUN, "edge", boot=1)
        self.clock_pub = runtime.reliable_publisher(session, keys.clock(RUN))
        self.cmd_pub = runtime.reliable_publisher(session, keys.cmd(RUN, rid))
        self.truth = runtime.fifo_subscriber(session, keys.truth(RUN, rid))
        self.uplink = runtime.fifo_subscriber(session, keys.uplink(RUN, rid))
        self.acks = runtime.fifo_subscriber(session, keys.ack(RUN, "robot", rid))
        self._early: list = []  # an uplink taken while waiting for the tick's end

    def close(self):
        for e in (self.clock_pub, self.cmd_pub, self.truth, self.uplink, self.acks):
            e.undeclare()

    def command(self, for_tick, lv, av, ap="ap2", stop=False):
        self.cmd_pub.put(encode(_cmd(self.edge, for_tick, lv, av, ap, stop, self.rid)))

    def tick(self, t: int, timeout_s: float = 10.0, acks: str = "all") -> tuple[RobotTruth, Uplink]:
        time.sleep(0.02)  # let commands published just before reach the robot first
        self.clock_pub.put(encode(Clock(h=self.clock.header(t, "clock"), dt_s=0.1, acks=acks)))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if acks == "edge":  # no ack then (the edge's speaks for it): the uplink ends the tick
                s = self.uplink.try_recv()
                if s is not None:
                    self._early = [s]
                    break
            else:
                s = self.acks.try_recv()
                if s is not None and decode(Ack, s.payload.to_bytes()).h.tick == t:
                    break
            time.sleep(0.002)
        else:
            raise AssertionError(f"no {'uplink' if acks == 'edge' else 'ack'} for tick {t}")
        truth = [
            decode(RobotTruth, s.payload.to_bytes(), robot_id=self.rid) for s in runtime.drain(self.truth)
        ]
        early, self._early = self._early, []
        up = [
            decode(Uplink, s.payload.to_bytes(), robot_id=self.rid)
            for s in [*early, *runtime.drain(self.uplink)]
        ]
        assert [m.h.tick for m in truth] == [t] and [m.h.tick for m in up] == [t]
        return truth[0], up[0]

    def stop_clock(self, t: int):
        self.clock_pub.put(encode(Clock(h=self.clock.header(t, "clock"), dt_s=0.1, stop=True)))


@pytest.fixture
def router(children):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = children.python("-m", "scenarios.cli", "router", "--listen", endpoint)
    children.wait_for_line(proc, "router ready")
    return endpoint


def _robot(children, endpoint, *extra):
    proc = children.python(
        "-m", "robot_agent", "--scenario", S2, "--robot", "r0", "--run", RUN, "--connect", endpoint,
        "--world-timeout", "0.3", *extra,
    )  # fmt: skip
    children.wait_for_line(proc, "robot r0 ready")
    return proc


def test_robot_process_follows_clock_and_commands_over_zenoh(children, router):
    robot = _robot(children, router)
    with runtime.open_session(runtime.ZenohOptions(mode="client", connect=(router,))) as session:
        side = ScriptedSide(session)
        try:
            time.sleep(0.3)
            assert side.truth.try_recv() is None, "published before any clock"
            sc = load_scenario(S2)
            truth, up = side.tick(0)
            assert (truth.x_m, truth.y_m, truth.yaw_rad) == (0.0, 0.0, 0.0)
            # the radio starts on the strongest AP at the start (S2 origin: ap1 13.3 dB, ap2 16.5 dB)
            assert truth.ap_id == boot_ap_ids(sc)["r0"] == "ap2" and truth.cmd_seq == 0
            assert up.laser_n == 360 and up.camera_n == sc.robot_model.camera_columns
            assert np.all(np.isfinite(up.laser_m())) and up.camera_m().min() > 0.0
            # Seeded: the process's frame of tick 0 is, to the float32 bit, the in-process core's.
            core = RobotCore(sc, "r0", RUN)
            core.step_to(0)
            frame = core.sense()
            assert up.laser == frame["laser"] and up.camera == frame["camera"]

            side.command(1, 0.2, 0.0, ap="ap2")  # one command, then silence
            xs = []
            for t in range(1, 13):
                truth, up = side.tick(t)
                xs.append(truth.x_m)
                if t < 10:
                    assert not truth.stopped_by_watchdog
                    assert truth.x_m == pytest.approx(0.02 * t, abs=1e-9)  # last command kept
                    assert truth.ap_id == "ap2" and truth.cmd_seq == 1
            assert truth.stopped_by_watchdog, "watchdog did not stop the robot after cmd_timeout_s"
            assert xs[-1] == xs[-2] == xs[-3] == pytest.approx(0.18, abs=1e-9)
            assert up.odom_x_m == pytest.approx(truth.x_m, abs=0.02)  # odometry: close, not exact

            # Garbage, a frame of another run and a replay: counted, ignored, the robot lives on.
            session.put(keys.cmd(RUN, "r0"), b"\x93garbage")
            other = Stamper("elsewhere", "edge", boot=1)
            side.cmd_pub.put(encode(_cmd(other, 13, 0.2, 0.0)))
            replay = Command(h=Header(v=SCHEMA_VERSION, run=RUN, sender="edge", boot=1, tick=1, seq=1), robot_id="r0",
                             lv_mps=0.2, av_radps=0.0, ap_id="ap1", for_tick=13)  # fmt: skip
            side.cmd_pub.put(encode(replay))
            truth, _ = side.tick(13)
            assert truth.x_m == xs[-1] and truth.stopped_by_watchdog
            side.command(14, 0.0, 1.0, ap="ap1")
            truth, _ = side.tick(14)
            assert not truth.stopped_by_watchdog and truth.yaw_rad == pytest.approx(0.1, abs=1e-9)
            assert truth.ap_id == "ap1"
            # Clock(acks="edge"): truth and uplink, no ack (the edge's ack speaks for the robot)
            for t in (15, 16):
                truth, up = side.tick(t, acks="edge")
                assert truth.h.tick == up.h.tick == t
            time.sleep(0.1)
            assert side.acks.try_recv() is None

            side.stop_clock(17)
            assert robot.wait(timeout=10) == 0
        finally:
            side.close()
    out = robot.stdout.read()
    assert "clock_stop True" in out
    assert "'malformed_cmd': 1" in out and "'cmd_foreign_run': 1" in out and "'cmd_stale_seq': 1" in out


def test_sigterm_stops_the_robot_cleanly(children, router):
    robot = _robot(children, router)
    robot.send_signal(signal.SIGTERM)
    assert robot.wait(timeout=30) == 0  # exit 0 on SIGTERM; the timeout only guards a hang
    assert "robot r0 stopped" in robot.stdout.read()


def test_paced_robot_never_imports_torch(router):
    code = (
        "import sys; from robot_agent.__main__ import main; "
        f"rc = main(['--scenario', 's2', '--robot', 'r0', '--run', '{RUN}p', '--connect', '{router}', "
        "'--rtf', '2', '--max-ticks', '5', '--world-timeout', '0.2']); "
        "print('TORCH', 'torch' in sys.modules, 'RC', rc)"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert "TORCH False RC 0" in res.stdout, res.stdout + res.stderr
    assert "ticks 5" in res.stdout


def test_bad_arguments_are_named_and_exit_2(capsys):
    from robot_agent.__main__ import main

    # Refused before any session or signal handler exists, so they can run in this process.
    assert main(["--scenario", S2, "--robot", "r9", "--run", RUN]) == 2
    assert "no robot 'r9'" in capsys.readouterr().err
    assert main(["--scenario", "nope", "--robot", "r0"]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["--scenario", S2, "--robot", "r0", "--rtf", "-1"]) == 2
    assert "--rtf must be in (0, 1e4]" in capsys.readouterr().err
    # No router on this port: the cause is named, exit 2.
    res = subprocess.run(
        [sys.executable, "-m", "robot_agent", "--scenario", S2, "--robot", "r0", "--run", RUN,
         "--connect", f"tcp/127.0.0.1:{free_port()}"],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert res.returncode == 2 and "cannot open a zenoh session" in res.stderr


def _world_op(session, stamper: Stamper, op: str, oid: str, cx: float, cy: float) -> WorldOpReply:
    msg = WorldOp(h=stamper.header(0, "op"), op=op, obstacle_id=oid, cx_m=cx, cy_m=cy, w_m=0.2, h_m=0.2)
    for reply in session.get(keys.world_op(RUN), payload=encode(msg), timeout=5.0):
        if reply.ok is not None:
            return decode(WorldOpReply, reply.ok.payload.to_bytes())
    raise AssertionError("no reply from the world keeper")


def test_two_robots_see_each_other_and_follow_the_world_keeper(children, router):
    common = ("--scenario", "s2", "--run", RUN, "--connect", router, "--robots", "2")
    keeper = children.python("-m", "scenarios.world_keeper", *common)
    children.wait_for_line(keeper, "world keeper ready")
    with runtime.open_session(runtime.ZenohOptions(mode="client", connect=(router,))) as session:
        cli = Stamper(RUN, "cli", boot=1)
        assert _world_op(session, cli, "add", "X", 1.0, 0.0).ok  # before the robots start: late join
        robots = [children.python("-m", "robot_agent", *common, "--robot", rid) for rid in ("r0", "r1")]
        for proc, rid in zip(robots, ("r0", "r1"), strict=True):
            children.wait_for_line(proc, f"robot {rid} ready")
        sides = [ScriptedSide(session, rid) for rid in ("r0", "r1")]
        try:
            time.sleep(0.5)  # liveliness of each robot reaches the other
            r1_start = with_robot_count(load_scenario(S2), 2).robot("r1").start
            bearing = math.degrees(math.atan2(r1_start.y_m, r1_start.x_m)) % 360
            ray = round(bearing)
            for t in range(3):
                sides[0].clock_pub.put(encode(Clock(h=sides[0].clock.header(t, "clock"), dt_s=0.1)))
                ups = [_await_uplink(s, t) for s in sides]
                laser = ups[0].laser_m()
                assert laser[0] == pytest.approx(0.9, abs=0.05)  # box X from the keeper, 0.9 m ahead
                expect = math.hypot(r1_start.x_m, r1_start.y_m) - 0.105  # r1 as a circle
                assert laser[ray] == pytest.approx(expect, abs=0.06)
            assert _world_op(session, cli, "move", "X", 1.5, 0.0).ok
            time.sleep(0.3)
            sides[0].clock_pub.put(encode(Clock(h=sides[0].clock.header(3, "clock"), dt_s=0.1)))
            assert _await_uplink(sides[0], 3).laser_m()[0] == pytest.approx(1.4, abs=0.05)
            _await_uplink(sides[1], 3)
            sides[0].stop_clock(4)
            assert [p.wait(timeout=10) for p in robots] == [0, 0]
        finally:
            for s in sides:
                s.close()
    out = robots[0].stdout.read()
    assert "peer_truth_late" not in out, out


def _await_uplink(side: ScriptedSide, t: int, timeout_s: float = 10.0) -> Uplink:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        s = side.uplink.try_recv()
        if s is not None:
            up = decode(Uplink, s.payload.to_bytes(), robot_id=side.rid)
            if up.h.tick == t:
                return up
        time.sleep(0.002)
    raise AssertionError(f"no uplink from {side.rid} for tick {t}")
