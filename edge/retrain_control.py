"""Retrain control: what the edge asks of the background retrainer, and the swap of its weights.

A Module 2 firing (after the twin's warm-up) asks for `trigger_budget_steps` of RL in the twin
(Sec. 4.2's "one trial"); a safety stop, at most once per `safety_retrain_cooldown_ticks` per
robot, for `safety_budget_steps` ("a few trials"), submitted once the twin has folded in the
stop's tick so that the job trains on that tick's D_t whatever the interleaving; a robot that
stalls (no progress to its target for `stall_retrain_ticks`, see EdgeSettings) the same way, with
the safety budget. Between ticks
`poll` announces started jobs and swaps finished weights into the serving policy (atomic with
respect to inference: ticks are served by the same thread), then rebases Module 2 on the
instance it trained on. With `retrain_hold_ticks` a retraining is modelled as taking that many
ticks (lockstep runs with retraining stay reproducible); with `hold_while_retraining` the robots
are held from the request to the swap. The job itself is `edge.retrain.Retrainer`'s.

Pure: the retrainer's thread is the retrainer's; this only submits and polls.
"""

from __future__ import annotations

import math

import numpy as np

from edge.events import EdgeEvents, obstacles
from edge.policy import Policy
from edge.records import EdgeSettings, Published, RobotRecord
from edge.retrain import Retrainer, RetrainJob, RetrainResult
from edge.twin_pipeline import Folded, TwinPipeline
from proto.messages import EdgeEvent

STALL_PROGRESS_M = 0.10  # the stall watch: progress is coming this much closer to the target


