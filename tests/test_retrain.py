"""Background retraining (Sec. 4.2) with a tiny policy: jobs, queueing, failures, and the edge's
trigger -> retrain -> atomic swap path on frames rendered by the real world model; with the shipped
policy: demonstrations on the detected layout, and the guard that keeps the serving actor when the
retrained one is worse."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from edge.env import DarwinEnv
from edge.policy import Policy
from edge.retrain import Retrainer, RetrainJob, RetrainSettings, not_worse, outage_risk
from edge.service import EdgeCore, EdgeSettings
from edge.training import new_agent, policy_meta
from proto import keys
from proto.codec import decode_any, encode
from proto.messages import EdgeEvent, LinkState, Uplink, float32_bin
from proto.stamp import Stamper
from twin.scenario import Box, Point2D, Pose2D, load_scenario
from twin.world import World

# Mechanics tests: a job still predicts, demonstrates, clones, trains and guards, but briefly.
QUICK = RetrainSettings(predict_steps=20, demo_jitter=2, dart_noise=0.0, bc_steps=50, rollout_max_steps=150)
SHIPPED = Path(__file__).resolve().parents[1] / "scenarios" / "policies" / "s2.pt"


@pytest.fixture(scope="module")
def s2():
    return load_scenario("s2")


@pytest.fixture(scope="module")
def tiny_ckpt(s2, tmp_path_factory):
    path = tmp_path_factory.mktemp("policy") / "tiny.pt"
    env = DarwinEnv(s2)
    agent = new_agent(env, seed=0, hidden=(16, 16), batch_size=32)
    agent.save(path, policy_meta(env))
    return path


def weights(sd) -> np.ndarray:
    return np.concatenate([v.detach().numpy().ravel() for v in sd.values()])


def job(s2, tick=10, trials=1, layout=None, max_steps=80) -> RetrainJob:
    return RetrainJob(
        cause="trigger",
        tick=tick,
        layout=tuple(s2.obstacles) if layout is None else layout,
        trials=trials,
        robot_id="r0",
        start=Pose2D(0.0, 0.0, 0.0),
        target=Point2D(2.0, 0.0),
        max_steps=max_steps,
    )


def test_one_trial_on_a_detected_layout_updates_the_weights_in_the_background(s2, tiny_ckpt):
    before = Policy.load(tiny_ckpt)
    w0 = weights(before.actor.state_dict())
    moved = (Box("T1", -1.5, 1.0, 0.56, 0.77), Box("T2", 1.0, 0.0, 0.56, 0.77))  # D across the route
    settings = RetrainSettings(guard=False, bc_steps=50, demo_jitter=2, rollout_max_steps=150)
    rt = Retrainer(s2, tiny_ckpt, seed=3, critic_warmup_updates=0, settings=settings)
    try:
        assert rt.copy_actor_state() is None
        rt.warm(block=True)  # the agent is loaded before any job, with the checkpoint's weights
        assert np.array_equal(weights(rt.copy_actor_state()), w0)
        assert rt.submit(job(s2, layout=moved)) == "started"
        # inference goes on in this thread while the worker trains
        obs = np.zeros(before.obs_dim, dtype=np.float32)
        served = 0
        while rt.busy and served < 10_000:
            before.raw(obs)
            served += 1
        assert rt.wait_idle(60)
        (res,) = rt.poll()
    finally:
        rt.close()
    assert res.ok, res.error
    assert res.trials_done == 1 and res.updates > 0 and res.winner == "new"
    assert res.guard["demo_pairs"] > 0 and res.guard["bc_s"] > 0.0  # demonstrations on `moved`
    assert 0.0 < res.setup_s < res.wall_s  # building the twin env is part of the job, training the rest
    assert served > 0
    w1 = weights(res.actor_state)
    assert w1.shape == w0.shape and not np.allclose(w0, w1)
    # the result is a private copy: loading it changes a live policy exactly to those weights
    before.actor.load_state_dict(res.actor_state)
    assert np.array_equal(weights(before.actor.state_dict()), w1)
    assert rt.poll() == []


def test_jobs_while_busy_queue_and_the_newest_replaces_the_waiting_one(s2, tiny_ckpt):
    rt = Retrainer(s2, tiny_ckpt, seed=0, settings=QUICK)
    try:
        assert rt.submit(job(s2, tick=1, max_steps=60)) == "started"
        assert rt.submit(job(s2, tick=2, max_steps=60)) == "queued"
        assert rt.submit(job(s2, tick=3, max_steps=60)) == "replaced"
        assert rt.wait_idle(60)
        results = rt.poll()
    finally:
        rt.close()
    assert [r.job.tick for r in results] == [1, 3]
    assert all(r.ok for r in results)
    # the agent (and its buffer) carries over between jobs: experience accumulates
    assert results[1].env_steps > results[0].env_steps
    with pytest.raises(ValueError, match="at least one trial"):
        rt.submit(job(s2, trials=0))


def test_a_broken_checkpoint_fails_the_job_with_its_name_not_the_edge(s2, tmp_path):
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"not a checkpoint")
    rt = Retrainer(s2, bad)
    try:
        rt.submit(job(s2))
        assert rt.wait_idle(30)
        (res,) = rt.poll()
    finally:
        rt.close()
    assert not res.ok and res.actor_state is None
    assert "broken.pt" in res.error


class Robot:
    """Renders r0's uplinks from the true world (noiseless) and both APs' link states."""

    def __init__(self, sc, run: str):
        self.world = World(sc)
        self.world.add_robot("r0", Pose2D(0.0, 0.0, 0.0), target=Point2D(2.0, 0.0))
        self.st = Stamper(run, "r0", boot=1)
        self.aps = {a.id: Stamper(run, a.id, boot=1) for a in sc.aps}

    def frames(self, tick: int) -> tuple[Uplink, list[LinkState]]:
        laser, camera = self.world.sense("r0", None, noiseless=True)
        p = self.world.robot_pose("r0")
        up = Uplink(
            h=self.st.header(tick, "uplink"),
            robot_id="r0",
            odom_x_m=p.x_m,
            odom_y_m=p.y_m,
            odom_yaw_rad=p.yaw_rad,
            lv_mps=0.0,
            av_radps=0.0,
            imu_wz_radps=0.0,
            imu_ax_mps2=0.0,
            laser_n=laser.size,
            laser=float32_bin(laser),
            camera_n=camera.size,
            camera=float32_bin(camera),
        )
        links = [
            LinkState(
                h=st.header(tick, "link/r0"),
                ap_id=ap,
                robot_id="r0",
                snr_db=20.0,
                associated=ap == "ap1",
                outage=False,
                in_handover=False,
                until_tick=tick,
            )
            for ap, st in self.aps.items()
        ]
        return up, links


def test_edge_trigger_retrains_on_the_detected_layout_and_swaps_between_ticks(s2, tiny_ckpt):
    torch.set_num_threads(1)
    settings = EdgeSettings(
        run="rt", scenario=s2, strategy="best", policy_path=tiny_ckpt, seed=1, retrain_max_steps=80
    )
    policy = Policy.load(tiny_ckpt)
    w0 = weights(policy.actor.state_dict())
    retrainer = Retrainer(
        s2, tiny_ckpt, seed=1, critic_warmup_updates=0, settings=replace(QUICK, guard=False)
    )
    core = EdgeCore(settings, policy=policy, boot=1, retrainer=retrainer)
    robot = Robot(s2, "rt")
    events = []
    try:
        for tick in range(40):
            if tick == 12:  # someone moves shelf D half a metre toward the robot's path
                robot.world.move_obstacle("D", 1.0, -0.6)
            up, links = robot.frames(tick)
            core.on_uplink(up)
            for ls in links:
                core.on_link(ls)
            assert core.complete(tick, ("ap1", "ap2"))
            out = core.process_tick(tick).publish + core.poll_retrain(tick)
            for key, msg in out:  # everything the edge publishes survives the strict codec
                assert decode_any(encode(msg), robot_id=keys.parse(key).robot_id) == msg
            events += [m for _, m in out if isinstance(m, EdgeEvent)]
            if any(e.kind == "retrain_start" for e in events):
                # wait for the background job so that the swap lands within this test
                retrainer.wait_idle(60)
        time.sleep(0.01)
        for _key, msg in core.poll_retrain(40):
            assert decode_any(encode(msg)) == msg
            events.append(msg)
    finally:
        retrainer.close()
    kinds = [e.kind for e in events]
    triggers = [e for e in events if e.kind == "trigger"]
    assert triggers and all(int(e.values["tick"]) >= 12 for e in triggers), kinds
    first = triggers[0]
    start = next(e for e in events if e.kind == "retrain_start")
    end = next(e for e in events if e.kind == "retrain_end")
    swap = next(e for e in events if e.kind == "swap")
    assert start.values["cause_tick"] == first.values["tick"]
    # the job trained on the detected layout, which holds D near its new place
    assert any(abs(o.cx_m - 1.0) < 0.15 and abs(o.cy_m + 0.6) < 0.15 for o in start.obstacles), (
        start.obstacles
    )
    assert (
        first.values["tick"]
        <= swap.values["start_tick"]
        <= swap.values["end_tick"]
        == swap.values["swap_tick"]
    )
    assert kinds.index("retrain_end") < kinds.index("swap")
    assert end.values["updates"] > 0
    assert not np.allclose(weights(policy.actor.state_dict()), w0)
    assert core.swaps >= 1 and core.policy_version == core.swaps


def test_safety_stop_sends_a_stop_and_schedules_a_few_trials_once_per_cooldown(s2, tiny_ckpt):
    settings = EdgeSettings(
        run="ss", scenario=s2, strategy="best", policy_path=tiny_ckpt, retrain_max_steps=30
    )
    policy = Policy.load(tiny_ckpt)
    retrainer = Retrainer(s2, tiny_ckpt, seed=0, settings=QUICK)
    core = EdgeCore(settings, policy=policy, boot=1, retrainer=retrainer)
    st = Stamper("ss", "r0", boot=1)
    aps = {a.id: Stamper("ss", a.id, boot=1) for a in s2.aps}
    laser = np.full(360, 3.5)
    laser[350:] = laser[:11] = 0.26  # a wall 26 cm ahead: any forward motion ends inside 25 cm
    pubs = []
    try:
        for tick in range(3):
            core.on_uplink(
                Uplink(
                    h=st.header(tick, "uplink"),
                    robot_id="r0",
                    odom_x_m=0.0,
                    odom_y_m=0.0,
                    odom_yaw_rad=0.0,
                    lv_mps=0.0,
                    av_radps=0.0,
                    imu_wz_radps=0.0,
                    imu_ax_mps2=0.0,
                    laser_n=360,
                    laser=float32_bin(laser),
                    camera_n=1920,
                    camera=float32_bin(np.full(1920, 100.0)),
                )
            )
            for ap, s in aps.items():
                core.on_link(
                    LinkState(
                        h=s.header(tick, "link/r0"),
                        ap_id=ap,
                        robot_id="r0",
                        snr_db=20.0,
                        associated=ap == "ap1",
                        outage=False,
                        in_handover=False,
                        until_tick=tick,
                    )
                )
            pubs += [m for _, m in core.process_tick(tick).publish]
    finally:
        retrainer.close()
    cmds = [m for m in pubs if type(m).__name__ == "Command"]
    # the 25 cm stop: lv 0 and the actor's turn kept (edge.policy.Decision), flagged stop
    assert len(cmds) == 3 and all(c.stop and c.lv_mps == 0.0 for c in cmds)
    stops = [m for m in pubs if isinstance(m, EdgeEvent) and m.kind == "safety_stop"]
    assert [int(e.values["tick"]) for e in stops] == [0, 1, 2]
    assert all(e.values["proposed_lv_mps"] > 0.0 for e in stops)
    starts = [m for m in pubs if isinstance(m, EdgeEvent) and m.kind == "retrain_start"]
    assert len(starts) == 1  # one job per 50-tick cooldown, not one per stopped tick
    assert starts[0].values["trials"] == 3 and "safety_stop" in starts[0].text
    assert core.safety_stops == 3


def test_the_twin_and_trigger_do_not_depend_on_how_serving_and_twin_work_interleave(s2):
    """The service runs Module 1 one frame at a time between polls; the twin must come out the same
    as when each tick's twin is built right after its commands."""
    run = "il"

    def run_edge(twin_every: int):
        core = EdgeCore(EdgeSettings(run=run, scenario=s2, strategy="best"), policy=None, boot=1)
        robot = Robot(s2, run)
        events = []
        for tick in range(24):
            if tick == 12:
                robot.world.move_obstacle("D", 1.0, -0.6)
            up, links = robot.frames(tick)
            core.on_uplink(up)
            for ls in links:
                core.on_link(ls)
            core.serve_tick(tick)
            if tick % twin_every == twin_every - 1:
                while core.twin_pending():  # slice by slice, as the service does
                    events += [m for _, m in core.twin_step()[0]]
        events += [m for _, m in core.update_twin()]
        return [
            (e.kind, e.h.tick, e.similarity, tuple((o.id, o.cx_m, o.cy_m, o.w_m, o.h_m) for o in e.obstacles))
            for e in events
            if e.kind in ("twin_instance", "similarity", "trigger")
        ]

    at_once, interleaved = run_edge(1), run_edge(3)
    assert any(k == "trigger" for k, *_ in at_once)
    assert interleaved == at_once


