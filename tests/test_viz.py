"""Rerun logging: real proto messages through scenarios.rerun into an .rrd, read back with RrdReader; and
the sink process over Zenoh with a router, stopped by SIGTERM."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time

import msgspec
import numpy as np
import pytest

from proto import keys, runtime
from proto.codec import encode
from proto.messages import (
    Clock,
    Command,
    EdgeEvent,
    LinkBatch,
    LinkEntry,
    Obstacle,
    RobotTruth,
    StepReward,
    Uplink,
    WorldLayout,
    float32_bin,
)
from proto.stamp import Stamper
from scenarios.rerun.blueprint import default_blueprint
from scenarios.rerun.logger import VizLogger
from scenarios.rerun.paths import APP_ID, obstacle_path, robot_path
from scenarios.rerun.recording import RrdRows, new_recording, read_rrd
from scenarios.rerun.scene import ApInfo, SceneInfo, log_heatmaps, snr_rgb
from tests.helpers import free_port
from twin.replay import RadioTwin
from twin.scenario import load_scenario, with_robot_count

RUN = "vt"


def truth(st: Stamper, tick: int, x_m: float, **kw) -> RobotTruth:
    base = dict(
        robot_id="r0", x_m=x_m, y_m=0.25, yaw_rad=0.0, lv_mps=0.2, av_radps=0.0,
        collided=False, reached=False, ap_id="ap1",
    )  # fmt: skip
    base.update(kw)
    return RobotTruth(h=st.header(tick, "truth"), **base)


def link(
    st: Stamper, tick: int, snr_db: float, outage: bool, ap_id: str = "ap1", associated: bool | None = None
) -> LinkBatch:
    entry = LinkEntry(
        robot_id="r0", snr_db=snr_db, associated=ap_id == "ap1" if associated is None else associated,
        outage=outage, in_handover=False,
        until_tick=tick,
    )  # fmt: skip
    return LinkBatch(h=st.header(tick, "links"), ap_id=ap_id, links=[entry])


def uplink(st: Stamper, tick: int, ranges: np.ndarray, depth: np.ndarray) -> Uplink:
    return Uplink(
        h=st.header(tick, "uplink"), robot_id="r0", odom_x_m=1.0, odom_y_m=0.5, odom_yaw_rad=0.0,
        lv_mps=0.0, av_radps=0.0, imu_wz_radps=0.0, imu_ax_mps2=0.0,
        laser_n=ranges.size, laser=float32_bin(ranges), camera_n=depth.size, camera=float32_bin(depth),
    )  # fmt: skip


def twin_event(st: Stamper, tick: int, boxes: list[Obstacle]) -> EdgeEvent:
    return EdgeEvent(h=st.header(tick, "event"), kind="twin_instance", obstacles=boxes)


def texts(rows: dict[str, RrdRows], path: str) -> list[str]:
    return [t for row in rows[path].values["TextLog:text"] if row for t in row]


@pytest.fixture(scope="module")
def s2():
    return load_scenario("s2")


@pytest.fixture(scope="module")
def recording(s2, tmp_path_factory):
    """Five ticks of one robot: moving along x, link outage at tick 3, twin boxes at 2 and 4, a
    collision at 4, target reached at 5; the layout moves obstacle A at tick 4."""
    path = tmp_path_factory.mktemp("viz") / "run.rrd"
    scene = SceneInfo.from_scenario(s2)
    rec = new_recording(RUN)
    rec.save(str(path), default_blueprint=default_blueprint(scene))
    lg = VizLogger(rec, scene)
    radio = RadioTwin(s2)
    lg.log_scene((radio.xs_m, radio.ys_m, radio.mean_map_db), s2.rf.outage_db)
    st = {s: Stamper(RUN, s, boot=1) for s in ("clock", "r0", "ap1", "ap2", "edge", "world")}
    ranges = np.full(360, 3.5)
    ranges[0], ranges[90], ranges[200] = 1.0, 2.0, 0.5  # three hits, the rest at the cap
    depth = np.full(1920, 100.0)
    depth[960] = 2.0  # one column just right of the optical axis hits at 2 m
    box_b = Obstacle(id="B", cx_m=0.5, cy_m=-0.5, w_m=0.4, h_m=0.3)
    box_c = Obstacle(id="C", cx_m=-0.5, cy_m=0.7, w_m=0.2, h_m=0.2)
    for t in range(1, 6):
        lg.log(Clock(h=st["clock"].header(t), dt_s=0.1))
        lg.log(
            truth(
                st["r0"],
                t,
                0.1 * t,
                collided=t == 4,
                reached=t == 5,
                ap_id="ap1" if t < 4 else "ap2",
                stopped_by_watchdog=t in (2, 3),
            )  # fmt: skip
        )
        # the radio is on ap1 until tick 3, on ap2 from 4 (the truth's ap_id; each AP echoes it)
        lg.log(link(st["ap1"], t, 20.0 - t, outage=t == 3, associated=t < 4))
        lg.log(link(st["ap2"], t, 5.0 + t, outage=False, ap_id="ap2", associated=t >= 4))
        lg.log(uplink(st["r0"], t, ranges if t < 5 else np.full(360, 3.5), depth))
    lg.log(
        Command(
            h=st["edge"].header(2, "cmd"), robot_id="r0", lv_mps=0.2, av_radps=-0.1, ap_id="ap2", for_tick=3
        )
    )
    lg.log(twin_event(st["edge"], 2, [box_b, box_c]))
    lg.log(twin_event(st["edge"], 4, [box_b]))  # C is gone from the twin
    moved = Obstacle(id="A", cx_m=-1.0, cy_m=1.0, w_m=0.56, h_m=0.77)
    lg.log(WorldLayout(h=st["world"].header(4), revision=1, obstacles=[moved], cause="move A"))
    lg.log(EdgeEvent(h=st["edge"].header(4, "event"), kind="similarity", similarity=0.6))
    lg.log(EdgeEvent(h=st["edge"].header(4, "event"), kind="trigger", similarity=0.6, text="retrain"))
    # the edge's step reward of tick 5 rides in its command for tick 6 (Command.reward)
    terms = dict(progress=42.0, arrival=100.0, obstacle=-80.0, laser=-60.0, linear=-2.0, angular=0.0)
    reward = StepReward(tick=5, **terms, omega=0.5, phi=0.0, network=0.5, total=sum(terms.values()) + 0.5)
    lg.log(
        Command(
            h=st["edge"].header(5, "cmd"), robot_id="r0", lv_mps=0.0, av_radps=0.0, ap_id="ap2", for_tick=6,
            reward=reward,
        )
    )  # fmt: skip
    for t in (3, 3):
        lg.log(EdgeEvent(h=st["edge"].header(t, "event"), kind="frame_dropped", robot_id="r0", text="outage"))
    lg.log_error("malformed frame on darwin/vt/robot/r0/truth: test", tick=5)
    lg.finish()
    rec.flush()
    rec.disconnect()
    return read_rrd(path), lg, radio


def test_pose_at_each_tick_is_the_truth(recording):
    rows, _, _ = recording
    pose = rows["world/robots/r0/pose"]
    for t in range(1, 6):
        assert pose.at(t, "Points2D:positions") == [pytest.approx([0.1 * t, 0.25], abs=1e-6)]
    assert pose.at(4, "Points2D:colors") != pose.at(3, "Points2D:colors")  # collision drawn red
    heading = pose.at(1, "Arrows2D:vectors")[0]
    assert heading[1] == pytest.approx(0.0) and heading[0] > 0  # yaw 0 points along +x


def test_link_outage_flag_and_snr_per_ap(recording):
    rows, lg, _ = recording
    assert rows["links/r0/outage"].series() == {1: 0.0, 2: 0.0, 3: 1.0, 4: 0.0, 5: 0.0}
    assert rows["links/r0/snr/ap1"].series() == pytest.approx({t: 20.0 - t for t in range(1, 6)})
    assert rows["links/r0/snr/ap2"].series() == pytest.approx({t: 5.0 + t for t in range(1, 6)})
    # the association is the radio's, from its APs' entries: ap1 (1) to tick 3, ap2 (2) from 4,
    # although the edge asked for ap2 in its command of tick 2
    assert rows["links/r0/assoc"].series() == {1: 1.0, 2: 1.0, 3: 1.0, 4: 2.0, 5: 2.0}
    assert rows["links/r0/cmd"].at(2, "Scalars:scalars") == pytest.approx([0.2, -0.1])
    # The gate's drops are a running count per robot, not 1 text line per frame.
    assert rows["links/r0/dropped"].values["Scalars:scalars"] == [[1.0], [2.0]]
    assert not any("frame_dropped" in t for t in texts(rows, "log/events"))
    # Table 5 outage ratio: 1 of the 5 associated link-ticks was in outage.
    assert rows["stats/outage_ratio"].series()[5] == pytest.approx(1 / 5)
    assert lg.stats.outage_links == 1 and lg.stats.assoc_links == 5


def test_twin_boxes_next_to_truth_and_removed_boxes_cleared(recording):
    rows, _, _ = recording
    b = rows["world/obstacles/twin/B"]
    assert b.at(2, "Boxes2D:centers") == [pytest.approx([0.5, -0.5])]
    assert b.at(2, "Boxes2D:half_sizes") == [pytest.approx([0.2, 0.15])]
    assert b.ticks == [2]  # the same geometry again at tick 4 is not logged again
    c = rows["world/obstacles/twin/C"]
    assert c.at(4, "Clear:is_recursive") == [False]  # C vanished from the twin instance at tick 4
    a = rows["world/obstacles/truth/A"]
    assert a.at(0, "Boxes2D:centers") == [pytest.approx([-1.5, 1.0])]  # scenario layout
    assert a.at(4, "Boxes2D:centers") == [pytest.approx([-1.0, 1.0])]  # revision 1 moved it
    assert rows["world/obstacles/truth/D"].at(4, "Clear:is_recursive") == [False]
    assert any("layout revision 1 (move A)" in t for t in texts(rows, "log/world"))


def test_laser_hits_drop_the_range_cap_and_sit_in_the_world(recording):
    rows, _, _ = recording
    pts = np.array(rows["world/robots/r0/laser"].at(1, "Points2D:positions"))
    # Odometry pose (1.0, 0.5, yaw 0): ray k at k degrees CCW; only the three hits are drawn.
    a200 = math.radians(200)
    expected = [[2.0, 0.5], [1.0, 2.5], [1.0 + 0.5 * math.cos(a200), 0.5 + 0.5 * math.sin(a200)]]
    assert pts.shape == (3, 2)
    np.testing.assert_allclose(pts, expected, atol=1e-5)
    assert rows["world/robots/r0/laser"].at(5, "Points2D:positions") == []  # no hit: old hits cleared
    cam = np.array(rows["world/robots/r0/camera"].at(1, "Points2D:positions"))
    assert cam.shape == (1, 2)
    assert cam[0, 0] == pytest.approx(3.0, abs=1e-6)  # z-depth 2 m along +x from x = 1
    assert -0.01 < cam[0, 1] - 0.5 < 0.0  # column 960 is just right of the axis: y a bit lower


def test_edge_series_text_log_and_fleet_stats(recording):
    rows, lg, _ = recording
    assert rows["edge/similarity"].series() == {4: pytest.approx(0.6)}
    assert rows["edge/trigger"].series() == {4: 1.0}  # similarity event logs 0, the trigger 1 after
    assert rows["edge/reward/r0"].series() == {5: 0.5}
    # the terms as one multi-series entity, in paths.REWARD_TERMS order
    assert rows["edge/reward_terms/r0"].at(5, "Scalars:scalars") == [
        42.0,
        100.0,
        -80.0,
        -60.0,
        -2.0,
        0.0,
        0.5,
    ]
    assert rows["stats/avg_reward"].series()[5] == 0.5  # the arrival step's reward ends the trial
    assert rows["edge/steps/r0"].series() == {5: 5.0}  # truths at ticks 1..5, reached at 5
    assert rows["stats/collisions"].series()[5] == 1.0
    assert rows["stats/avg_steps"].series()[5] == 5.0
    assert rows["stats/share/ap1"].series()[5] == pytest.approx(3 / 5)
    assert rows["stats/share/ap2"].series()[5] == pytest.approx(2 / 5)
    assert rows["stats/handovers_per_trial"].series()[5] == 1.0
    # Statistics are logged once per tick, when the next tick begins (and at finish()).
    assert sorted(rows["stats/collisions"].series()) == [1, 2, 3, 4, 5]
    events = texts(rows, "log/events")
    assert any(e.startswith("trigger: similarity 0.600: retrain") for e in events)
    assert any("collision at tick 4" in e for e in events)
    assert [e for e in events if "watchdog" in e] == ["r0: stopped by its watchdog at tick 2"]
    assert any("reached its target in 5 steps" in e for e in events)
    errors = rows["log/errors"]
    assert errors.at(5, "TextLog:text") == ["malformed frame on darwin/vt/robot/r0/truth: test"]
    assert errors.at(5, "TextLog:level") == ["ERROR"]


def test_static_scene_and_heat_maps(recording, s2):
    rows, _, radio = recording
    walls = rows["world/map"]
    assert walls.ticks == [None]  # static
    assert walls.values["LineStrips2D:strips"][0][0][0] == pytest.approx([-2.5, -1.5])
    assert rows["world/aps/ap1"].values["Points2D:positions"][0] == [pytest.approx([-2.5, 0.0])]
    nx, ny = radio.xs_m.size, radio.ys_m.size
    outage_db = s2.rf.outage_db
    for k, ap in enumerate(("ap1", "ap2")):
        heat = rows[f"world/aps/{ap}/snr_map"]
        assert heat.ticks == [None]  # static
        fmt = heat.values["Image:format"][0][0]
        assert (fmt["width"], fmt["height"]) == (nx, ny)
        img = np.array(heat.values["Image:buffer"][0][0], dtype=np.uint8).reshape(ny, nx, 3)
        # Pixel (row iy, column ix) is grid point (xs[ix], ys[iy]): its mean SNR's colour, a third
        # as bright in outage (Eq. 12); the transform puts pixel centres on the grid in metres.
        mean = radio.mean_map_db[k]
        for ix, iy in ((0, 0), (nx - 1, ny - 1), (3, 5), (8, 1)):
            want = snr_rgb(mean[ix, iy])
            if mean[ix, iy] < outage_db:
                want = want // 3
            assert img[iy, ix].tolist() == want.tolist(), (ap, ix, iy)
        assert heat.values["Transform3D:scale"][0][0] == pytest.approx([0.5, 0.5, 1.0])
        t = heat.values["Transform3D:translation"][0][0]
        assert t[:2] == pytest.approx([radio.xs_m[0] - 0.25, radio.ys_m[0] - 0.25])
    assert (radio.mean_map_db < outage_db).any() and (radio.mean_map_db >= outage_db).any()
    target = rows["world/robots/r0/target"].at(0, "Points2D:positions")
    assert target == [pytest.approx([2.0, 0.0])]


def test_bad_inputs_raise_errors_naming_the_cause(s2):
    with pytest.raises(ValueError, match="robot part 'lidar'"):
        robot_path("r0", "lidar")
    with pytest.raises(ValueError, match="obstacle source"):
        obstacle_path("guess", "A")
    with pytest.raises(ValueError, match="bounds_m"):
        SceneInfo("x", (1.0, 0.0, 0.0, 1.0), (), (), (), ())
    with pytest.raises(ValueError, match="duplicate AP ids"):
        SceneInfo("x", (0.0, 1.0, 0.0, 1.0), (), (ApInfo("a", 0, 0), ApInfo("a", 1, 1)), (), ())
    rec = new_recording("bad")  # buffered, never saved
    with pytest.raises(ValueError, match="heat map shape"):
        log_heatmaps(rec, ["ap1", "ap2"], np.arange(3.0), np.arange(2.0), np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        log_heatmaps(rec, ["ap1"], np.arange(2.0), np.arange(2.0), np.full((1, 2, 2), np.nan))
    # Unknown message types are counted, not logged, and do not raise.
    lg = VizLogger(rec, SceneInfo.from_scenario(s2))
    lg.log(msgspec.Struct())
    assert lg.counts == {"Struct": 1}


def test_blueprint_for_sixteen_robots_names_every_view():
    sc = with_robot_count(load_scenario("warehouse"), 16)
    scene = SceneInfo.from_scenario(sc)
    assert len(scene.robots) == 16
    bp = default_blueprint(scene)
    names = []

    def walk(node):
        names.append(getattr(node, "name", None))
        for child in getattr(node, "contents", None) or []:
            walk(child)

    walk(bp.root_container)
    assert {"map", "SNR per AP (dB)", "edge events and errors"} <= set(names)
    assert {f"SNR {a.id}" for a in sc.aps} <= set(names) and len(sc.aps) == 8
    assert new_recording("a").get_recording_id() == new_recording("a").get_recording_id()


# -- the sink process ---------------------------------------------------------------------------


def wait_for_stderr(proc, needle: str, count: int, timeout_s: float) -> str:
    """Read a child's stderr (raw fd: select and a buffered reader do not mix) until `needle` was
    seen `count` times; returns what was read."""
    import select

    fd, text = proc.stderr.fileno(), ""
    deadline = time.monotonic() + timeout_s
    while text.count(needle) < count:
        left = deadline - time.monotonic()
        assert left > 0, f"saw {needle!r} {text.count(needle)} of {count} times: {text}"
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            chunk = os.read(fd, 65536)
            assert chunk or proc.poll() is None, f"child exited: {text}"
            text += chunk.decode(errors="replace")
    return text


def test_sink_records_frames_over_zenoh_and_flushes_on_sigterm(children, tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "sink.rrd"
    router = children.python("-m", "scenarios.cli", "router", "--listen", endpoint)
    children.wait_for_line(router, "router ready")
    sink = children.python(
        "-m", "scenarios.rerun_sink", "--scenario", "s2", "--run", RUN, "--connect", endpoint,
        "--record", str(out), "--no-heatmap",
    )  # fmt: skip
    children.wait_for_line(sink, "sink ready")
    opts = runtime.ZenohOptions(mode="client", connect=(endpoint,))
    st = {s: Stamper(RUN, s, boot=7) for s in ("r0", "ap1", "edge", "clock")}
    with runtime.open_session(opts) as session:
        pubs = {
            k: session.declare_publisher(k)
            for k in (
                keys.clock(RUN),
                keys.truth(RUN, "r0"),
                keys.links(RUN, "ap1"),
                keys.edge_event(RUN),
            )
        }
        deadline = time.monotonic() + 15
        while not all(p.matching_status.matching for p in pubs.values()):  # the sink's subscriptions
            assert time.monotonic() < deadline, "the sink's subscriptions never reached the router"
            time.sleep(0.05)
        for t in range(1, 4):
            pubs[keys.clock(RUN)].put(encode(Clock(h=st["clock"].header(t), dt_s=0.1)))
            pubs[keys.truth(RUN, "r0")].put(encode(truth(st["r0"], t, 0.1 * t)))
            pubs[keys.links(RUN, "ap1")].put(encode(link(st["ap1"], t, 12.0, outage=t == 2)))
        box = Obstacle(id="T1", cx_m=0.3, cy_m=0.3, w_m=0.2, h_m=0.2)
        pubs[keys.edge_event(RUN)].put(encode(twin_event(st["edge"], 3, [box])))
        pubs[keys.truth(RUN, "r0")].put(b"\x93not a message")  # malformed: counted, not fatal
        wrong = truth(Stamper(RUN, "r1", boot=1), 3, 0.0, robot_id="r1")
        pubs[keys.truth(RUN, "r0")].put(encode(wrong))  # payload names another robot
        # The sink warns on stderr for each malformed frame: both seen = every frame has arrived.
        warned = wait_for_stderr(sink, "malformed frame on", count=2, timeout_s=15)
        for p in pubs.values():
            p.undeclare()
    assert "payload names 'r1'" in warned
    sink.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    try:
        rc = sink.wait(timeout=20)
    except subprocess.TimeoutExpired:
        sink.kill()
        raise AssertionError(f"the sink did not stop within 20 s of SIGTERM: {sink.stderr.read()}") from None
    assert rc == 0, sink.stderr.read()
    print(f"sink stopped {time.monotonic() - t0:.2f} s after SIGTERM")
    stdout = sink.stdout.read()
    assert "sink stopped" in stdout and "malformed 2" in stdout, stdout
    rows = read_rrd(out)
    pose = rows["world/robots/r0/pose"]
    assert sorted(t for t in pose.ticks if t) == [1, 2, 3]
    assert pose.at(2, "Points2D:positions") == [pytest.approx([0.2, 0.25])]
    assert rows["links/r0/outage"].series() == {1: 0.0, 2: 1.0, 3: 0.0}
    assert rows["world/obstacles/twin/T1"].at(3, "Boxes2D:centers") == [pytest.approx([0.3, 0.3])]
    errors = texts(rows, "log/errors")
    assert len(errors) == 2 and all("darwin/vt/robot/r0/truth" in e for e in errors)
    assert any("payload names 'r1'" in e for e in errors)
    assert "world/map" in rows and "world/aps/ap2" in rows
    # One recording per run (application id fixed, recording id from the run id), with the
    # default blueprint stored next to it.
    from rerun.chunk import RrdReader

    reader = RrdReader(out)
    (recording,) = reader.recordings()
    assert recording.application_id == APP_ID
    assert recording.recording_id == new_recording(RUN).get_recording_id()
    assert reader.blueprints(), "no blueprint in the .rrd"


def test_headless_sink_serves_grpc_on_loopback_only(children, tmp_path):
    import psutil

    port, grpc = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = children.python("-m", "scenarios.cli", "router", "--listen", endpoint)
    children.wait_for_line(router, "router ready")
    sink = children.python(
        "-m", "scenarios.rerun_sink", "--run", RUN, "--connect", endpoint, "--headless",
        "--grpc-port", str(grpc), "--no-heatmap",
    )  # fmt: skip
    children.wait_for_line(sink, "sink ready")
    listening = [
        c.laddr
        for c in psutil.Process(sink.pid).net_connections(kind="tcp")
        if c.status == psutil.CONN_LISTEN
    ]
    assert (("127.0.0.1", grpc)) in [(a.ip, a.port) for a in listening], listening
    assert all(a.ip == "127.0.0.1" for a in listening), f"the sink listens beyond loopback: {listening}"
    sink.send_signal(signal.SIGTERM)
    assert sink.wait(timeout=10) == 0, sink.stderr.read()


def test_two_headless_sinks_at_once_each_take_a_free_port(children):
    """No fixed port: two runs' sinks on one host both serve (the second used to die on 9876)."""
    import re

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = children.python("-m", "scenarios.cli", "router", "--listen", endpoint)
    children.wait_for_line(router, "router ready")
    sinks, ports = [], []
    for run in ("runA", "runB"):
        sink = children.python(
            "-m", "scenarios.rerun_sink", "--run", run, "--connect", endpoint, "--headless", "--no-heatmap",
        )  # fmt: skip
        line = children.wait_for_line(sink, "sink ready")
        ports.append(int(re.search(r"127\.0\.0\.1:(\d+)/proxy", line).group(1)))
        sinks.append(sink)
    assert ports[0] != ports[1]
    for sink in sinks:
        assert sink.poll() is None, "a sink died"
        sink.send_signal(signal.SIGTERM)
        assert sink.wait(timeout=10) == 0, sink.stderr.read()