class RetrainControl:
    """Requests, announcements, swaps and holds of the edge's retraining (see module doc)."""

    def __init__(
        self,
        settings: EdgeSettings,
        robots: dict[str, RobotRecord],
        events: EdgeEvents,
        twin: TwinPipeline,
        policy: Policy | None,
        retrainer: Retrainer | None,
    ) -> None:
        self.settings = settings
        self.robots = robots
        self.events = events
        self.twin = twin
        self.policy = policy
        self.retrainer = retrainer
        self.policy_version = 0
        self._announced: set[int] = set()  # id() of retrain jobs whose start was published
        self._job_start_tick: dict[int, int] = {}
        # (stop or stall tick, robot, cause): retrains to submit once the twin has folded that tick
        self._pending: list[tuple[int, str, str]] = []
        self._swap_at: dict[int, int] = {}  # retrain_hold_ticks: job id -> first tick on new weights
        self._held_results: list[RetrainResult] = []
        self._holding = False  # `hold_while_retraining`: a job was asked for, none has finished since
        self.released_tick: int | None = None  # the tick the last hold ended
        self._last_held_tick = -1

    def on_twin(self, folded: Folded, first_tick: int | None) -> Published:
        """A tick folded into D_t: its firing, then the safety stops waiting for that tick."""
        tick, fired, poses = folded
        pub: Published = []
        if fired is not None:
            pub.extend(self.on_trigger(tick, fired, poses, first_tick))
        while self._pending and self._pending[0][0] <= tick:
            _, rid, cause = self._pending.pop(0)
            pub.extend(self.submit(tick, cause, self.settings.safety_budget_steps, self.robots[rid], poses))
        return pub

    def note_held(self, tick: int) -> None:
        """A robot was held at `tick` (counted once per tick)."""
        if tick != self._last_held_tick:
            self._last_held_tick = tick
            self.events.counts["held_ticks"] += 1

    def on_trigger(self, tick: int, fired, poses: dict | None, first_tick: int | None) -> Published:
        s = self.settings
        text = (
            f"S={fired.similarity:.3f} < {s.trigger_tolerance} against {fired.against}; "
            f"appeared {list(fired.appeared)} vanished {list(fired.vanished)} moved {list(fired.moved)}"
        )
        values = {"tick": tick, "s_previous": fired.s_previous, "s_reference": fired.s_reference}
        if first_tick is None or tick < first_tick + s.trigger_warmup_ticks:
            # the twin being built is no change to settle: a move right after it must fire
            self.twin.trigger.end_cooldown()
            return [
                self.events.event(
                    tick,
                    "info",
                    text=f"twin warm-up (first {s.trigger_warmup_ticks} ticks served): reference rebased, no retrain; {text}",
                    values=values,
                )
            ]
        self.events.counts["triggers"] += 1
        pub = [
            self.events.event(
                tick, "trigger", text=text, similarity=float(np.clip(fired.similarity, 0, 1)), values=values
            )
        ]
        pub.extend(self.submit(tick, "trigger", s.trigger_budget_steps, None, poses))
        return pub

    def on_safety_stop(self, tick: int, r: RobotRecord, lv: float, av: float) -> Published:
        """A safety stop's event; at most once per cooldown per robot, a retraining is queued for
        when the twin has folded in this tick (`on_twin`)."""
        self.events.counts["safety_stops"] += 1
        pub = [
            self.events.event(
                tick,
                "safety_stop",
                r.rid,
                f"proposed lv={lv:.3f} m/s av={av:.3f} rad/s would come within 0.25 m of an obstacle (Sec. 4.2)",
                values={"tick": tick, "proposed_lv_mps": lv, "proposed_av_radps": av},
            )
        ]
        if tick - r.last_safety_retrain_tick >= self.settings.safety_retrain_cooldown_ticks:
            r.last_safety_retrain_tick = tick
            # submitted once the twin has folded in this tick (`on_twin`), so the job trains on
            # D_tick whatever the wall-clock interleaving of serving and twin work
            self._pending.append((tick, r.rid, "safety_stop"))
        return pub

    def on_progress(self, tick: int, served: list[RobotRecord], held: bool) -> Published:
        """The stall watch over the robots commanded at `tick` (EdgeSettings.stall_retrain_ticks):
        a robot's window restarts whenever it comes STALL_PROGRESS_M closer to its target, and
        while it is held, arrived, or a retraining runs or waits (it is waiting on purpose, or the
        job will change what it does). A full window without progress counts a stall and queues a
        retraining from where the robot stands, like a safety stop's."""
        window = self.settings.stall_retrain_ticks
        if window == 0 or self.retrainer is None:
            return []
        arrive_m = self.settings.scenario.robot_model.target_radius_m
        waiting = held or self.retrainer.busy or self._holding or bool(self._pending)
        pub: Published = []
        for r in served:
            if r.pose is None:
                continue
            left_m = math.hypot(r.pose.x_m - r.target.x_m, r.pose.y_m - r.target.y_m)
            if (
                waiting
                or r.progress_tick < 0
                or left_m <= arrive_m
                or left_m < r.progress_m - STALL_PROGRESS_M
            ):
                r.progress_m, r.progress_tick = left_m, tick
                continue
            if tick - r.progress_tick < window:
                continue
            came_m = r.progress_m - left_m
            r.progress_m, r.progress_tick = left_m, tick  # the next window starts now
            self.events.counts["stalls"] += 1
            self._pending.append((tick, r.rid, "stall"))
            pub.append(
                self.events.event(
                    tick,
                    "stall",
                    r.rid,
                    f"{came_m:+.2f} m closer to its target in {window} ticks ({left_m:.2f} m left): "
                    "retraining from where it stands",
                    values={"tick": tick, "left_m": left_m, "window_ticks": window},
                )
            )
        return pub

    def submit(
        self, tick: int, cause: str, budget_steps: int, robot: RobotRecord | None, poses: dict | None = None
    ) -> Published:
        """Ask the retrainer for `budget_steps` env steps of RL on D_tick, around `robot` (default: the first
        live robot) at its pose in `poses` (the snapshot of the tick's close)."""
        if self.retrainer is None:
            why = (
                "retraining is off (--no-retrain)"
                if self.policy is not None
                else "no policy to retrain (--policy none)"
            )
            return [
                self.events.event(
                    tick, "info", robot.rid if robot else "", f"{cause}: {why}", values={"tick": tick}
                )
            ]
        poses = poses if poses is not None else {rid: r.pose for rid, r in self.robots.items() if r.pose}
        if robot is None:
            # the robot to train around: the first live one with a pose
            robot = next((r for r in self.robots.values() if not r.dead and r.rid in poses), None)
        job = RetrainJob(
            cause=cause,
            tick=tick,
            layout=self.twin.instance.as_boxes(),
            budget_steps=budget_steps,
            robot_id=robot.rid if robot else "",
            start=poses.get(robot.rid) if robot else None,
            target=robot.target if robot else None,
            max_steps=self.settings.retrain_max_steps,
        )
        status = self.retrainer.submit(job)
        cooled = self.released_tick is None or tick - self.released_tick >= self.settings.hold_cooldown_ticks
        if status in ("started", "queued", "replaced") and cooled:
            self._holding = True
        if status == "started":
            return [self._retrain_started(tick, job)]
        return [
            self.events.event(
                tick,
                "info",
                job.robot_id,
                f"retrain for {cause} at tick {tick} {status} behind the running one",
                values={"tick": tick},
            )
        ]

    def _retrain_started(self, tick: int, job: RetrainJob) -> tuple[str, EdgeEvent]:
        self._announced.add(id(job))
        self._job_start_tick[id(job)] = tick
        if self.settings.retrain_hold_ticks is not None:
            self._swap_at[id(job)] = tick + 1 + self.settings.retrain_hold_ticks
        return self.events.event(
            tick,
            "retrain_start",
            job.robot_id,
            f"{job.cause}: RL fine-tuning for up to {job.budget_steps} env steps on {len(job.layout)} "
            "detected obstacle(s)",
            values={
                "tick": tick,
                "cause_tick": job.tick,
                "budget_steps": job.budget_steps,
                "obstacles": len(job.layout),
            },
            obstacles=obstacles(job.layout),
        )

    def poll(self, tick: int, last_tick: int) -> Published:
        """Between ticks: announce started jobs, swap finished weights in (atomic w.r.t. inference)."""
        if self.retrainer is None:
            return []
        pub: Published = []
        hold = self.settings.retrain_hold_ticks
        for res in self.retrainer.poll():
            if hold is None:
                pub.extend(self._finish(tick, res))
            else:
                self._held_results.append(res)
        if hold is not None:
            # modelled retraining time: weights swap in right before tick start + hold is served
            next_tick = last_tick + 1
            keep = []
            for res in self._held_results:
                if self._swap_at.get(id(res.job), next_tick) <= next_tick:
                    pub.extend(self._finish(tick, res))
                else:
                    keep.append(res)
            self._held_results = keep
        running = self.retrainer.running
        if running is not None and id(running) not in self._announced:
            pub.append(self._retrain_started(tick, running))
        return pub

    def holding(self, tick: int) -> bool:
        """With `retrain_hold_ticks`: tick `tick` may not be served before every job due to swap
        by it has finished (lockstep: the retraining takes exactly that many ticks of sim time)."""
        if self.settings.retrain_hold_ticks is None or self.retrainer is None:
            return False
        # the twin of earlier ticks first: a trigger it raises must start its job on time
        if self.twin.waits_before(tick):
            return True
        return any(at <= tick for at in self._swap_at.values())

    @property
    def holding_for_retrain(self) -> bool:
        """`hold_while_retraining` and no job has finished since one was asked for: robots get
        (0, 0). The first job to finish (swapped in, or failed) releases them, even if a newer one
        waits: a held robot's twin keeps changing a little (odometry heading drift at rest moves
        the boxes it registers), so waiting for every re-trigger could hold it for good."""
        return self.settings.hold_while_retraining and self._holding

    def _finish(self, tick: int, res: RetrainResult) -> Published:
        job = res.job
        if self._holding:
            self._holding, self.released_tick = False, tick
        self._swap_at.pop(id(job), None)
        start_tick = self._job_start_tick.pop(id(job), tick)
        self._announced.discard(id(job))
        values = {
            "tick": tick,
            "cause_tick": job.tick,
            "start_tick": start_tick,
            "end_tick": tick,
            "wall_s": res.wall_s,
            "trials": res.trials_done,
            "env_steps": res.env_steps,
            "updates": res.updates,
            "held_ticks": self.events.counts["held_ticks"],
        }
        if not res.ok or res.actor_state is None:
            self.events.counts["retrains_failed"] += 1
            return [
                self.events.error(
                    tick,
                    f"retrain for {job.cause} at tick {job.tick} failed: {res.error}",
                    job.robot_id,
                    "retrain",
                )
            ]
        pub = [
            self.events.event(
                tick,
                "retrain_end",
                job.robot_id,
                f"{job.cause}: {res.env_steps} env steps ({res.trials_done} twin trials), {res.updates} updates "
                f"in {res.wall_s:.2f} s",
                values=values,
            )
        ]
        assert self.policy is not None
        self.policy.actor.load_state_dict(res.actor_state)
        self.policy.actor.eval()
        self.policy_version += 1
        self.events.counts["swaps"] += 1
        # the policy now in use was trained on this layout: Module 2 compares against it from now on
        self.twin.trigger.rebase(tuple(self.twin.instance.confirmed()))
        pub.append(
            self.events.event(
                tick,
                "swap",
                job.robot_id,
                f"policy v{self.policy_version} in use from tick {tick + 1} (retrained after {job.cause} at tick {job.tick}; "
                f"{res.winner} actor kept: new {res.guard.get('new_arrived', 0):.0f} vs serving "
                f"{res.guard.get('current_arrived', 0):.0f} arrivals of {res.guard.get('new_rollouts', 0):.0f} twin rollouts)",
                values={**values, **res.guard, "swap_tick": tick, "version": self.policy_version},
            )
        )
        return pub