def test_an_actor_only_checkpoint_first_fits_its_fresh_critic_and_leaves_the_actor(s2, tmp_path):
    from edge.retrain import CRITIC_WARMUP_UPDATES

    env = DarwinEnv(s2)
    path = tmp_path / "actor_only.pt"
    new_agent(env, seed=2, hidden=(16, 16), batch_size=32).export_policy(path, policy_meta(env))
    w0 = weights(Policy.load(path).actor.state_dict())
    # no demonstrations (they clone the actor on purpose) and no guard: DDPG's own updates only
    rt = Retrainer(s2, path, seed=0, settings=replace(QUICK, demos=False, guard=False))
    try:
        rt.submit(job(s2, max_steps=80))
        assert rt.wait_idle(60)
        (res,) = rt.poll()
    finally:
        rt.close()
    assert res.ok and 0 < res.updates <= CRITIC_WARMUP_UPDATES
    assert rt.critic_only_updates == res.updates
    assert np.array_equal(weights(res.actor_state), w0)  # a random critic never moved the actor


def test_retrain_hold_ticks_swaps_at_a_fixed_tick_whatever_the_training_takes(s2, tiny_ckpt):
    def run_edge() -> tuple[int, int, int]:
        settings = EdgeSettings(
            run="hold",
            scenario=s2,
            strategy="best",
            policy_path=tiny_ckpt,
            retrain_max_steps=60,
            retrain_hold_ticks=3,
        )
        retrainer = Retrainer(s2, tiny_ckpt, seed=1, settings=QUICK)
        core = EdgeCore(settings, policy=Policy.load(tiny_ckpt), boot=1, retrainer=retrainer)
        robot = Robot(s2, "hold")
        events = []
        try:
            for tick in range(30):
                while core.holding(tick):  # what the service does before serving a held tick
                    events += [m for _, m in core.update_twin() + core.poll_retrain(core.last_tick)]
                    time.sleep(0.005)
                events += [m for _, m in core.poll_retrain(max(core.last_tick, 0))]
                if tick == 12:
                    robot.world.move_obstacle("D", 1.0, -0.6)
                up, links = robot.frames(tick)
                core.on_uplink(up)
                for ls in links:
                    core.on_link(ls)
                events += [m for _, m in core.process_tick(tick).publish]
        finally:
            retrainer.close()
        start = next(e for e in events if getattr(e, "kind", "") == "retrain_start")
        swap = next(e for e in events if getattr(e, "kind", "") == "swap")
        trigger = next(e for e in events if getattr(e, "kind", "") == "trigger")
        return trigger.h.tick, start.h.tick, swap.h.tick

    first, second = run_edge(), run_edge()
    trigger_tick, start_tick, swap_tick = first
    assert trigger_tick >= 12 and start_tick == trigger_tick
    assert swap_tick == start_tick + 3  # new weights serve tick start + 1 + 3
    assert second == first


