"""The training environment: Gymnasium conformance and the live system's step semantics."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from edge.env import DarwinEnv, DarwinParallelEnv, EnvConfig, _NormalsAhead
from edge.policy import Decision, HandoverRule, Policy, decide, encode_action, new_decision
from edge.safety import (
    STOP,
    Command,
    apply_link_rule,
    executed_command,
    laser_clearance_m,
    predict_displacement,
    safety_stop,
    stop_needed,
)
from edge.state import build_state
from twin.link import LinkTracker
from twin.scenario import Point2D, Pose2D, load_scenario
from twin.seeds import stream
from twin.world import World


@pytest.fixture(scope="module")
def s1():
    return load_scenario("s1")


@pytest.fixture(scope="module")
def s2():
    return load_scenario("s2")


def _act(env: DarwinEnv, lv: float, av: float, ap: int = 0) -> np.ndarray:
    c = env.core
    return encode_action(lv, av, ap, c.n_aps, c.lv_max_mps, c.av_max_radps)


def test_check_env_passes(s2) -> None:
    env = DarwinEnv(s2, config=EnvConfig(max_steps=50))
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (82,) and env.action_space.shape == (4,)


def test_reset_is_seeded_and_takes_options(s2) -> None:
    env = DarwinEnv(s2)
    a, _ = env.reset(seed=5)
    b, _ = env.reset(seed=5)
    np.testing.assert_array_equal(a, b)
    start, target = Pose2D(-1.0, 0.5, 0.3), Point2D(1.0, 0.5)
    _, info = env.reset(options={"start": start, "target": target})
    assert info["start"]["x_m"] == pytest.approx(-1.0) and info["target"]["x_m"] == 1.0


def test_link_rule_unit() -> None:
    prev, new = Command(0.1, 0.2), Command(0.2, -0.3)
    assert apply_link_rule(prev, new, True) == new
    assert apply_link_rule(prev, new, False) == prev


def test_outage_holds_previous_action(s1) -> None:
    env = DarwinEnv(s1, config=EnvConfig(outage_db=-50.0, strategy="best"))
    env.reset(seed=0, options={"start": Pose2D(-1.0, 0.0, 0.0), "target": Point2D(1.5, 0.0)})
    _, _, _, _, info = env.step(_act(env, 0.15, 0.5))
    assert info["decided"] and not info["outage"]
    assert info["lv_mps"] == pytest.approx(0.15) and info["av_radps"] == pytest.approx(0.5)
    # every AP below lambda from the next tick on (Eq. 12): the frame of that tick never reaches
    # the edge, no command is sent, the robot repeats (0.12, -0.4) (Sec. 4.3.5)
    env.core.robot(env.robot_id).tracker.outage_db = 100.0
    _, _, _, _, info = env.step(_act(env, 0.12, -0.4))
    assert info["decided"] and info["outage"] and not info["link_usable"]
    pose_before = info["pose"]
    for _ in range(3):
        _, _, _, _, info = env.step(_act(env, 0.05, 1.0))
        assert not info["decided"] and info["outage"]
        assert info["lv_mps"] == pytest.approx(0.12) and info["av_radps"] == pytest.approx(-0.4)
    assert info["pose"] != pose_before  # it keeps driving with the held command
    env.core.robot(env.robot_id).tracker.outage_db = -50.0
    env.step(_act(env, 0.05, 1.0))  # still held: this step's frame was in outage
    _, _, _, _, info = env.step(_act(env, 0.05, 1.0))
    assert info["decided"] and info["lv_mps"] == pytest.approx(0.05)


def test_handover_penalty_once_per_switch_and_link_blocked(s1) -> None:
    env = DarwinEnv(s1, config=EnvConfig(outage_db=-50.0, strategy="learned", kappa=1.0, omega=1.0))
    _, info0 = env.reset(seed=0, options={"start": Pose2D(-1.0, 0.0, 0.0), "target": Point2D(1.5, 0.0)})
    first = info0["assoc"]  # the AP closest to the start
    assert first == int(np.argmin([math.hypot(a.x_m + 1.0, a.y_m) for a in s1.aps]))
    other = 1 - first
    block = LinkTracker(s1.aps, s1.dt_s, 0.0).handover_ticks(other)
    assert block == 2  # 0.2 s at dt 0.1 s
    # ask for `other` from step 3 on, then back from step 8: a request made while the link is
    # blocked never reaches the robot, so each switch costs Phi once and blocks `block` ticks
    plan = [first] * 3 + [other] * 5 + [first] * 6
    phis, decided, assoc = [], [], []
    for k, ap in enumerate(plan):
        _, _, _, _, info = env.step(_act(env, 0.05 + 0.01 * k, 0.0, ap))
        phis.append(info["reward_terms"]["phi"])
        decided.append(info["decided"])
        assoc.append(info["assoc"])
        if info["handover"]:
            snr = max(info["snr_db"])
            assert info["reward_terms"]["phi"] == pytest.approx(-0.5 * min(max(snr / 25.0, 0.0), 1.5))
            assert info["reward_terms"]["phi_db"] == pytest.approx(-0.5 * snr)
    assert [k for k, p in enumerate(phis) if p != 0.0] == [3, 8]
    assert decided == [True] * 4 + [False] * block + [True] * 3 + [False] * block + [True] * 3
    assert assoc == [first] * 3 + [other] * 5 + [first] * 6


def test_safety_stop_fires_at_25cm(s1) -> None:
    env = DarwinEnv(s1, config=EnvConfig(outage_db=-50.0))
    x_wall = s1.map.x_max_m
    step_m = s1.robot_model.lv_max_mps * s1.dt_s
    # 0.26 m from the east wall: a full-speed step ends at 0.238 m < 0.25 -> stop
    env.reset(seed=0, options={"start": Pose2D(x_wall - 0.26, 0.0, 0.0), "target": Point2D(0.0, 0.0)})
    _, _, _, _, info = env.step(_act(env, 0.22, 0.0))
    assert info["safety_stop"] and info["lv_mps"] == 0.0
    assert info["pose"]["x_m"] == pytest.approx(x_wall - 0.26, abs=1e-3)
    # 0.30 m: the step ends at 0.278 m -> allowed
    env.reset(seed=0, options={"start": Pose2D(x_wall - 0.30, 0.0, 0.0), "target": Point2D(0.0, 0.0)})
    _, _, _, _, info = env.step(_act(env, 0.22, 0.0))
    assert not info["safety_stop"] and info["pose"]["x_m"] == pytest.approx(x_wall - 0.30 + step_m, abs=2e-3)
    # turning on the spot is never stopped
    env.reset(seed=0, options={"start": Pose2D(x_wall - 0.20, 0.0, 0.0), "target": Point2D(0.0, 0.0)})
    _, _, _, _, info = env.step(_act(env, 0.0, 1.0))
    assert not info["safety_stop"]
    # a stopped robot keeps its turn, so it can turn away from the wall instead of freezing
    _, _, _, _, info = env.step(_act(env, 0.22, 1.0))
    assert info["safety_stop"] and info["lv_mps"] == 0.0 and info["av_radps"] == pytest.approx(1.0)
    assert info["pose"]["x_m"] == pytest.approx(x_wall - 0.20, abs=1e-9)
    assert info["pose"]["yaw_rad"] == pytest.approx(0.2, abs=1e-6)


def test_stream_contract_matches_a_manual_replay(s2) -> None:
    """Sensors from stream(seed, "sensors", rid) (laser then camera), SNR from stream(seed, "rf",
    rid) at the true pose, both rounded to float32 as on the wire: a live run reproduces this."""
    env = DarwinParallelEnv(s2, robot_ids=["r0"])
    start, target = Pose2D(0.0, 0.0, 0.0), Point2D(2.0, 0.0)
    obs, info = env.reset(seed=11, options={"starts": {"r0": start}, "targets": {"r0": target}})
    world = World(env.scenario, obstacles=env.layout)
    world.add_robot("r0", start, target=target)
    srng, rrng = stream(11, "sensors", "r0"), stream(11, "rf", "r0")
    laser = world.laser("r0", srng).astype(np.float32).astype(np.float64)
    camera = world.camera("r0", srng).astype(np.float32).astype(np.float64)
    snr = env.radio.snr_db(0.0, 0.0, rrng)
    expect = build_state(
        laser_m=laser,
        camera_m=camera,
        x_m=0.0,
        y_m=0.0,
        yaw_rad=0.0,
        target_x_m=2.0,
        target_y_m=0.0,
        prev_lv_mps=0.0,
        prev_av_radps=0.0,
        snr_db=snr,
        lv_max_mps=env.lv_max_mps,
        av_max_radps=env.av_max_radps,
        map_diagonal_m=env.map_diagonal_m,
    )
    np.testing.assert_array_equal(obs["r0"], expect)
    assert info["r0"]["stream_seed"] == 11


@pytest.mark.parametrize("strategy", ["best", "learned"])
def test_env_and_edge_share_one_decision_path(s2, strategy: str) -> None:
    """`edge.policy.decide` (what the live edge calls) gives the command the env executes; for
    learned through the policy's handover rule from the AP in use (edge.policy.HandoverRule), with
    the serving AP in the state."""
    meta = {"n_aps": 2, "lv_max_mps": 0.22, "av_max_radps": 2.84, "strategy": strategy}
    meta["ap_rule"] = HandoverRule().to_json()
    meta["state_assoc"] = strategy == "learned"
    policy = Policy.untrained(meta, obs_dim=84 if strategy == "learned" else 82, hidden=(16, 16), seed=3)
    cfg = EnvConfig(outage_db=-50.0, strategy=strategy, ap_rule=HandoverRule())
    env = DarwinParallelEnv(s2, robot_ids=["r0"], config=cfg)
    obs, _ = env.reset(seed=4)
    assert obs["r0"].shape == (policy.obs_dim,) and env.state_assoc == (strategy == "learned")
    decided = 0
    for _ in range(10):
        r = env.robot("r0")
        d = decide(
            policy,
            laser_m=r.laser_m,
            camera_m=r.camera_m,
            x_m=r.odom_pose.x_m,
            y_m=r.odom_pose.y_m,
            yaw_rad=r.odom_pose.yaw_rad,
            target_x_m=r.target.x_m,
            target_y_m=r.target.y_m,
            prev_lv_mps=r.prev.lv_mps,
            prev_av_radps=r.prev.av_radps,
            snr_db=r.snr_db,
            ap_xy_m=env.ap_xy_m,
            map_diagonal_m=env.map_diagonal_m,
            dt_s=env.dt_s,
            serving_ap=r.link.assoc,
            outage_db=env.outage_db,
        )
        held = r.prev
        obs, _, _, _, info = env.step({"r0": policy.raw(obs["r0"])})
        i = info["r0"]
        if i["decided"]:
            assert (i["lv_mps"], i["av_radps"], i["assoc"]) == (d.lv_mps, d.av_radps, d.ap_index)
            decided += 1
        else:  # a handover to the best AP blocks the link: the previous command is repeated
            assert (i["lv_mps"], i["av_radps"]) == (held.lv_mps, held.av_radps)
    assert decided >= 5


def test_bad_input_is_refused_with_the_cause(s2) -> None:
    env = DarwinEnv(s2, config=EnvConfig(max_steps=5))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="action must be"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"tagret": Point2D(0.0, 0.0)})
    with pytest.raises(ValueError, match="unknown AP strategy"):
        DarwinEnv(s2, config=EnvConfig(strategy="nearest"))


def test_safety_stop_unit() -> None:
    scan = np.full(360, 3.5)
    scan[0] = 0.26
    assert safety_stop(scan, Command(0.22, 0.0), 0.1)
    assert not safety_stop(scan, Command(0.0, 2.0), 0.1)
    assert not safety_stop(scan, Command(0.03, 0.0), 0.1)  # ends at 0.257 m
    scan[0], scan[180] = 3.5, 0.2  # obstacle behind, driving away from it
    assert not safety_stop(scan, Command(0.22, 0.0), 0.1)
    cmd, stopped = executed_command(
        Command(0.1, 0.0), Command(0.22, 0.0), link_usable=False, laser_m=np.full(360, 3.5), dt_s=0.1
    )
    assert cmd == Command(0.1, 0.0) and not stopped
    scan[180], scan[0] = 3.5, 0.26
    cmd, stopped = executed_command(STOP, Command(0.22, -1.5), link_usable=True, laser_m=scan, dt_s=0.1)
    assert stopped and cmd == Command(0.0, -1.5)


def test_arrival_terminates_and_step_limit_truncates(s1) -> None:
    env = DarwinEnv(s1, config=EnvConfig(outage_db=-50.0, max_steps=30))
    env.reset(seed=0, options={"start": Pose2D(0.0, 0.0, 0.0), "target": Point2D(0.4, 0.0)})
    for _ in range(30):
        _, r, term, trunc, info = env.step(_act(env, 0.22, 0.0))
        if term:
            break
    assert term and not trunc and info["arrived"] and info["reward_terms"]["arrival"] == 100.0
    env.reset(seed=0, options={"start": Pose2D(0.0, 0.0, 0.0), "target": Point2D(2.0, 1.0)})
    for k in range(30):
        _, _, term, trunc, _ = env.step(_act(env, 0.0, 1.0))
        assert not term and trunc == (k == 29)


def test_parallel_env_shape(s2) -> None:
    env = DarwinParallelEnv(s2, robot_ids=["r0", "r1", "r2"], config=EnvConfig(max_steps=20))
    obs, infos = env.reset(seed=1)
    assert set(obs) == {"r0", "r1", "r2"} == set(env.agents)
    while env.agents:
        acts = {rid: env.action_space(rid).sample() for rid in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        assert set(obs) == set(acts) and all(isinstance(v, float) for v in rew.values())
        assert all(not (term[r] and trunc[r]) for r in acts)
        assert all(math.isfinite(v) for v in rew.values())
    assert env.agents == []


def test_a_start_in_outage_is_unreachable_unless_the_robot_starts_on_the_best_ap(s1) -> None:
    """S1's origin: AP1 (closest, ties go to the lower index) is below lambda = 10 dB. A robot
    starting on it never receives a command; the radio (and the env by default) starts on the
    strongest AP instead (twin.link.boot_ap_index; the paper's robot "starts connected")."""
    opts = {"start": Pose2D(0.0, 0.0, 0.0), "target": Point2D(2.0, 0.0)}
    env = DarwinEnv(s1, config=EnvConfig(initial_ap="closest"))
    _, info = env.reset(seed=0, options=opts)
    assert info["assoc"] == 0 and env.core.radio.mean_snr_db(0.0, 0.0)[0] < env.core.outage_db
    for _ in range(3):
        _, _, _, _, info = env.step(_act(env, 0.22, 0.0))
        assert not info["decided"] and info["lv_mps"] == 0.0
    env = DarwinEnv(s1)  # the default: initial_ap="best"
    _, info = env.reset(seed=0, options=opts)
    assert info["assoc"] == 1
    _, _, _, _, info = env.step(_act(env, 0.22, 0.0))
    assert info["decided"] and info["lv_mps"] == pytest.approx(0.22)


def test_dead_zone_targets_draw_that_share_of_training_targets_where_no_ap_reaches_lambda(s2) -> None:
    plain = DarwinParallelEnv(s2, robot_ids=["r0"])
    dead = plain.dead_cells()
    # S2's dead zones: a few percent of the free floor, each cell below lambda on every AP
    assert 0 < len(dead) < 0.1 * len(plain._spawn_cells)
    assert all(plain.radio.mean_snr_db(x, y).max() < plain.outage_db for x, y in dead)
    dead_set = {(round(x, 6), round(y, 6)) for x, y in dead}

    def targets(env: DarwinParallelEnv, n: int) -> list[tuple[float, float]]:
        out = []
        for k in range(n):
            env.reset(seed=k)
            t = env.robot("r0").target
            out.append((round(t.x_m, 6), round(t.y_m, 6)))
        return out

    def reachable(env: DarwinParallelEnv) -> bool:  # a dead cell MIN_START_TARGET_M from the start
        p = env.robot("r0").pose
        return bool((np.hypot(dead[:, 0] - p.x_m, dead[:, 1] - p.y_m) >= 0.8).any())

    env = DarwinParallelEnv(s2, robot_ids=["r0"], config=EnvConfig(dead_zone_targets=1.0))
    drawn = 0
    for k in range(12):
        env.reset(seed=k)
        t = env.robot("r0").target
        if reachable(env):  # else (a start beside the only dead zone) a uniform target
            assert (round(t.x_m, 6), round(t.y_m, 6)) in dead_set, k
            drawn += 1
    assert drawn >= 8
    for _ in range(5):  # a robot whose trial ended starts a new one: the same curriculum
        env.respawn("r0")
        t = env.robot("r0").target
        assert not reachable(env) or (round(t.x_m, 6), round(t.y_m, 6)) in dead_set
    half = DarwinParallelEnv(s2, robot_ids=["r0"], config=EnvConfig(dead_zone_targets=0.5))
    assert 8 <= sum(t in dead_set for t in targets(half, 40)) <= 28
    # share 0 draws exactly what the env drew before the curriculum existed
    zero = DarwinParallelEnv(s2, robot_ids=["r0"], config=EnvConfig(dead_zone_targets=0.0))
    assert targets(zero, 10) == targets(plain, 10)
    with pytest.raises(ValueError, match="dead_zone_targets must be in"):
        DarwinParallelEnv(s2, robot_ids=["r0"], config=EnvConfig(dead_zone_targets=1.5))


def test_layout_jitter_moves_the_shelves_per_training_trial_and_evaluation_keeps_the_floors(s2) -> None:
    base = tuple(s2.obstacles)
    env = DarwinParallelEnv(s2, robot_ids=["r0"], config=EnvConfig(layout_jitter_m=1.2))
    m = s2.map
    seen = set()
    for k in range(6):
        if k % 2:
            env.respawn("r0")
        else:
            env.reset(seed=k)
        lay = env.layout
        assert [b.id for b in lay] == [b.id for b in base] and lay != base
        for b, b0 in zip(lay, base, strict=True):
            assert abs(b.cx_m - b0.cx_m) <= 1.2 + 1e-9 and abs(b.cy_m - b0.cy_m) <= 1.2 + 1e-9
            assert m.x_min_m <= b.x_min_m and b.x_max_m <= m.x_max_m
            assert m.y_min_m <= b.y_min_m and b.y_max_m <= m.y_max_m
        # the world and the RF map drive on the moved shelves; the robot starts clear of them
        assert sorted(env.world._boxes) == sorted(b.id for b in lay) and env.radio._boxes == lay
        p = env.robot("r0").pose
        for b in lay:
            dx = max(b.x_min_m - p.x_m, 0.0, p.x_m - b.x_max_m)
            dy = max(b.y_min_m - p.y_m, 0.0, p.y_m - b.y_max_m)
            assert math.hypot(dx, dy) >= 0.4 - 1e-9
        seen.add(lay)
    assert len(seen) == 6
    # a trial with given starts (evaluation, the guard's rollouts) is on the floor's own layout
    spec = s2.robots[0]
    env.reset(seed=9, options={"starts": {"r0": spec.start}, "targets": {"r0": spec.target}})
    assert env.layout == base and env.radio._boxes == base
    with pytest.raises(ValueError, match="layout_jitter_m needs one robot"):
        DarwinParallelEnv(load_scenario("warehouse"), config=EnvConfig(layout_jitter_m=0.5))
    with pytest.raises(ValueError, match="layout_jitter_m must be in"):
        DarwinParallelEnv(s2, config=EnvConfig(layout_jitter_m=-0.1))


def test_random_starts_begin_connected(s2) -> None:
    env = DarwinParallelEnv(s2, robot_ids=["r0"])
    for k in range(20):
        _, info = env.reset(seed=k)
        r = env.robot("r0")
        assert r.link is not None and not r.link.outage, (k, info["r0"]["start"])


def test_edge_side_association_moves_an_unreachable_robot_off_an_outaged_ap(s1) -> None:
    """S1's origin, robot on AP1 (in outage): with assoc_control=edge and best-SNR allocation the
    edge moves it to AP2 without reaching it; after the handover block commands flow again."""
    opts = {"start": Pose2D(0.0, 0.0, 0.0), "target": Point2D(2.0, 0.0)}
    env = DarwinEnv(s1, config=EnvConfig(assoc_control="edge", strategy="best", initial_ap="closest"))
    env.reset(seed=0, options=opts)
    infos = [env.step(_act(env, 0.22, 0.0))[4] for _ in range(4)]
    assert not infos[0]["decided"] and infos[0]["handover"] and infos[0]["assoc"] == 1
    assert [i["decided"] for i in infos] == [False, False, False, True]  # outage, then 2-tick handover
    assert infos[3]["lv_mps"] == pytest.approx(0.22)
    with pytest.raises(ValueError, match="unknown assoc_control"):
        DarwinEnv(s1, config=EnvConfig(assoc_control="ap"))


def test_outage_repeats_the_last_command_until_the_robots_watchdog_stops_it(s2) -> None:
    """As robot_agent.core: without a command for cmd_timeout_s (10 ticks at dt 0.1 s) the robot
    stops; until then it repeats its last command (Sec. 4.3.5). (S2's own watchdog is 5 s; 1 s here.)"""
    s2 = dataclasses.replace(s2, robot_model=dataclasses.replace(s2.robot_model, cmd_timeout_s=1.0))
    env = DarwinEnv(s2)
    env.reset(seed=0, options={"start": Pose2D(0.0, 0.0, 0.0), "target": Point2D(2.0, 0.0)})
    core = env.core
    assert core.watchdog_ticks == 10
    env.step(_act(env, 0.1, 0.0))
    # from now on every link is in outage (lambda = 100 dB): nothing reaches the robot
    core.robot("r0").tracker = LinkTracker(s2.aps, s2.dt_s, 100.0)
    steps = [env.step(_act(env, 0.22, 0.0))[4] for _ in range(14)]
    # info["tick"] is the tick the step led to; "decided": a command sent on the tick before
    delivered = [i["tick"] - 1 for i in steps if i["decided"]]
    last = max(delivered)  # the frame sensed before the swap still got its command through
    assert delivered == [last] and last <= 2
    for i in steps:
        if i["tick"] <= last + 1:
            continue
        stopped = i["tick"] - last >= core.watchdog_ticks
        assert i["stopped_by_watchdog"] == stopped, i["tick"]
        assert i["lv_mps"] == (0.0 if stopped else pytest.approx(0.22)), i["tick"]


def test_safety_stop_is_its_definition_on_fuzzed_scans() -> None:
    """The fast safety stop (returns in reach only, Python floats, the 'closer than now' shortcut)
    answers as its definition: clearance after the move < 25 cm and < the clearance now."""
    rng = np.random.default_rng(8)
    ang = np.deg2rad(np.arange(360))
    for i in range(600):
        scan = np.full(360, 3.5)
        if i % 3 == 0:  # a wall at some bearing, 0.15-0.4 m away
            c = np.cos(ang - rng.uniform(-np.pi, np.pi))
            scan = np.where(c > 0.05, rng.uniform(0.15, 0.4) / np.maximum(c, 0.05), 3.5)
        elif i % 3 == 1:  # a post, some returns at equal ranges
            k, w = int(rng.integers(360)), int(rng.integers(1, 70))
            scan[np.arange(k, k + w) % 360] = rng.choice([0.26, rng.uniform(0.12, 0.4)], w)
        else:
            scan = rng.uniform(0.12, 3.5, 360)
        if i % 7 == 0:
            scan[rng.integers(360)] = rng.choice([0.0, -0.2])  # odd values must not change the answer
        scan = np.minimum(scan, 3.5).astype(np.float32).astype(np.float64)
        lv, av = float(rng.uniform(0.0, 0.22)), float(rng.choice([0.0, rng.uniform(-2.84, 2.84)]))
        dx, dy, _ = predict_displacement(lv, av, 0.1)
        after = laser_clearance_m(scan, dx, dy)
        expect = (dx, dy) != (0.0, 0.0) and after < 0.25 and after < laser_clearance_m(scan)
        assert safety_stop(scan, Command(lv, av), 0.1) == expect, i
        assert stop_needed(scan, lv, av, 0.1, nearest_m=float(scan.min())) == expect, i


def test_fast_builders_match_the_plain_ones() -> None:
    """What the env builds per step without a frozen __init__ or a scalar Generator call is what the
    plain calls give: the same Decision (equal, same pickle, still frozen), the same normals."""
    d = new_decision(0.1, -0.2, 1, True, 0.2, -0.2)
    plain = Decision(0.1, -0.2, 1, True, 0.2, -0.2)
    assert d == plain and pickle.dumps(d) == pickle.dumps(plain)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.lv_mps = 0.0  # type: ignore[misc]
    ahead, own = _NormalsAhead(stream(3, "odom", "r0")), stream(3, "odom", "r0")
    assert [ahead.standard_normal() for _ in range(1100)] == [
        float(own.standard_normal()) for _ in range(1100)
    ]