def test_sink_refuses_bad_arguments_with_clear_errors(children):
    port = free_port()  # nobody listens there: a client fails fast and says why
    no_display = {
        k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")
    }
    cases = [  # (argv, env, exit code, what stderr must say); started together, they run in parallel
        (["--run", RUN, "--scenario", "s2"], None, 2, "--record OUT.rrd, --viewer, --headless"),
        (["--scenario", "nosuch", "--record", "/tmp/g_unused.rrd"], None, 2, "nosuch"),
        (["--record", "out.txt"], None, 2, "must end in .rrd"),
        (["--record", "/tmp/g_unused.rrd", "--connect", f"tcp/127.0.0.1:{port}"], None, 1, "cannot reach the zenoh router"),
        (["--viewer"], no_display, 2, "--viewer needs a display"),
    ]  # fmt: skip
    procs = [children.python("-m", "scenarios.rerun_sink", *argv, env=env) for argv, env, _, _ in cases]
    for proc, (argv, _, code, needle) in zip(procs, cases, strict=True):
        assert proc.wait(timeout=60) == code, (argv, proc.stderr.read())
        assert needle in proc.stderr.read(), argv


def test_recorder_counts_seq_gaps_and_malformed_frames(s2):
    import logging

    from scenarios.rerun.sink import Recorder

    rec = new_recording("gaps")  # buffered, never saved
    recorder = Recorder(VizLogger(rec, SceneInfo.from_scenario(s2)), logging.getLogger("test"))
    st = Stamper(RUN, "r0", boot=1)
    frames = [truth(st, t, 0.1 * t) for t in range(1, 6)]
    for f in frames[:2] + frames[4:]:  # seq 3 and 4 never arrive
        recorder.handle(keys.truth(RUN, "r0"), encode(f))
    restarted = Stamper(RUN, "r0", boot=2)  # a new boot starts its seq again: not a gap
    recorder.handle(keys.truth(RUN, "r0"), encode(truth(restarted, 6, 0.6)))
    world = Stamper(RUN, "world", boot=1)
    recorder.handle(keys.world(RUN), encode(WorldLayout(h=world.header(1), revision=0, obstacles=[])))
    for _ in range(3):  # the keeper's seq also counts its replies to others' queries: not a loss
        world.header(1)
    recorder.handle(keys.world(RUN), encode(WorldLayout(h=world.header(2), revision=0, obstacles=[])))
    recorder.handle("darwin/vt/nonsense", b"")
    recorder.handle(keys.truth(RUN, "r0"), b"")
    assert recorder.stats.missed == 2
    assert recorder.stats.frames == {"truth": 4, "world": 2}
    assert recorder.stats.malformed == 2
    assert "unknown darwin key" in recorder.stats.errors[0] and "empty frame" in recorder.stats.errors[1]