def test_outage_risk_marks_floor_where_the_likely_ap_is_in_outage():
    # two APs on a 1 x 0.2 m strip of 5 cm cells: AP0 good west of x = 0.5 m, AP1 good east of it,
    # and each below lambda = 10 dB on the other side
    snr = np.zeros((20, 4, 2))
    snr[:10, :, 0], snr[:10, :, 1] = 15.0, 5.0
    snr[10:, :, 0], snr[10:, :, 1] = 5.0, 15.0
    risk = outage_risk(snr, 10.5, reach_m=0.1, cell_m=0.05)
    # a robot on AP0 that crosses x = 0.5 m is in outage until it is switched, which no command
    # can do from there: the cells within 0.1 m of the boundary are risky, the rest is not
    assert risk[8:12].all() and not risk[:8].any() and not risk[12:].any()
    snr[..., 1] = 10.2  # AP1 everywhere just above lambda, below the margin: all of the east side
    assert outage_risk(snr, 10.5, reach_m=0.1, cell_m=0.05)[10:].all()


def test_the_swap_rule_is_not_worse_on_arrivals_then_collisions_then_distance_left():
    cur = {"arrived": 2.0, "collided": 0.0, "left_m": 0.5}
    assert not_worse({"arrived": 2.0, "collided": 0.0, "left_m": 0.5}, cur)  # a tie: the new one
    assert not_worse({"arrived": 3.0, "collided": 0.0, "left_m": 0.9}, cur)
    assert not not_worse({"arrived": 1.0, "collided": 0.0, "left_m": 0.0}, cur)
    assert not not_worse({"arrived": 3.0, "collided": 1.0, "left_m": 0.0}, cur)
    assert not not_worse({"arrived": 2.0, "collided": 0.0, "left_m": 0.7}, cur)


