"""Background retraining (Sec. 4.2) by RL with a tiny policy and tiny budgets: jobs, queueing,
failures, the guard, and the edge's trigger -> retrain -> atomic swap path (and the demo's hold)
on frames rendered by the real world model."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from edge.env import DarwinEnv
from edge.learner import LearnerConfig, make_learner
from edge.policy import Policy
from edge.retrain import Retrainer, RetrainJob, RetrainSettings, not_worse, outage_risk, try_again
from edge.service import EdgeCore, EdgeSettings
from proto import keys
from proto.codec import decode_any, encode
from proto.messages import EdgeEvent, LinkBatch, Uplink, float32_bin
from proto.stamp import Stamper
from tests.helpers import link_batch
from twin.scenario import Box, Point2D, Pose2D, load_scenario
from twin.world import World

# Mechanics tests: a job predicts, trains by RL in chunks, scores and guards, but briefly.
QUICK = RetrainSettings(
    warmup_steps=40,
    critic_warmup_updates=10,
    chunk_steps=60,
    batch_size=32,
    predict_steps=20,
    rollout_max_steps=80,
    stop_when_perfect=False,
    attempts=1,  # one fine-tune per job (the retries have a test of their own)
)
BUDGET = 120  # env steps per job in these tests


@pytest.fixture(scope="module")
def s2():
    return load_scenario("s2")


@pytest.fixture(scope="module")
def tiny_ckpt(s2, tmp_path_factory):
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("policy") / "tiny.pt"
    lr = make_learner(DarwinEnv(s2), LearnerConfig(net_arch=(16, 16), batch_size=32, seed=0, device="cpu"))
    lr.write_policy(path, best=False)
    return path


def edge_settings(run: str, policy_path, **kw) -> EdgeSettings:
    """An edge on S2 with the tiny policy and the test budget."""
    base = dict(
        strategy="best", policy_path=policy_path, seed=1, retrain_max_steps=60, trigger_budget_steps=BUDGET
    )
    return EdgeSettings(run=run, scenario=load_scenario("s2"), **{**base, **kw})


def weights(sd) -> np.ndarray:
    return np.concatenate([v.detach().numpy().ravel() for v in sd.values()])


def job(s2, tick=10, budget=BUDGET, layout=None, max_steps=60) -> RetrainJob:
    return RetrainJob(
        cause="trigger",
        tick=tick,
        layout=tuple(s2.obstacles) if layout is None else layout,
        budget_steps=budget,
        robot_id="r0",
        start=Pose2D(0.0, 0.0, 0.0),
        target=Point2D(2.0, 0.0),
        max_steps=max_steps,
    )


def test_rl_on_a_detected_layout_updates_the_weights_in_the_background_within_its_budget(s2, tiny_ckpt):
    before = Policy.load(tiny_ckpt)
    w0 = weights(before.actor.state_dict())
    moved = (Box("T1", -1.5, 1.0, 0.56, 0.77), Box("T2", 1.0, 0.0, 0.56, 0.77))  # D across the route
    rt = Retrainer(s2, tiny_ckpt, seed=3, settings=replace(QUICK, guard=False))
    try:
        assert rt.serving_state() is None
        rt.warm(block=True)  # the serving policy is loaded before any job
        assert np.array_equal(weights(rt.serving_state()), w0)
        assert rt.submit(job(s2, layout=moved)) == "started"
        # inference goes on in this thread while the worker trains
        obs = np.zeros(before.obs_dim, dtype=np.float32)
        served = 0
        while rt.busy and served < 10_000:
            before.raw(obs)
            served += 1
        assert rt.wait_idle(120)
        (res,) = rt.poll()
    finally:
        rt.close()
    assert res.ok, res.error
    # the budget is env steps of RL (warm-up included), scored every chunk: 2 chunks of 60
    assert res.env_steps == BUDGET and res.updates > 0 and res.winner == "new"
    assert [r["env_steps"] for r in res.rows] == [60, 120]
    assert res.guard["anchors"] >= 1 and res.guard["budget_steps"] == BUDGET
    assert 0.0 < res.setup_s < res.wall_s  # building the twin envs is part of the job, training the rest
    assert served > 0
    w1 = weights(res.actor_state)
    assert w1.shape == w0.shape and not np.allclose(w0, w1)
    # the result is a private copy: loading it changes a live policy exactly to those weights
    before.actor.load_state_dict(res.actor_state)
    assert np.array_equal(weights(before.actor.state_dict()), w1)
    # and the next job starts from what the edge now serves, with the critic that trained it
    assert np.array_equal(weights(rt.serving_state()), w1)
    assert rt.poll() == []
    assert before.critic is not None and res.guard["critic_from_policy"] == 1.0
    assert set(rt._serving.critic) == set(before.critic)
    assert not np.allclose(weights(rt._serving.critic), weights(before.critic))


def test_the_first_updates_fit_the_critic_alone_and_leave_the_actor(s2, tiny_ckpt):
    w0 = weights(Policy.load(tiny_ckpt).actor.state_dict())
    settings = replace(QUICK, guard=False, critic_warmup_updates=10_000)
    res, _ = run_job(tiny_ckpt, job(s2), settings)
    assert res.ok and res.updates > 0
    assert np.array_equal(weights(res.actor_state), w0)  # a fresh critic never moved the actor
    # nothing RL-trained to hand back: no candidate was scored, the serving weights stay
    assert res.rows == [] and res.winner == "current"


def test_the_job_trains_near_the_robot_on_the_detected_boxes_only(s2, tiny_ckpt, monkeypatch):
    # The twin env of a job is built from the job's layout (the detected boxes), never the true
    # one, and most of its trials start near the robot and go to the robot's target.
    import edge.env

    built, resets = [], []
    real_init, real_reset = edge.env.DarwinEnv.__init__, edge.env.DarwinEnv.reset

    def init(self, sc, layout=None, config=None, robot_id=None):
        built.append(tuple(layout))
        real_init(self, sc, layout, config, robot_id)

    def reset(self, *, seed=None, options=None):
        resets.append(options)
        return real_reset(self, seed=seed, options=options)

    monkeypatch.setattr(edge.env.DarwinEnv, "__init__", init)
    monkeypatch.setattr(edge.env.DarwinEnv, "reset", reset)
    detected = (Box("T7", -1.45, 0.95, 0.6, 0.8), Box("T9", 1.0, 0.6, 0.56, 0.77))
    rt = Retrainer(s2, tiny_ckpt, seed=5, settings=replace(QUICK, local_share=1.0, predict_steps=0))
    try:
        rt.submit(replace(job(s2, layout=detected, budget=200, max_steps=20), start=Pose2D(-1.0, -0.5, 0.3)))
        assert rt.wait_idle(120)
        (res,) = rt.poll()
    finally:
        rt.close()
    assert res.ok, res.error
    assert built and all(b == detected for b in built)
    local = [o for o in resets if o and "start" in o]
    assert len(local) >= 5  # 200 steps of 20-step trials
    for o in local:
        assert abs(o["start"].x_m + 1.0) <= 0.25 + 1e-9 and abs(o["start"].y_m + 0.5) <= 0.25 + 1e-9
        assert o["target"] == Point2D(2.0, 0.0)


def test_jobs_while_busy_queue_and_the_newest_replaces_the_waiting_one(s2, tiny_ckpt):
    rt = Retrainer(s2, tiny_ckpt, seed=0, settings=QUICK)
    try:
        assert rt.submit(job(s2, tick=1)) == "started"
        assert rt.submit(job(s2, tick=2)) == "queued"
        assert rt.submit(job(s2, tick=3)) == "replaced"
        assert rt.wait_idle(120)
        results = rt.poll()
    finally:
        rt.close()
    assert [r.job.tick for r in results] == [1, 3]
    assert all(r.ok for r in results)
    assert all(r.env_steps == BUDGET for r in results)  # each job has its own budget
    with pytest.raises(ValueError, match="at least one env step"):
        rt.submit(job(s2, budget=0))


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

    def frames(self, tick: int) -> tuple[Uplink, list[LinkBatch]]:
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
        links = [link_batch(st, tick, ap, associated=ap == "ap1") for ap, st in self.aps.items()]
        return up, links

    def feed(self, core: EdgeCore, tick: int, move_tick: int = 12) -> None:
        """Tick `tick`'s frames into `core`; at `move_tick` someone moves shelf D half a metre
        toward the robot's path first."""
        if tick == move_tick:
            self.world.move_obstacle("D", 1.0, -0.6)
        up, links = self.frames(tick)
        core.on_uplink(up)
        for batch in links:
            core.on_links(batch)


