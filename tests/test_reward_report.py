"""The step reward the edge publishes with each command (edge.reward_report): Eq. 6-10 from the
frames the edge received, and through a real EdgeCore into Command.reward."""

from __future__ import annotations

import numpy as np
import pytest

from edge.reward import reward_terms
from edge.reward_report import ScoredFrame, step_reward
from edge.state import pool_laser
from proto.messages import Uplink, float32_bin
from proto.stamp import Stamper
from twin.scenario import Point2D, load_scenario


@pytest.fixture(scope="module")
def s2():
    return load_scenario("s2")


def uplink(st: Stamper, tick: int, x_m: float, laser: np.ndarray, lv_mps: float = 0.2) -> Uplink:
    return Uplink(
        h=st.header(tick, "uplink"), robot_id="r0", odom_x_m=x_m, odom_y_m=0.0, odom_yaw_rad=0.0,
        lv_mps=lv_mps, av_radps=0.0, imu_wz_radps=0.0, imu_ax_mps2=0.0,
        laser_n=laser.size, laser=float32_bin(laser), camera_n=0, camera=b"",
    )  # fmt: skip


def test_first_frame_is_remembered_then_each_step_is_scored_with_the_envs_terms(s2):
    st, target = Stamper("rw", "r0", boot=1), Point2D(2.0, 0.0)
    laser = np.full(360, 3.5)
    laser[10] = 0.3  # an obstacle 0.3 m away: the -80 term of Table 3
    snr = {"ap1": 18.0, "ap2": 22.0}
    kw = dict(snr_db=snr, target=target, scenario=s2)
    up1 = uplink(st, 1, 0.1, laser)
    report, memo = step_reward(None, up1, up1.laser_m(), ap_id="ap1", **kw)
    assert report is None and memo == ScoredFrame(1, pytest.approx(1.9), "ap1")
    up2 = uplink(st, 2, 0.2, laser)
    report, memo = step_reward(memo, up2, up2.laser_m(), ap_id="ap1", **kw)
    wire_laser = up2.laser_m()  # float32 on the wire
    want = reward_terms(
        prev_dist_m=1.9, dist_m=1.8, arrived=False, min_laser_m=float(wire_laser.min()),
        laser_unit=pool_laser(wire_laser) / 3.5, lv_mps=0.2, av_radps=0.0, assoc_snr_db=18.0,
        max_snr_db=22.0, handover=False, omega=s2.reward.omega, kappa=s2.reward.kappa,
    )  # fmt: skip
    assert report.tick == 2 and report.obstacle == -80.0 and report.phi == 0.0
    assert report.total == pytest.approx(want.total, rel=1e-12)
    assert report.progress == pytest.approx(0.1 * 420)
    # The radio moved to ap2 (the link states say so): Omega from ap2, Phi of Eq. 10 applies.
    up3 = uplink(st, 3, 0.3, laser)
    report, memo = step_reward(memo, up3, up3.laser_m(), ap_id="ap2", **kw)
    assert report.omega == pytest.approx(22.0 / 25.0) and report.phi == pytest.approx(
        -s2.reward.kappa / 2 * 22 / 25
    )
    assert memo.ap_id == "ap2"
    # After frames lost in an outage, progress spans the gap (here 3 ticks of 0.1 m).
    up6 = uplink(st, 6, 0.6, laser)
    report, memo = step_reward(memo, up6, up6.laser_m(), ap_id="ap2", **kw)
    assert report.tick == 6 and report.progress == pytest.approx(0.3 * 420)


def test_frames_that_cannot_be_scored_leave_the_memo_alone(s2):
    st, target = Stamper("rw", "r0", boot=1), Point2D(2.0, 0.0)
    kw = dict(snr_db={"ap1": 18.0, "ap2": 22.0}, target=target, scenario=s2)
    memo = ScoredFrame(5, 1.5, "ap1")
    short = uplink(st, 6, 0.5, np.full(90, 3.5))
    assert step_reward(memo, short, short.laser_m(), ap_id="ap1", **kw) == (None, memo)  # not 360 rays
    up = uplink(st, 6, 0.5, np.full(360, 3.5))
    assert step_reward(memo, up, up.laser_m(), ap_id=None, **kw) == (None, memo)  # association unknown
    stale = uplink(st, 5, 0.5, np.full(360, 3.5))
    assert step_reward(memo, stale, stale.laser_m(), ap_id="ap1", **kw) == (None, memo)  # not newer
    # Arrival is the edge's own view: the odometry pose within the arrival radius of the target.
    there = uplink(st, 7, 1.9, np.full(360, 3.5))
    report, _ = step_reward(memo, there, there.laser_m(), ap_id="ap1", **kw)
    assert report.arrival == 100.0


def test_the_edge_core_sends_each_robots_step_reward_in_its_command():
    from edge.service import EdgeCore, EdgeSettings
    from proto.messages import Command
    from scenarios.experiments.fig12 import world_frames
    from twin.scenario import with_robot_count

    sc = with_robot_count(load_scenario("s2"), 2)
    core = EdgeCore(EdgeSettings(run="rw", scenario=sc, strategy="best"), policy=None, boot=1)
    rewards: dict[int, dict[str, object]] = {}
    for t, (ups, links) in enumerate(world_frames(sc, "rw", 3)):
        for u in ups:
            core.on_uplink(u)
        for batch in links:
            core.on_links(batch)
        cmds = [m for _, m in core.serve_tick(t).publish if isinstance(m, Command)]
        rewards[t] = {c.robot_id: c.reward for c in cmds}
    assert set(rewards[0].values()) == {None}  # a robot's first frame has no previous distance
    for t in (1, 2):
        assert sorted(rewards[t]) == ["r0", "r1"]
        assert all(r is not None and r.tick == t for r in rewards[t].values())