@pytest.mark.skipif(not SHIPPED.exists(), reason=f"needs the shipped policy {SHIPPED}")
def test_shelf_moved_across_the_route_the_shipped_policy_retrains_to_go_around_it(s2):
    # The layout the e2e test (c) detects after `darwin obstacle move D --x 1.0 --y 0.0`, and r0
    # where the trigger finds it. The shipped (behaviour-cloned) actor parks in front of the shelf.
    torch.set_num_threads(1)
    layout = (Box("T1", -1.497, 1.009, 0.56, 0.77), Box("T3", 0.999, -0.004, 0.56, 0.77))
    at_trigger = Pose2D(0.16, -0.03, -0.9)  # r0's odometry pose at the trigger (tick 12-14)
    rt = Retrainer(s2, SHIPPED, seed=2)
    try:
        rt.submit(replace(job(s2, tick=14, layout=layout, max_steps=100), start=at_trigger))
        assert rt.wait_idle(180)
        (res,) = rt.poll()
    finally:
        rt.close()
    assert res.ok, res.error
    g = res.guard
    assert g["demo_arrived"] >= 0.5 * g["demo_trials"] and g["demo_pairs"] > 1000, g
    # from the robot's pose and where the serving actor takes it: the old actor never arrives,
    # the retrained one always does
    assert g["current_arrived"] == 0 and g["new_arrived"] == g["new_rollouts"] >= 3, g
    assert g["new_collided"] == 0 and res.winner == "new"
    assert not np.array_equal(weights(res.actor_state), weights(Policy.load(SHIPPED).actor.state_dict()))


