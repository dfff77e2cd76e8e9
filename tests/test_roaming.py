"""Client-side roaming: the run summary counts the radio's own switches; the env and the
live robot follow one rule (twin.link.RoamRule) and give the same association sequence."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ap_emulator.core import ApCore
from edge.env import DarwinParallelEnv, EnvConfig
from edge.strategies import ap_distances_m, closest_ap
from proto.messages import SCHEMA_VERSION, Command, Header, RobotTruth
from robot_agent.core import RobotCore, truth_msg
from scenarios.summary import RunSummary
from twin.scenario import Pose2D, load_scenario


def _truth(tick: int, ap_id: str, cmd_seq: int) -> RobotTruth:
    h = Header(v=SCHEMA_VERSION, run="s", sender="robot-r0", boot=1, tick=tick, seq=tick + 1)
    return RobotTruth(h=h, robot_id="r0", x_m=0.0, y_m=0.0, yaw_rad=0.0, lv_mps=0.0, av_radps=0.0,
                      collided=False, reached=False, ap_id=ap_id, cmd_seq=cmd_seq)  # fmt: skip


def test_summary_counts_a_switch_without_a_new_command_as_a_roam():
    s = RunSummary("s", "S2", ["r0"], dt_s=0.1)
    # tick 1: a command (seq 5) moves the radio to ap2; tick 12: it roams back by itself (seq 5 still)
    seq = [(0, "ap1", 0), (1, "ap2", 5), (2, "ap2", 5), (12, "ap1", 5), (15, "ap1", 9), (16, "ap2", 11)]
    for tick, ap, cmd_seq in seq:
        s.feed(_truth(tick, ap, cmd_seq))
    r0 = s.to_dict()["robots"]["r0"]
    assert r0["handovers"] == 3 and r0["roams"] == 1, r0
    assert "roams" in s.table().splitlines()[1]


# -- the env and the live robot: one rule, one association sequence ---------------------------

# S2, parked at (1.0, -1.0): every campaign sample of ap2 there is below lambda = 10 dB (mean
# 9.4 dB), every one of ap1 above it (mean 14.7 dB). The boot AP is ap1 (the strongest); the
# closest AP, which the "closest" strategy sends, is ap2: the edge keeps moving the robot into the
# outage, and with roaming its radio keeps coming back by itself.
PARKED_XY_M = (1.0, -1.0)
STOP_ACTION = np.array([-1.0, 0.0, 0.0, 0.0])  # lv = 0, av = 0 (edge.policy._velocities)


def _parked(roam_after_s: float):
    sc = load_scenario("s2")
    start = Pose2D(*PARKED_XY_M, 0.0)
    return replace(
        sc,
        robots=(replace(sc.robots[0], start=start),),
        rf=replace(sc.rf, roam_after_s=roam_after_s),
        ap_strategy="closest",
    )


def _env_trace(sc, ticks: int, seed: int) -> list[tuple[str, bool, bool]]:
    """(AP, outage, roamed) per tick of the env, the robot parked (STOP_ACTION every tick)."""
    env = DarwinParallelEnv(sc, config=EnvConfig(random_starts=False, random_targets=False))
    _, info = env.reset(seed=seed, options={"stream_seed": seed})
    ids = [a.id for a in sc.aps]
    link = env.robot("r0").link
    out = [(ids[info["r0"]["assoc"]], link.outage, False)]
    for _ in range(ticks - 1):
        _, _, _, _, info = env.step({"r0": STOP_ACTION})
        i = info["r0"]
        out.append((ids[i["assoc"]], i["outage"], i["roamed"]))
    return out


def _live_trace(sc, ticks: int, seed: int) -> list[tuple[str, bool, bool]]:
    """The same with the live cores in-process: RobotCore -> every ApCore -> a stand-in edge that,
    as edge.service's gate, commands tick t + 1 only when the associated AP's link of tick t is
    usable, with what the env decides for STOP_ACTION (lv 0, av 0, the closest AP)."""
    from proto.stamp import Stamper

    run = "roam"
    robot = RobotCore(sc, "r0", run, seed=seed)
    aps = [ApCore(sc, a.id, run, Stamper(run, f"ap-{a.id}", boot=1), seed=seed) for a in sc.aps]
    edge, rs = Stamper(run, "edge", boot=1), Stamper(run, "robot-r0", boot=1)
    out, roams = [], 0
    for t in range(ticks):
        fields = robot.step_to(t)
        links = [ap.handle_truth(truth_msg(rs.header(t, "truth"), fields), now_s=0.0) for ap in aps]
        (mine,) = [s for s in links if s.associated]
        out.append((fields["ap_id"], mine.outage, robot.roams > roams))
        roams = robot.roams
        if not (mine.outage or mine.in_handover):
            ap = closest_ap(
                ap_distances_m(fields["x_m"], fields["y_m"], np.array([[a.x_m, a.y_m] for a in sc.aps]))
            )
            cmd = Command(h=edge.header(t, "cmd"), robot_id="r0", lv_mps=0.0, av_radps=0.0,
                          ap_id=sc.aps[ap].id, for_tick=t + 1)  # fmt: skip
            assert robot.offer_command(cmd) is None
    return out


def test_env_robot_parked_in_an_outage_roams_and_off_it_stays():
    trace = _env_trace(_parked(1.0), 60, seed=3)
    aps = [a for a, _, _ in trace]
    # tick 0 on ap1 (usable) -> the edge sends ap2 for tick 1; ticks 1..10 in outage on ap2 -> the
    # radio roams to ap1 on tick 11; its handover blocks ticks 11, 12; tick 13 usable -> ap2 again
    assert aps[:14] == ["ap1"] + ["ap2"] * 10 + ["ap1"] * 3, aps[:14]
    assert [t for t, (_, _, roamed) in enumerate(trace) if roamed] == [11, 24, 37, 50]
    assert all(outage for a, outage, _ in trace if a == "ap2") and not any(
        o for a, o, _ in trace if a == "ap1"
    )
    off = _env_trace(_parked(0.0), 60, seed=3)
    assert [a for a, _, _ in off] == ["ap1"] + ["ap2"] * 59 and not any(r for _, _, r in off)


@pytest.mark.parametrize(("roam_after_s", "seed"), [(1.0, 3), (0.3, 8), (0.0, 3)])
def test_live_cores_and_env_give_the_same_association_sequence(roam_after_s, seed):
    sc = _parked(roam_after_s)
    env = _env_trace(sc, 80, seed)
    live = _live_trace(sc, 80, seed)
    assert live == env, next((t, a, b) for t, (a, b) in enumerate(zip(live, env, strict=True)) if a != b)
    assert any(r for _, _, r in env) == (roam_after_s > 0)


def test_env_config_roam_after_s_overrides_and_is_validated():
    sc = load_scenario("s2")
    assert DarwinParallelEnv(sc).roam_after_ticks == 10
    assert DarwinParallelEnv(sc, config=EnvConfig(roam_after_s=0.0)).roam_after_ticks == 0
    with pytest.raises(ValueError, match="roam_after_s"):
        DarwinParallelEnv(sc, config=EnvConfig(roam_after_s=-1.0))
