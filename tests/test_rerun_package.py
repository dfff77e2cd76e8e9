"""The scenarios.rerun package, module by module: entity paths, sensor geometry, viewer helpers,
recording sinks, and the edge's step reward crossing the wire into what the sink logs."""

from __future__ import annotations

import logging
import math
import subprocess
import sys

import numpy as np
import pytest

from scenarios.rerun import columns, geometry, paths, recording, render, stats, viewer
from twin.scenario import load_scenario, with_robot_count


def test_entity_paths_follow_the_world_and_name_bad_parts():
    assert paths.robot_path("r3", "laser") == "world/robots/r3/laser"
    assert paths.link_path("r0", "snr", "ap2") == "links/r0/snr/ap2"
    assert paths.edge_path("reward_terms", "r1") == "edge/reward_terms/r1"
    assert paths.edge_path("similarity") == "edge/similarity"
    assert paths.stats_path("share", "ap1") == "stats/share/ap1"
    with pytest.raises(ValueError, match="needs an AP id"):
        paths.link_path("r0", "snr")
    with pytest.raises(ValueError, match="edge series 'rewards'"):
        paths.edge_path("rewards")
    with pytest.raises(ValueError, match="stats series 'steps'"):
        paths.stats_path("steps")


def test_laser_hits_and_camera_columns_land_in_world_metres():
    ranges = np.full(360, 3.5)
    ranges[90] = 1.0  # straight left of a robot facing +x
    pts = geometry.laser_points(1.0, 2.0, 0.0, ranges)
    np.testing.assert_allclose(pts, [[1.0, 3.0]], atol=1e-12)  # the 3.5 m cap is "no hit"
    pts = geometry.laser_points(0.0, 0.0, math.pi / 2, ranges)  # turned left: ray 90 points to -x
    np.testing.assert_allclose(pts, [[-1.0, 0.0]], atol=1e-12)
    idx, tans = geometry.camera_columns(1920)
    assert idx.size == geometry.CAMERA_MAX_POINTS and tans[0] > 0 > tans[-1]  # column 0 on the left
    depth = np.full(1920, 100.0)
    depth[idx[idx.size // 2]] = 2.0  # the column nearest the optical axis
    (pt,) = geometry.camera_points(0.0, 0.0, 0.0, depth)
    assert pt[0] == pytest.approx(2.0) and abs(pt[1]) < 0.01


def test_viewer_and_render_helpers_say_why_they_cannot_run(monkeypatch, tmp_path):
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    assert "--viewer needs a display" in viewer.display_missing()
    monkeypatch.setenv("DISPLAY", ":0")
    assert viewer.display_missing() is None
    assert viewer.rerun_binary().name == "rerun" and viewer.rerun_binary().is_file()
    assert render.view_png(tmp_path / "out.png", "SNR per AP (dB)") == tmp_path / "out.snr_per_ap_db.png"


def test_recording_sinks_and_one_recording_id_per_run(tmp_path):
    (file_sink,) = recording.build_sinks(tmp_path / "new" / "x.rrd")
    assert (tmp_path / "new").is_dir() and type(file_sink).__name__ == "FileSink"
    assert recording.build_sinks(None) == []
    a, b = recording.new_recording("runA"), recording.new_recording("runA")
    assert a.get_recording_id() == b.get_recording_id() != recording.new_recording("runB").get_recording_id()


def test_column_buffer_sends_each_entity_in_one_batch(tmp_path):
    buf = columns.ColumnBuffer(dt_s=0.1)
    assert not buf.due(100)  # nothing buffered
    for t in (3, 4, 5):
        buf.scalar("edge/similarity", t, 0.9 - 0.1 * t)
        buf.row("world/robots/r0/pose", t, np.array([[0.1 * t, 0.0]]), np.array([0xFF0000FF], np.uint32))
    assert buf.due(3 + columns.FLUSH_TICKS)  # a batch is full after FLUSH_TICKS ticks
    out = tmp_path / "cols.rrd"
    rec = recording.new_recording("cols")
    rec.save(str(out))
    buf.flush(rec)
    assert not buf.due(100)  # emptied
    rec.flush()
    rec.disconnect()
    rows = recording.read_rrd(out)
    assert rows["edge/similarity"].series() == pytest.approx({3: 0.6, 4: 0.5, 5: 0.4})
    assert rows["world/robots/r0/pose"].at(5, "Points2D:positions") == [pytest.approx([0.5, 0.0])]


def test_fleet_trials_count_the_finished_and_the_running():
    fs = stats.FleetStats(trials_done=3)
    assert fs.trials(robots_running=2) == 5
    assert stats.RobotTrack().reward_sum == 0.0


def test_the_edges_step_reward_crosses_the_wire_into_the_recording(tmp_path):
    """A real EdgeCore serves three ticks; its published frames are encoded and fed to the sink's
    Recorder, which logs each command's reward at the tick of the step it scores."""
    from edge.service import EdgeCore, EdgeSettings
    from proto.codec import encode
    from proto.messages import Command
    from scenarios.experiments.fig12 import world_frames
    from scenarios.rerun.blueprint import default_blueprint
    from scenarios.rerun.logger import VizLogger
    from scenarios.rerun.scene import SceneInfo
    from scenarios.rerun.sink import Recorder

    sc = with_robot_count(load_scenario("s2"), 2)
    core = EdgeCore(EdgeSettings(run="wire", scenario=sc, strategy="best"), policy=None, boot=1)
    out = tmp_path / "wire.rrd"
    scene = SceneInfo.from_scenario(sc)
    rec = recording.new_recording("wire")
    rec.save(str(out), default_blueprint=default_blueprint(scene))
    logger = VizLogger(rec, scene)
    recorder = Recorder(logger, logging.getLogger("test"))
    sent = []
    for t, (ups, links) in enumerate(world_frames(sc, "wire", 3)):
        for u in ups:
            core.on_uplink(u)
        for batch in links:
            core.on_links(batch)
        for key, msg in core.serve_tick(t).publish:
            recorder.handle(key, encode(msg))
            if isinstance(msg, Command) and msg.reward is not None:
                sent.append(msg)
    logger.finish()
    rec.flush()
    rec.disconnect()
    assert recorder.stats.malformed == 0, recorder.stats.errors
    assert len(sent) == 4  # two robots, ticks 1 and 2
    rows = recording.read_rrd(out)
    for cmd in sent:
        rid, r = cmd.robot_id, cmd.reward
        assert rows[f"edge/reward/{rid}"].series()[r.tick] == pytest.approx(r.total)
        terms = rows[f"edge/reward_terms/{rid}"].at(r.tick, "Scalars:scalars")
        assert terms == pytest.approx([getattr(r, t) for t in paths.REWARD_TERMS])


def test_the_sink_imports_no_edge_code():
    """The sink logs the reward the edge publishes; it computes none (no edge.* import)."""
    code = (
        "import sys, scenarios.rerun.cli; print(sorted(m for m in sys.modules if m.split('.')[0] == 'edge'))"
    )
    got = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert got.stdout.strip() == "[]", got.stdout
