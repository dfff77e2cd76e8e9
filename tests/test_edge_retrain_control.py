"""Retrain control: warm-up firings rebase only, triggers and safety stops submit once, holds,
the stall watch."""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import pytest

from edge.service import EdgeCore, EdgeSettings
from edge.twin_pipeline import Folded
from twin.scenario import Pose2D, load_scenario

FIRED = SimpleNamespace(
    similarity=0.4,
    against="reference",
    appeared=(),
    vanished=(),
    moved=("t3",),
    s_previous=0.9,
    s_reference=0.4,
)


class FakeRetrainer:
    """Records submissions; answers "started" for the first, "queued" after (one job at a time)."""

    def __init__(self) -> None:
        self.jobs: list = []
        self.running = None

    def submit(self, job) -> str:
        self.jobs.append(job)
        if self.running is None:
            self.running = job
            return "started"
        return "queued"

    def poll(self) -> list:
        return []

    @property
    def busy(self) -> bool:
        return self.running is not None


def make(retrainer=None, **kw) -> EdgeCore:
    sc = load_scenario("s2")
    settings = EdgeSettings(run="rc", scenario=sc, strategy="best", **kw)
    core = EdgeCore(settings, policy=None, boot=1, retrainer=retrainer)
    core.robots["r0"].pose = Pose2D(0.5, 0.5, 0.0)
    return core


def kinds(pub) -> list[str]:
    return [m.kind for _, m in pub]


def test_a_firing_in_the_warm_up_only_rebases_and_a_later_one_triggers():
    core = make()
    ctl = core.retraining
    assert kinds(ctl.on_twin(Folded(2, FIRED, None), first_tick=0)) == ["info"] and core.triggers == 0
    pub = ctl.on_twin(Folded(5, FIRED, None), first_tick=0)
    assert kinds(pub) == ["trigger", "info"] and core.triggers == 1
    assert "no policy to retrain" in pub[1][1].text  # no retrainer: reported, never acted on


def test_a_trigger_submits_one_job_on_the_twin_from_the_folded_poses():
    rt = FakeRetrainer()
    core = make(rt)
    poses = {"r0": Pose2D(1.0, 2.0, 0.5)}
    pub = core.retraining.on_twin(Folded(9, FIRED, poses), first_tick=0)
    assert kinds(pub) == ["trigger", "retrain_start"]
    (job,) = rt.jobs
    assert (job.cause, job.tick, job.robot_id, job.start) == ("trigger", 9, "r0", poses["r0"])
    assert job.budget_steps == core.settings.trigger_budget_steps
    assert kinds(core.retraining.on_twin(Folded(10, FIRED, poses), first_tick=0)) == ["trigger", "info"]


def test_a_safety_stop_asks_for_a_retraining_once_per_cooldown_when_its_tick_is_folded():
    rt = FakeRetrainer()
    core = make(rt, safety_retrain_cooldown_ticks=50)
    ctl, r0 = core.retraining, core.robots["r0"]
    assert kinds(ctl.on_safety_stop(7, r0, 0.2, 0.0)) == ["safety_stop"]
    ctl.on_safety_stop(8, r0, 0.2, 0.0)  # within the cooldown: reported, no second job
    assert core.safety_stops == 2 and rt.jobs == []
    assert ctl.on_twin(Folded(6, None, None), first_tick=0) == []  # the stop's tick not folded yet
    assert kinds(ctl.on_twin(Folded(7, None, None), first_tick=0)) == ["retrain_start"]
    (job,) = rt.jobs
    assert job.cause == "safety_stop" and job.budget_steps == core.settings.safety_budget_steps
    ctl.on_safety_stop(57, r0, 0.2, 0.0)
    ctl.on_twin(Folded(57, None, None), first_tick=0)
    assert len(rt.jobs) == 2


def test_holding_for_a_retraining_starts_at_the_request_and_held_ticks_count_once():
    core = make(FakeRetrainer(), hold_while_retraining=True)
    assert not core.holding_for_retrain
    core.retraining.submit(20, "trigger", 100, None)
    assert core.holding_for_retrain
    for tick in (21, 21, 22):
        core.retraining.note_held(tick)
    assert core.held_ticks == 2 and core.summary()["held_ticks"] == 2


def test_a_modelled_retraining_holds_the_tick_it_is_due_to_swap_before():
    core = make(FakeRetrainer())
    core = EdgeCore(
        replace(core.settings, retrain_hold_ticks=3), policy=None, boot=1, retrainer=core.retrainer
    )
    assert not core.holding(5)
    core.retraining.submit(4, "trigger", 100, None)  # started between ticks 4 and 5: swaps before 8
    assert not core.holding(7) and core.holding(8) and core.holding(9)


def watch(core, ticks, held=False, step_m=0.0):
    """Serve r0 at `ticks`, moving it `step_m` toward its target (2, 0) each tick; the events."""
    r0, pub = core.robots["r0"], []
    for tick in ticks:
        p = r0.pose
        r0.pose = Pose2D(p.x_m + step_m, p.y_m, p.yaw_rad)
        pub += core.retraining.on_progress(tick, [r0], held)
    return pub


def test_a_robot_without_progress_for_the_window_asks_for_one_retraining_from_where_it_stands():
    rt = FakeRetrainer()
    core = make(rt, stall_retrain_ticks=30)
    assert watch(core, range(0, 30)) == []  # the window starts at the first frame (tick 0)
    (ev,) = [m for _, m in watch(core, [30])]
    assert ev.kind == "stall" and ev.robot_id == "r0" and ev.values["window_ticks"] == 30
    assert ev.values["left_m"] == pytest.approx(math.hypot(1.5, 0.5))
    assert "retraining from where it stands" in ev.text and core.summary()["counts"]["stalls"] == 1
    assert rt.jobs == []  # submitted once the twin has folded tick 30, like a safety stop's
    poses = {"r0": core.robots["r0"].pose}
    assert kinds(core.retraining.on_twin(Folded(30, None, poses), first_tick=0)) == ["retrain_start"]
    (job,) = rt.jobs
    assert (job.cause, job.robot_id, job.start) == ("stall", "r0", poses["r0"])
    assert job.budget_steps == core.settings.safety_budget_steps
    # while that job runs the robot is waiting for it: no second stall, however long
    assert watch(core, range(31, 200)) == []


def test_progress_held_ticks_and_the_target_restart_the_stall_window():
    core = make(FakeRetrainer(), stall_retrain_ticks=30)
    # 0.11 m closer every 10 ticks (slow, but progress): never a stall
    assert watch(core, range(0, 100), step_m=0.011) == []
    assert watch(core, range(100, 200), held=True) == []  # held for a retraining: waiting on purpose
    assert kinds(watch(core, range(200, 231))) == ["stall"]  # the window restarted at tick 199
    arrived = make(FakeRetrainer(), stall_retrain_ticks=30)
    arrived.robots["r0"].pose = Pose2D(2.0, 0.1, 0.0)  # parked at the target is no stall
    assert watch(arrived, range(0, 400)) == []
    off = make(FakeRetrainer(), stall_retrain_ticks=0)
    assert watch(off, range(0, 1000)) == []