@pytest.mark.skipif(not SHIPPED.exists(), reason=f"needs the shipped policy {SHIPPED}")
def test_the_guard_keeps_the_serving_actor_when_the_retrained_one_is_worse(s2, monkeypatch):
    # On S2's own layout the shipped actor arrives; a "training" that makes the actor stand still
    # must not be swapped in: the job hands back the serving weights and the agent returns to them.
    import edge.training

    torch.set_num_threads(1)

    def freeze_the_actor(agent, *args, **kwargs):
        with torch.no_grad():
            last = agent.actor.net[-1]
            last.weight.zero_()
            last.bias.zero_()
            last.bias[0] = -5.0  # lv output tanh(-5) ~ -1: 0 m/s
        return []

    monkeypatch.setattr(edge.training, "train_trials", freeze_the_actor)
    w0 = weights(Policy.load(SHIPPED).actor.state_dict())
    rt = Retrainer(s2, SHIPPED, seed=0, settings=RetrainSettings(demos=False, predict_steps=30))
    try:
        rt.submit(job(s2, tick=3, max_steps=100))
        assert rt.wait_idle(120)
        (res,) = rt.poll()
        assert res.ok, res.error
        assert res.winner == "current" and res.guard["new_won"] == 0.0
        assert res.guard["current_arrived"] == res.guard["current_rollouts"] >= 2
        assert res.guard["new_arrived"] == 0
        assert np.array_equal(weights(res.actor_state), w0)
        assert np.array_equal(weights(rt.copy_actor_state()), w0)
    finally:
        rt.close()
