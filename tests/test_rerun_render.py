"""A recording of a short S2 run, rendered by the headless Rerun viewer (Mesa software Vulkan) into
PNGs: the map shows the robot, its laser hits, true and twin obstacles; the SNR plot has lines.
Skips, saying why, where no Vulkan driver is installed (.ci/run installs mesa-vulkan-drivers)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proto.messages import (
    Clock,
    Command,
    EdgeEvent,
    LinkBatch,
    LinkEntry,
    Obstacle,
    RobotTruth,
    Uplink,
    WorldLayout,
    float32_bin,
)
from proto.stamp import Stamper
from scenarios.rerun.blueprint import default_blueprint
from scenarios.rerun.logger import VizLogger
from scenarios.rerun.recording import new_recording, read_rrd
from scenarios.rerun.render import render_recording, view_png, vulkan_driver_missing
from scenarios.rerun.scene import AP_RGB, LASER_RGB, ROBOT_PALETTE, TRUTH_RGB, TWIN_RGB, SceneInfo
from twin.geometry import scene_segments
from twin.replay import RadioTwin
from twin.scenario import Box, load_scenario
from twin.sensors import SensorRig, scan

RUN = "render"
TICKS = 60


def demo_recording(path) -> None:
    """What the sink would record of S2: r0 drives an arc to its target through real laser and
    camera frames; the APs report the replayed mean SNR; shelf A moves at tick 30, the twin
    follows at tick 32 and the trigger fires."""
    sc = load_scenario("s2")
    scene = SceneInfo.from_scenario(sc)
    rec = new_recording(RUN)
    rec.save(str(path), default_blueprint=default_blueprint(scene))
    lg = VizLogger(rec, scene)
    radio = RadioTwin(sc)
    lg.log_scene((radio.xs_m, radio.ys_m, radio.mean_map_db), sc.rf.outage_db)
    st = {s: Stamper(RUN, s, boot=1) for s in ("clock", "r0", "ap1", "ap2", "edge", "world")}
    rig = SensorRig(sc.robot_model.camera_columns)
    initial = [Obstacle(id=b.id, cx_m=b.cx_m, cy_m=b.cy_m, w_m=b.w_m, h_m=b.h_m) for b in sc.obstacles]
    boxes = list(initial)
    for t in range(1, TICKS + 1):
        if t == 30:
            boxes[0] = Obstacle(id="A", cx_m=-0.9, cy_m=0.9, w_m=0.56, h_m=0.77)
            lg.log(WorldLayout(h=st["world"].header(t), revision=1, obstacles=boxes, cause="move A"))
        u = t / TICKS
        x, y = -1.8 + 3.6 * u, 0.6 * math.sin(math.pi * u)
        yaw = math.atan2(0.6 * math.pi * math.cos(math.pi * u), 3.6)
        lg.log(Clock(h=st["clock"].header(t), dt_s=sc.dt_s))
        lg.log(
            RobotTruth(
                h=st["r0"].header(t, "truth"),
                robot_id="r0",
                x_m=x,
                y_m=y,
                yaw_rad=yaw,
                lv_mps=0.2,
                av_radps=0.0,
                collided=False,
                reached=t == TICKS,
                ap_id="ap1" if u < 0.5 else "ap2",
            )
        )
        segs = scene_segments(sc.map.all_walls(), [Box(o.id, o.cx_m, o.cy_m, o.w_m, o.h_m) for o in boxes])
        laser, camera = scan(x, y, yaw, segs, None, rig)
        lg.log(
            Uplink(
                h=st["r0"].header(t, "uplink"),
                robot_id="r0",
                odom_x_m=x,
                odom_y_m=y,
                odom_yaw_rad=yaw,
                lv_mps=0.2,
                av_radps=0.0,
                imu_wz_radps=0.0,
                imu_ax_mps2=0.0,
                laser_n=laser.size,
                laser=float32_bin(laser),
                camera_n=camera.size,
                camera=float32_bin(camera),
            )
        )
        snr = radio.mean_snr_db(x, y)
        for k, aid in enumerate(("ap1", "ap2")):
            assoc = (aid == "ap1") == (u < 0.5)
            entry = LinkEntry(
                robot_id="r0",
                snr_db=float(snr[k]),
                associated=assoc,
                outage=assoc and snr[k] < sc.rf.outage_db,
                in_handover=assoc and t == 31,
                until_tick=t,
            )
            lg.log(LinkBatch(h=st[aid].header(t, "links"), ap_id=aid, links=[entry]))
        if t == 30:  # the edge switches the robot to ap2
            cmd = Command(h=st["edge"].header(t, "cmd"), robot_id="r0", lv_mps=0.2, av_radps=0.0, ap_id="ap2",
                          for_tick=t + 1)  # fmt: skip
            lg.log(cmd)
        seen = boxes if t >= 32 else initial  # the twin catches up two ticks after the move
        twin_boxes = [
            Obstacle(id=f"t{o.id}", cx_m=o.cx_m + 0.04, cy_m=o.cy_m - 0.03, w_m=o.w_m * 0.9, h_m=o.h_m * 0.9)
            for o in seen
        ]
        lg.log(EdgeEvent(h=st["edge"].header(t, "event"), kind="twin_instance", obstacles=twin_boxes))
        sim = 0.55 if t == 32 else 0.97
        kind = "trigger" if t == 32 else "similarity"
        lg.log(EdgeEvent(h=st["edge"].header(t, "event"), kind=kind, similarity=sim))
        lg.log(
            EdgeEvent(
                h=st["edge"].header(t, "event"), kind="info", robot_id="r0", values={"reward": -1.0 + u}
            )
        )
    lg.finish()
    rec.flush()
    rec.disconnect()


def color_pixels(rgb: np.ndarray, color: tuple[int, int, int], tol: int = 40) -> int:
    return int((np.abs(rgb.astype(np.int32) - np.array(color)).max(axis=2) <= tol).sum())


def colourful_pixels(rgb: np.ndarray) -> int:
    """Pixels that are neither grey nor black: plot lines, robots, heat maps (the UI is grey)."""
    a = rgb.astype(np.int32)
    return int(((a.max(axis=2) - a.min(axis=2)) > 60).sum())


@pytest.mark.skipif(vulkan_driver_missing() is not None, reason=str(vulkan_driver_missing()))
def test_headless_viewer_draws_robot_obstacles_and_plots(tmp_path):
    from PIL import Image

    rrd = tmp_path / "demo.rrd"
    demo_recording(rrd)
    shots = render_recording(
        rrd, tmp_path / "demo.png", tick=TICKS, views=("map", "SNR per AP (dB)", "similarity and trigger")
    )
    full = np.asarray(Image.open(shots[""]).convert("RGB"))
    assert full.shape[0] >= 600 and full.shape[1] >= 1000, full.shape
    assert full.std() > 10, "the screenshot is blank"
    assert colourful_pixels(full) > 2000

    m = np.asarray(Image.open(shots["map"]).convert("RGB"))
    assert color_pixels(m, ROBOT_PALETTE[0]) > 40, "robot r0 not drawn"
    assert color_pixels(m, TWIN_RGB) > 40, "twin boxes not drawn"
    assert color_pixels(m, TRUTH_RGB, tol=20) > 40, "true obstacles not drawn"
    assert color_pixels(m, LASER_RGB) > 20, "laser hits not drawn"
    assert color_pixels(m, AP_RGB) > 20, "APs not drawn"

    for name in ("SNR per AP (dB)", "similarity and trigger"):
        plot = np.asarray(Image.open(shots[name]).convert("RGB"))
        assert colourful_pixels(plot) > 150, f"no series drawn in {name!r}"


@pytest.mark.skipif(vulkan_driver_missing() is not None, reason=str(vulkan_driver_missing()))
def test_demo_run_recording_renders(children, tmp_path):
    """The demo path end to end: `darwin up` (go-to-target controller, no policy file needed) with
    the sink recording, then the headless viewer on that recording."""
    from PIL import Image

    from tests.helpers import free_port

    rrd = tmp_path / "demo.rrd"
    up = children.python(
        "-m", "scenarios.cli", "up", "s2", "--steps", "60", "--policy", "none", "--record", str(rrd),
        "--listen", f"tcp/127.0.0.1:{free_port()}", "--log-dir", str(tmp_path / "logs"), "--run-id", "rdemo",
    )  # fmt: skip
    assert up.wait(timeout=120) == 0, up.stdout.read() + up.stderr.read()
    rows = read_rrd(rrd)
    ticks = sorted(t for t in rows["world/robots/r0/pose"].ticks if t is not None)
    assert len(ticks) >= 50 and ticks == sorted(set(ticks)), ticks[:5]
    assert any(p.startswith("world/obstacles/twin/") for p in rows), "no twin boxes recorded"
    assert {"links/r0/snr/ap1", "links/r0/snr/ap2", "edge/similarity", "edge/reward/r0"} <= set(rows)
    # The command-line way (docs/rerun.md): the whole viewer and one PNG per view.
    render = children.python("-m", "scenarios.rerun_sink", "--render", str(rrd), str(tmp_path / "demo.png"))
    assert render.wait(timeout=120) == 0, render.stderr.read()
    printed = render.stdout.read()
    shots = {name: view_png(tmp_path / "demo.png", name) for name in ("map", "SNR per AP (dB)")}
    assert shots["SNR per AP (dB)"].name == "demo.snr_per_ap_db.png"
    assert all(f"rendered {p}" in printed for p in shots.values()), printed
    m = np.asarray(Image.open(shots["map"]).convert("RGB"))
    assert color_pixels(m, ROBOT_PALETTE[0]) > 40, "robot r0 not drawn"
    assert color_pixels(m, TWIN_RGB) > 40, "twin boxes not drawn"
    assert color_pixels(m, TRUTH_RGB, tol=20) > 40, "true obstacles not drawn"
    plot = np.asarray(Image.open(shots["SNR per AP (dB)"]).convert("RGB"))
    assert colourful_pixels(plot) > 150, "no SNR series drawn"
