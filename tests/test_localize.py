"""Localization at the edge (twin.localize) and what it does for Modules 1 and 2.

The truth is read only here, to score the estimate; the edge never sees it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.inproc_edge import InProcessRun
from twin.detect import walls_array
from twin.localize import Localizer, LocalizeResult, LocalMap, between, compose, scan_points
from twin.odometry import Odometry
from twin.scenario import Point2D, Pose2D, load_scenario, with_robot_count
from twin.seeds import stream
from twin.world import World


def _s2_map(with_boxes: bool = False) -> tuple:
    sc = load_scenario("s2")
    m = sc.map
    lmap = LocalMap(walls_array(m.all_walls()), floor=(m.x_min_m, m.x_max_m, m.y_min_m, m.y_max_m))
    return sc, (lmap.with_boxes(sc.obstacles) if with_boxes else lmap)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _drive(sc, ticks: int, *, seed: int = 0, carry: dict | None = None, frames=None):
    """One robot driving S2 between waypoints on its *corrected* pose, odometry with the scenario's
    gyro bias and wheel noise; yields (tick, truth, odometry pose, localizer result)."""
    from edge.service import goto_target

    _, lmap = _s2_map(with_boxes=True)
    world = World(sc)
    r = sc.robots[0]
    world.add_robot(r.id, r.start, r.target)
    odo = Odometry(sc.robot_model, r.start)
    rng_o, rng_s = stream(seed, "odom", r.id), stream(seed, "sensors", r.id)
    loc = Localizer((r.start.x_m, r.start.y_m, r.start.yaw_rad))
    wps = [(1.8, 0.0), (0.5, 0.6), (-1.8, 0.0), (-0.5, -0.6), (0.0, 0.9), (0.0, -0.9)]
    wi, est = 0, r.start
    for t in range(ticks):
        if carry and t in carry:
            world.remove_robot(r.id)
            world.add_robot(r.id, carry[t], r.target)
            odo.carried(carry[t])
        p = world.robot_pose(r.id)
        tx, ty = wps[wi % len(wps)]
        if math.hypot(tx - p.x_m, ty - p.y_m) < 0.2:
            wi += 1
        lv, av = goto_target(est.x_m, est.y_m, est.yaw_rad, Point2D(tx, ty), 0.22, 2.84)
        res = world.step({r.id: (lv, av)}, sc.dt_s)[r.id]
        od = odo.update(res.pose, sc.dt_s, rng_o)
        laser, _ = world.sense(r.id, rng_s)
        laser = laser.astype(np.float32).astype(np.float64)
        if frames is not None and t in frames:
            laser = frames[t]
        out = loc.update((od.pose.x_m, od.pose.y_m, od.pose.yaw_rad), laser, lmap)
        est = Pose2D(out.x_m, out.y_m, out.yaw_rad)
        yield t, res.pose, od.pose, out


def _err(a, b) -> tuple[float, float]:
    return math.hypot(a.x_m - b.x_m, a.y_m - b.y_m), abs(_wrap(a.yaw_rad - b.yaw_rad))


def test_scan_matching_pulls_a_wrong_prior_onto_the_walls_and_shelves():
    sc, lmap = _s2_map(with_boxes=True)
    world = World(sc)
    truth = Pose2D(0.6, -0.4, 0.7)
    world.add_robot("r0", truth)
    laser, _ = world.sense("r0", np.random.default_rng(1))
    loc = Localizer((truth.x_m + 0.04, truth.y_m - 0.03, truth.yaw_rad + math.radians(2.5)))
    out = loc.update((0.0, 0.0, 0.0), laser, lmap)  # first frame: the prior is the start itself
    assert out.status == "tracking" and out.inliers > 100
    pos, yaw = _err(Pose2D(out.x_m, out.y_m, out.yaw_rad), truth)
    assert pos < 0.005 and yaw < math.radians(0.2), (pos, math.degrees(yaw))


def test_pose_error_stays_within_3_cm_and_1_degree_while_odometry_drifts():
    # 120 s of driving (the benchmark runs 10 minutes); the gyro bias is 20x the scenario's so that
    # the odometry's drift is large within the test's time
    sc = load_scenario("s2")
    from dataclasses import replace

    sc = replace(sc, robot_model=replace(sc.robot_model, odom_yaw_drift_radps=0.01))
    loc_e, odo_e = [], []
    for _, truth, odom, out in _drive(sc, 1200):
        assert out.status == "tracking"
        loc_e.append(_err(Pose2D(out.x_m, out.y_m, out.yaw_rad), truth))
        odo_e.append(_err(odom, truth))
    loc_a, odo_a = np.array(loc_e), np.array(odo_e)
    assert np.percentile(loc_a[:, 0], 99) <= 0.03 and np.percentile(loc_a[:, 1], 99) <= math.radians(1.0)
    assert np.percentile(odo_a[:, 1], 99) > math.radians(20.0)  # what the edge had before


@pytest.mark.parametrize("to", [Pose2D(0.8, -0.45, 1.0), Pose2D(0.5, 0.7, -2.0)])
def test_after_a_kidnap_the_estimate_recovers_within_5_s_and_is_never_silently_wrong(to):
    # S2 is point-symmetric about the origin (walls, A and D): a pose and its mirror image
    # (-x, -y, yaw + pi) give the same scan, and the search takes the one nearer the dead-reckoned
    # pose. The robot is at about (0.9, -0.16) at the kidnap, so the targets are nearer than their
    # mirrors (a kidnap to the mirror of where it was cannot be told from the laser alone).
    sc = load_scenario("s2")
    kidnap = 100
    recovered_at = None
    for t, truth, _, out in _drive(sc, 160, carry={kidnap: to}):
        pos, yaw = _err(Pose2D(out.x_m, out.y_m, out.yaw_rad), truth)
        if t < kidnap:
            continue
        if recovered_at is None and out.status in ("tracking", "recovered") and pos < 0.03:
            recovered_at = t
        if out.usable and out.status in ("tracking", "recovered"):
            # a fit the localizer applies is right; a wrong pose is only ever "suspect" or "lost"
            assert pos < 0.05 and yaw < math.radians(2.0), (t, out, truth)
    assert recovered_at is not None and recovered_at - kidnap <= 50, recovered_at


@pytest.mark.parametrize(
    "bad",
    [
        np.full(360, 3.5),
        np.zeros(360),
        np.full(360, np.nan),
        np.full(360, -1.0),
        np.full(360, np.inf),
        np.zeros(7),
    ],
    ids=["all_at_cap", "all_zero", "all_nan", "negative", "inf", "wrong_length"],
)
def test_a_frame_without_usable_returns_stays_on_odometry_flagged_never_jumps(bad):
    sc = load_scenario("s2")
    frames = {60: bad, 61: bad}
    prev = None
    for t, _, odom, out in _drive(sc, 70, frames=frames):
        if t in frames:
            assert out.status == "no_returns" and not out.inliers
            # the estimate moved by exactly the odometry increment since the last frame
            step = between((prev[1].x_m, prev[1].y_m, prev[1].yaw_rad), (odom.x_m, odom.y_m, odom.yaw_rad))
            want = compose((prev[0].x_m, prev[0].y_m, prev[0].yaw_rad), step)
            assert (
                np.allclose((out.x_m, out.y_m), want[:2], atol=1e-9)
                and abs(_wrap(out.yaw_rad - want[2])) < 1e-9
            )
        elif t == 62:
            assert out.status == "tracking"
        prev = (out, odom)


def test_scan_points_drop_every_unusable_return():
    r = np.array([3.5, 0.0, np.nan, -1.0, 0.05, 1.0, np.inf, 2.0])
    pts = scan_points(r)
    assert pts.shape == (2, 2) and np.allclose(np.hypot(pts[:, 0], pts[:, 1]), [1.0, 2.0])


def test_a_robot_started_off_the_map_is_reported_by_name_and_kept_out_of_the_twin():
    from edge.service import EdgeCore, EdgeSettings
    from proto.stamp import Stamper
    from scenarios.experiments.fig12 import world_frames
    from tests.test_edge_service import open_field_uplink

    sc = load_scenario("s2")
    core = EdgeCore(EdgeSettings(run="off", scenario=sc, strategy="best"), policy=None, boot=1)
    ((_, links),) = world_frames(sc, "off", 1)
    for batch in links:
        core.on_links(batch)
    core.on_uplink(open_field_uplink(Stamper("off", "r0", boot=2), 0, "r0", x_m=9.0))
    pub = core.process_tick(0).publish
    errors = [m for _, m in pub if getattr(m, "kind", "") == "error"]
    assert any("robot r0 starts off the map at (9.00, 0.00)" in e.text for e in errors), errors
    assert core.errors["off_map"] == 1
    assert core.robots["r0"].located is not None and not core.robots["r0"].located.usable


def test_localize_result_usable_excludes_only_lost():
    assert not LocalizeResult(0, 0, 0, "lost").usable
    assert all(
        LocalizeResult(0, 0, 0, s).usable
        for s in ("tracking", "odometry", "no_returns", "suspect", "recovered")
    )


# -- the edge over long runs: Module 2 without false triggers ---------------------------------------


def _policy(sc):
    from edge.policy import Policy
    from edge.service import default_policy_path

    path = default_policy_path(sc)
    if path is None:
        pytest.skip("needs the shipped policy")
    return Policy.load(path), path


def test_four_robots_in_lockstep_fire_no_trigger_without_any_edit():
    # `darwin up s2 --robots 4 --lockstep --steps 300 --keep-going` fired 8-12 times with no edit;
    # in process, the same run on odometry poses fires 7 (benchmarks/bench_localize.py)
    sc = with_robot_count(load_scenario("s2"), 4)
    policy, path = _policy(sc)
    run = InProcessRun(sc, policy=policy, policy_path=path)
    run.run_ticks(300)
    assert run.triggers == [], [(e.h.tick, e.text) for e in run.triggers]
    errs = np.array(run.poses.errors())
    assert len(errs) > 900 and np.percentile(errs[:, 0], 99) <= 0.03
    assert np.percentile(errs[:, 1], 99) <= math.radians(1.0)


def test_a_kidnapped_robot_is_found_again_or_left_out_of_the_twin():
    sc = with_robot_count(load_scenario("s2"), 2)
    policy, path = _policy(sc)
    run = InProcessRun(sc, policy=policy, policy_path=path)
    run.run_ticks(40)
    tr = run.truths["r1"]
    run.carry("r1", Pose2D(tr.x_m + 0.5, tr.y_m - 0.2 if tr.y_m > 0 else tr.y_m + 0.2, tr.yaw_rad + 0.8))
    kidnap = run.tick
    run.run_ticks(60)
    after = {t: v for (rid, t), v in run.poses.corrected.items() if rid == "r1" and t >= kidnap}
    truth = run.poses.truth
    ok = [
        t
        for t, v in sorted(after.items())
        if math.hypot(v[0] - truth[("r1", t)][0], v[1] - truth[("r1", t)][1]) < 0.03
    ]
    lost = [
        e for e in run.events if e.kind == "info" and e.robot_id == "r1" and "localization lost" in e.text
    ]
    assert ok and ok[0] - kidnap <= 50 or lost, (ok[:3], lost)
    assert run.triggers == [], [(e.h.tick, e.text) for e in run.triggers]


def test_rerun_shows_odometry_corrected_pose_truth_and_the_pose_errors(tmp_path):
    from proto.messages import EdgeEvent, RobotTruth, Uplink, float32_bin
    from proto.stamp import Stamper
    from scenarios.rerun.blueprint import default_blueprint
    from scenarios.rerun.logger import VizLogger
    from scenarios.rerun.recording import new_recording, read_rrd
    from scenarios.rerun.scene import SceneInfo

    sc = load_scenario("s2")
    scene = SceneInfo.from_scenario(sc)
    path = tmp_path / "loc.rrd"
    rec = new_recording("loc")
    rec.save(str(path), default_blueprint=default_blueprint(scene))
    lg = VizLogger(rec, scene)
    rs, es = Stamper("loc", "r0", boot=1), Stamper("loc", "edge", boot=1)
    for t in range(1, 4):
        lg.log(RobotTruth(h=rs.header(t, "truth"), robot_id="r0", x_m=0.1 * t, y_m=0.0, yaw_rad=0.0,
                          lv_mps=0.0, av_radps=0.0, collided=False, reached=False))  # fmt: skip
        lg.log(Uplink(h=rs.header(t, "uplink"), robot_id="r0", odom_x_m=0.1 * t + 0.05 * t, odom_y_m=0.0,
                      odom_yaw_rad=0.1, lv_mps=0.0, av_radps=0.0, imu_wz_radps=0.0, imu_ax_mps2=0.0,
                      laser_n=360, laser=float32_bin(np.full(360, 3.5)), camera_n=0, camera=b""))  # fmt: skip
        values = {"tick": t, "r0.x_m": 0.1 * t + 0.002, "r0.y_m": 0.0, "r0.yaw_rad": 0.0}
        lg.log(EdgeEvent(h=es.header(t, "event"), kind="twin_instance", similarity=1.0, values=values))
    lg.finish()
    rec.flush()
    rec.disconnect()
    rows = read_rrd(path)
    assert rows["world/robots/r0/odom"].at(2, "Points2D:positions") == [pytest.approx([0.3, 0.0])]
    assert rows["world/robots/r0/corrected"].at(2, "Points2D:positions") == [pytest.approx([0.202, 0.0])]
    assert rows["world/robots/r0/pose"].at(2, "Points2D:positions") == [pytest.approx([0.2, 0.0])]
    assert rows["edge/odom_error/r0"].series() == pytest.approx({1: 0.05, 2: 0.1, 3: 0.15})
    assert rows["edge/pose_error/r0"].series() == pytest.approx({1: 0.002, 2: 0.002, 3: 0.002})


def test_every_edit_triggers_once_within_5_ticks_of_the_first_robot_seeing_it():
    # the test-sized subset of benchmarks/bench_localize.py's campaign (60 edits there)
    from tests.inproc_edge import edit_campaign

    sc = with_robot_count(load_scenario("s2"), 4)
    policy, path = _policy(sc)
    run = InProcessRun(sc, policy=policy, policy_path=path)
    records, early = edit_campaign(run, 10, 40, seed=3)
    assert early == []  # nothing changed yet: no trigger
    seen = [r for r in records if r.seen_tick is not None]
    assert len(seen) >= 8, records
    assert all(r.caught for r in seen), [r for r in seen if not r.caught]
    assert {r.what.split()[0] for r in records} >= {"move"}