def test_edge_trigger_retrains_on_the_detected_layout_and_swaps_between_ticks(s2, tiny_ckpt):
    torch.set_num_threads(1)
    settings = edge_settings("rt", tiny_ckpt)
    policy = Policy.load(tiny_ckpt)
    w0 = weights(policy.actor.state_dict())
    retrainer = Retrainer(s2, tiny_ckpt, seed=1, settings=replace(QUICK, guard=False))
    core = EdgeCore(settings, policy=policy, boot=1, retrainer=retrainer)
    robot = Robot(s2, "rt")
    events = []
    try:
        for tick in range(40):
            robot.feed(core, tick)
            assert core.complete(tick, ("ap1", "ap2"))
            out = core.process_tick(tick).publish + core.poll_retrain(tick)
            for key, msg in out:  # everything the edge publishes survives the strict codec
                assert decode_any(encode(msg), robot_id=keys.parse(key).robot_id) == msg
            events += [m for _, m in out if isinstance(m, EdgeEvent)]
            if any(e.kind == "retrain_start" for e in events):
                # wait for the background job so that the swap lands within this test
                retrainer.wait_idle(120)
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
    assert end.values["updates"] > 0 and end.values["env_steps"] == BUDGET
    assert start.values["budget_steps"] == BUDGET
    assert not np.allclose(weights(policy.actor.state_dict()), w0)
    assert core.swaps >= 1 and core.policy_version == core.swaps


def test_safety_stop_sends_a_stop_and_schedules_a_larger_budget_once_per_cooldown(s2, tiny_ckpt):
    settings = EdgeSettings(
        run="ss",
        scenario=s2,
        strategy="best",
        policy_path=tiny_ckpt,
        retrain_max_steps=30,
        trigger_budget_steps=BUDGET,
        safety_budget_steps=2 * BUDGET,
    )
    policy = Policy.load(tiny_ckpt)
    retrainer = Retrainer(s2, tiny_ckpt, seed=0, settings=QUICK)
    core = EdgeCore(settings, policy=policy, boot=1, retrainer=retrainer)
    st = Stamper("ss", "r0", boot=1)
    aps = {a.id: Stamper("ss", a.id, boot=1) for a in s2.aps}
    laser = np.full(360, 3.5)
    laser[300:] = laser[:61] = 0.255  # a wall 25.5 cm ahead, +-60 deg: any forward motion ends inside 25 cm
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
                core.on_links(link_batch(s, tick, ap, associated=ap == "ap1"))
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
    assert starts[0].values["budget_steps"] == 2 * BUDGET and "safety_stop" in starts[0].text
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
            robot.feed(core, tick)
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


def test_retrain_hold_ticks_swaps_at_a_fixed_tick_whatever_the_training_takes(s2, tiny_ckpt):
    def run_edge() -> tuple[int, int, int]:
        settings = EdgeSettings(
            run="hold",
            scenario=s2,
            strategy="best",
            policy_path=tiny_ckpt,
            retrain_max_steps=60,
            retrain_hold_ticks=3,
            trigger_budget_steps=BUDGET,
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
                robot.feed(core, tick)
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


def test_a_job_tries_again_only_while_no_candidate_beats_the_serving_actor():
    def sc(arrived, collided=0.0, own=1.0):
        return {"arrived": arrived, "collided": collided, "left_m": 1.0, "rollouts": 5.0, "own_arrived": own}

    assert try_again(sc(0.0), sc(0.0)) and try_again(sc(2.0), sc(3.0))  # no better than serving
    assert not try_again(sc(4.0), sc(3.0)) and not try_again(sc(3.0), sc(0.0))  # an improvement
    assert try_again(sc(1.0), sc(0.0))  # better, but fails from most anchors: no fix
    assert not try_again(sc(5.0), sc(5.0))  # every anchor, no collision: nothing to gain
    assert try_again(sc(5.0, collided=1.0), sc(5.0))
    assert not try_again({}, {})  # no anchors: nothing to judge a retry by
    # better than serving from most anchors, but not from where the robot stands: no fix for it
    assert try_again(sc(4.0, own=0.0), sc(0.0, own=0.0)) and not try_again(sc(4.0), sc(0.0, own=0.0))
    # from the exact pose but not from each jittered copy of it (own_arrived is their share)
    assert try_again(sc(4.0, own=0.8), sc(0.0)) and try_again(sc(5.0, own=0.8), sc(5.0))


def test_a_candidate_is_perfect_only_from_every_anchor_and_every_copy_of_the_robots_pose():
    from edge.retrain_job import perfect

    full = {"arrived": 5.0, "collided": 0.0, "left_m": 0.0, "rollouts": 5.0, "own_arrived": 1.0}
    assert perfect(full) and not perfect({})
    assert not perfect({**full, "own_arrived": 0.8})  # a copy 0.1 rad off the robot's pose fails
    assert not perfect({**full, "arrived": 4.0}) and not perfect({**full, "collided": 1.0})


def test_the_robots_own_pose_is_scored_from_jittered_copies_of_it(s2, monkeypatch):
    import edge.retrain_job as rj

    core = DarwinEnv(s2).core
    origin, other = Pose2D(0.5, 0.2, 0.3), Pose2D(1.0, 1.0, 0.0)
    copies = rj.jittered_poses(origin, 4, seed=7)
    assert copies == rj.jittered_poses(origin, 4, seed=7) and copies != rj.jittered_poses(origin, 4, seed=8)
    for c in copies:
        assert abs(c.x_m - origin.x_m) <= rj.OWN_JITTER_M and abs(c.y_m - origin.y_m) <= rj.OWN_JITTER_M
        assert 0 < abs(c.yaw_rad - origin.yaw_rad) <= rj.OWN_JITTER_RAD
    driven = []

    def rollout(core, act, rid, start, target, seed):  # arrives from the given poses, except copy 2
        driven.append(start)
        ok = start != copies[2]
        return ok, False, 0.0 if ok else 0.5

    monkeypatch.setattr(rj, "_rollout", rollout)
    s = rj.guard_score(core, None, "r0", [origin, other], Point2D(2.0, 0.0), seed=7, own_copies=4)
    assert driven == [origin, other, *copies]  # the anchors, then the copies of anchor 0
    # arrivals count the anchors only; own_arrived is the share of the own pose and its copies
    assert s["arrived"] == 2.0 and s["rollouts"] == 2.0 and s["left_m"] == 0.0
    assert s["own_arrived"] == 4 / 5 and s["own_rollouts"] == 5.0
    driven.clear()
    assert rj.guard_score(core, None, "r0", [origin], Point2D(2.0, 0.0), seed=7)["own_arrived"] == 1.0
    assert driven == [origin]  # no copies asked: the exact pose alone
    # a robot 16 cm from a shelf: copies moved within the 15 cm clearance are left out, not driven
    box = core.layout[0]
    near = Pose2D(box.x_max_m + 0.16, 0.5 * (box.y_min_m + box.y_max_m), 0.0)
    assert rj._free(core, near)
    driven.clear()
    s = rj.guard_score(core, None, "r0", [near], Point2D(2.0, 0.0), seed=3, own_copies=20)
    assert all(rj._free(core, p) for p in driven) and 1 < len(driven) < 21
    assert s["own_rollouts"] == len(driven) and s["own_arrived"] == 1.0


def test_candidates_rank_the_robots_own_pose_first_then_arrivals_collisions_distance():
    from edge.retrain_job import _score_key

    def sc(arrived, own, collided=0.0, left_m=1.0):
        return {
            "arrived": arrived,
            "collided": collided,
            "left_m": left_m,
            "rollouts": 5.0,
            "own_arrived": own,
        }

    ranked = sorted([sc(4.0, 0.0), sc(2.0, 1.0), sc(3.0, 1.0, collided=1.0), sc(3.0, 1.0)], key=_score_key)
    assert ranked[::-1] == [sc(3.0, 1.0), sc(3.0, 1.0, collided=1.0), sc(2.0, 1.0), sc(4.0, 0.0)]
    assert _score_key(sc(3.0, 1.0, left_m=0.2)) > _score_key(sc(3.0, 1.0, left_m=0.4))


def test_a_job_whose_candidates_do_not_beat_the_serving_actor_fine_tunes_again(s2, tiny_ckpt):
    # the tiny policy arrives from no anchor, nor does any of its candidates: every attempt runs
    res, _ = run_job(tiny_ckpt, job(s2), replace(QUICK, attempts=2))
    assert res.ok and res.guard["attempts"] == 2.0
    assert res.env_steps == 2 * BUDGET  # the budget is per attempt
    assert [(r["attempt"], r["env_steps"]) for r in res.rows] == [(0, 60), (0, 120), (1, 60), (1, 120)]
    assert all(r["arrived"] <= res.guard["current_arrived"] for r in res.rows)
    one, _ = run_job(tiny_ckpt, job(s2), QUICK)
    assert one.guard["attempts"] == 1.0 and one.env_steps == BUDGET
    # attempt 0 is the job of one attempt: the same candidates, scored the same
    assert res.rows[:2] == [{**r, "attempt": 0} for r in one.rows]


def test_the_swap_rule_is_not_worse_on_arrivals_then_collisions_then_distance_left():
    cur = {"arrived": 2.0, "collided": 0.0, "left_m": 0.5}
    assert not_worse({"arrived": 2.0, "collided": 0.0, "left_m": 0.5}, cur)  # a tie: the new one
    assert not_worse({"arrived": 3.0, "collided": 0.0, "left_m": 0.9}, cur)
    assert not not_worse({"arrived": 1.0, "collided": 0.0, "left_m": 0.0}, cur)
    assert not not_worse({"arrived": 3.0, "collided": 1.0, "left_m": 0.0}, cur)
    assert not not_worse({"arrived": 2.0, "collided": 0.0, "left_m": 0.7}, cur)


def run_job(ckpt, one: RetrainJob, settings: RetrainSettings) -> tuple:
    """One job to its end on a fresh retrainer (closed): (result, retrainer)."""
    rt = Retrainer(load_scenario("s2"), ckpt, seed=0, settings=settings)
    try:
        rt.submit(one)
        assert rt.wait_idle(120)
        (res,) = rt.poll()
    finally:
        rt.close()
    return res, rt


def scripted_scores(monkeypatch, arrived: list[float]):
    """guard_score returns these arrivals in call order (the first call scores the serving actor)
    and records each scored actor's output on a fixed state."""
    import edge.retrain

    calls = []

    def score(core, act, rid, starts, target, seed, own_copies=0):
        out = act(np.zeros((1, core.obs_dim), dtype=np.float32))[0].copy()
        a = arrived[min(len(calls), len(arrived) - 1)]
        calls.append(out)
        return {
            "arrived": a,
            "collided": 0.0,
            "left_m": 1.0 - 0.1 * a,
            "rollouts": 3.0,
            "own_arrived": float(a > 0),
        }

    monkeypatch.setattr(edge.retrain, "guard_score", score)
    return calls


def test_the_guard_keeps_the_serving_actor_when_no_candidate_is_as_good(s2, tiny_ckpt, monkeypatch):
    calls = scripted_scores(monkeypatch, [3.0, 1.0, 2.0])  # serving 3/3; candidates 1/3, 2/3
    w0 = weights(Policy.load(tiny_ckpt).actor.state_dict())
    res, rt = run_job(tiny_ckpt, job(s2, tick=3), QUICK)
    assert res.ok, res.error
    assert len(calls) == 3  # the serving actor, then one candidate per chunk
    assert res.winner == "current" and res.guard["new_won"] == 0.0
    assert res.guard["current_arrived"] == 3.0 and res.guard["new_arrived"] == 2.0  # the best candidate
    assert np.array_equal(weights(res.actor_state), w0)
    assert np.array_equal(weights(rt.serving_state()), w0)
    # the serving actor keeps its own critic, not the losing job's
    assert np.array_equal(weights(rt._serving.critic), weights(Policy.load(tiny_ckpt).critic))


def test_the_best_scored_candidate_is_handed_back_not_the_last(s2, tiny_ckpt, monkeypatch):
    calls = scripted_scores(monkeypatch, [0.0, 1.0, 3.0, 2.0])  # serving 0; chunks 1, 3, 2
    # chunks of 40 steps: the first (the 40-step warm-up, no update) is not scored
    res, rt = run_job(tiny_ckpt, job(s2, tick=4, budget=160), replace(QUICK, chunk_steps=40))
    assert res.ok and res.winner == "new" and len(calls) == 4
    assert [r["arrived"] for r in res.rows] == [1.0, 3.0, 2.0]
    handed = Policy.load(tiny_ckpt)
    handed.actor.load_state_dict(res.actor_state)
    out = handed.raw(np.zeros((1, handed.obs_dim), dtype=np.float32))[0]
    assert np.allclose(out, calls[2], atol=1e-6) and not np.allclose(out, calls[3], atol=1e-6)


def test_a_perfect_candidate_ends_the_job_before_its_budget(s2, tiny_ckpt, monkeypatch):
    scripted_scores(monkeypatch, [0.0, 3.0])  # the first candidate arrives from every anchor
    res, rt = run_job(tiny_ckpt, job(s2, tick=5, budget=600), replace(QUICK, stop_when_perfect=True))
    assert res.ok and res.winner == "new" and res.env_steps == QUICK.chunk_steps


def test_hold_while_retraining_holds_the_robot_from_the_trigger_to_the_swap(s2, tiny_ckpt):
    torch.set_num_threads(1)
    settings = edge_settings("hd", tiny_ckpt, hold_while_retraining=True)
    policy = Policy.load(tiny_ckpt)
    retrainer = Retrainer(s2, tiny_ckpt, seed=1, settings=replace(QUICK, guard=False))
    core = EdgeCore(settings, policy=policy, boot=1, retrainer=retrainer)
    robot = Robot(s2, "hd")
    log = []  # (tick, lv, av, holding) per command, and the swap tick
    swap_tick = None
    try:
        for tick in range(40):
            for _, m in core.poll_retrain(max(core.last_tick, 0)):
                if isinstance(m, EdgeEvent) and m.kind == "swap":
                    swap_tick = tick
            robot.feed(core, tick)
            out = core.process_tick(tick).publish
            log += [(tick, m.lv_mps, m.av_radps) for _, m in out if type(m).__name__ == "Command"]
            if tick == 30:
                assert retrainer.wait_idle(120)  # the swap lands before tick 31
    finally:
        retrainer.close()
    held = [t for t, lv, av in log if lv == 0.0 and av == 0.0]
    assert swap_tick is not None and held, (swap_tick, log)
    # held from the tick after the trigger's job was asked for until the swap, and only then
    assert held == list(range(held[0], swap_tick)) and 12 <= held[0] <= 20
    assert core.held_ticks == len(held) and core.summary()["held_ticks"] == len(held)
    assert all((lv, av) != (0.0, 0.0) for t, lv, av in log if t >= swap_tick)
    # a re-trigger soon after the release does not hold the robot again (hold_cooldown_ticks)
    assert core.retraining.released_tick == swap_tick - 1 and not core.holding_for_retrain
    core.retrainer = type("Started", (), {"submit": lambda self, job: "started"})()
    core.retraining.submit(swap_tick + 10, "trigger", BUDGET, None)
    assert not core.holding_for_retrain
    core.retraining.submit(swap_tick - 1 + settings.hold_cooldown_ticks, "trigger", BUDGET, None)
    assert core.holding_for_retrain  # a later change holds it again


def test_the_demo_story_reads_each_step_from_the_run_messages():
    from proto.messages import RobotTruth, WorldLayout
    from scenarios.cmd_demo import DemoStory

    st = Stamper("demo", "x", boot=1)
    story = DemoStory()

    def ev(tick, kind, **kw):
        return EdgeEvent(h=st.header(tick, "event"), kind=kind, **kw)

    def truth(tick, x, reached=False):
        return RobotTruth(
            h=st.header(tick, "truth"),
            robot_id="r0",
            x_m=x,
            y_m=0.0,
            yaw_rad=0.0,
            lv_mps=0.2,
            av_radps=0.0,
            collided=False,
            reached=reached,
        )

    for t in range(40, 46):  # r0 crosses a dead zone: outage on its AP, the gate drops its frames
        story.feed(link_batch(st, t, "ap1", snr_db=5.0, outage=True))
        story.feed(ev(t, "frame_dropped", robot_id="r0", text="uplink:outage"))
    story.feed(WorldLayout(h=st.header(0, "world"), revision=1, obstacles=[]))
    text, whole = story.report()
    assert not whole and "MISSING" in text  # nothing after the dead zone yet
    story.feed(WorldLayout(h=st.header(90, "world"), revision=2, obstacles=[], cause="move D"))
    story.feed(ev(92, "trigger", similarity=0.3))
    story.feed(ev(92, "retrain_start"))
    story.feed(ev(400, "retrain_end", values={"env_steps": 1250.0, "updates": 1050.0, "wall_s": 30.0}))
    story.feed(
        ev(
            400,
            "swap",
            values={
                "new_won": 1.0,
                "new_arrived": 5.0,
                "current_arrived": 5.0,
                "new_rollouts": 5.0,
                "version": 1.0,
                "held_ticks": 307.0,
            },
        )
    )
    story.feed(truth(401, 0.2))
    story.feed(truth(500, 2.0, reached=True))
    steps = story.steps()
    assert [done for _, done, _ in steps] == [True] * 5, steps
    assert "ticks 40-45" in steps[0][2] and "dropped 6" in steps[0][2]
    assert "2 tick(s) after the move" in steps[2][2] and "held 307 ticks" in steps[3][2]
    assert "100 ticks on the new policy" in steps[4][2] and "new policy v1" in steps[3][2]
    # the guard keeping the serving policy is a retraining that ran and was judged, said so, but
    # the story's swap (and the route on the new policy) is then missing
    kept = DemoStory()
    for m in (
        WorldLayout(h=st.header(0, "world"), revision=1, obstacles=[]),
        WorldLayout(h=st.header(9, "world"), revision=2, obstacles=[], cause="move D"),
        ev(10, "trigger"),
        ev(10, "retrain_start"),
        ev(20, "retrain_end"),
        ev(20, "swap", values={"new_won": 0.0}),
    ):
        kept.feed(m)
    kept.feed(truth(30, 2.0, reached=True))
    (_, done, what), (_, done5, what5) = kept.steps()[3:5]
    assert not done and "serving policy kept" in what, what
    assert not done5 and "on the serving policy the guard kept" in what5, what5
