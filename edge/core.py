"""`EdgeCore`: the edge's per-tick work on decoded messages, one job per module, tied together here.

| job | module |
|---|---|
| settings and the per-robot record the jobs share | `edge.records` |
| the link gate (pure, named drop reasons) | `edge.gate` |
| the lockstep tick book: ready, complete, missing, the ack's gaps | `edge.tickbook` |
| Module 3 serving: state, actor, decision, commands | `edge.serving` |
| Modules 1-2: localization, detection, twin instance, trigger | `edge.twin_pipeline` |
| retrain control: requests, swaps, holds | `edge.retrain_control` |
| events, errors, acks and the counters | `edge.events` |

A tick, in order: `on_links` / `on_uplink` as messages arrive; `serve_robots` for each robot as
soon as the tick book says it is ready (gate, then Module 3); `serve_tick` closes the tick
(everyone left, the ack); `twin_step` then folds the tick into the twin in slices, and hands a
firing to retrain control; `poll_retrain` between ticks swaps retrained weights in. Every call
returns the messages to publish; nothing here opens a session or reads a clock except
`time.perf_counter` for the stage timings it reports. `edge.service.EdgeService` is the shell.
"""

from __future__ import annotations

import time
from typing import Any

from edge import gate as gate_mod
from edge.events import EdgeEvents
from edge.gate import Gate, GateResult
from edge.policy import Policy
from edge.records import EdgeSettings, Published, RobotRecord, StageTimes, TickOutput
from edge.retrain import Retrainer
from edge.retrain_control import RetrainControl
from edge.serving import Module3, check_policy
from edge.tickbook import TickBook
from edge.twin_pipeline import TwinPipeline
from proto.messages import LinkBatch, Uplink
from proto.stamp import Stamper
from twin.link import boot_ap_ids

# Counts that are not errors; the summary shows them at its top level (the rest under "counts").
TOP_COUNTS = ("triggers", "safety_stops", "swaps", "retrains_failed", "held_ticks", "twin_frames_shed")


class EdgeCore:
    """Everything the edge does between receiving frames and publishing messages (no zenoh)."""

    def __init__(
        self, settings: EdgeSettings, *, policy: Policy | None, boot: int, retrainer: Retrainer | None = None
    ):
        check_policy(settings, policy)
        sc = settings.scenario
        self.settings = settings
        self.scenario = sc
        self.policy = policy
        self.run = settings.run
        self.dt_s = sc.dt_s
        self.stamper = Stamper(settings.run, "edge", boot)
        self.ap_ids = tuple(a.id for a in sc.aps)
        self.n_aps = len(self.ap_ids)
        self.times = StageTimes()
        self.events = EdgeEvents(self.run, self.stamper)
        # at start each robot's radio is on the strongest AP at its start (twin.link.boot_ap_ids);
        # the gate then follows the AP that reports `associated`
        boot_aps = boot_ap_ids(sc)
        self.robots = {s.id: RobotRecord(s.id, s.target) for s in sc.robots}
        self.gate = Gate(self.run, list(self.robots), list(self.ap_ids), initial_assoc=boot_aps)
        self.book = TickBook(self.robots, self.gate, self.ap_ids)
        self.module3 = Module3(
            settings,
            self.robots,
            self.events,
            self.stamper,
            self.times,
            policy,
            on_safety_stop=self._on_safety_stop,
        )
        self.lv_max_mps, self.av_max_radps = self.module3.lv_max_mps, self.module3.av_max_radps
        self.twin = TwinPipeline(settings, self.robots, self.events, self.times, lv_max_mps=self.lv_max_mps)
        self.retraining = RetrainControl(settings, self.robots, self.events, self.twin, policy, retrainer)

    # -- the parts' state, as the shell, tests and benchmarks read it ----------------------------------
    @property
    def retrainer(self) -> Retrainer | None:
        return self.retraining.retrainer

    @retrainer.setter
    def retrainer(self, value: Retrainer | None) -> None:
        self.retraining.retrainer = value

    @property
    def errors(self):
        return self.events.errors

    @property
    def counts(self):
        return self.events.counts

    triggers = property(lambda self: self.counts["triggers"])
    safety_stops = property(lambda self: self.counts["safety_stops"])
    swaps = property(lambda self: self.counts["swaps"])
    retrains_failed = property(lambda self: self.counts["retrains_failed"])
    held_ticks = property(lambda self: self.counts["held_ticks"])
    policy_version = property(lambda self: self.retraining.policy_version)
    last_tick = property(lambda self: self.book.last_tick)
    instance = property(lambda self: self.twin.instance)
    trigger = property(lambda self: self.twin.trigger)
    loc_map = property(lambda self: self.twin.loc_map)
    detect_params = property(lambda self: self.twin.detect_params)

    # -- messages out ------------------------------------------------------------------------------
    def event(self, tick: int, kind: str, robot_id: str = "", text: str = "", **kw: Any):
        return self.events.event(tick, kind, robot_id, text, **kw)

    def error(self, tick: int, text: str, robot_id: str = "", cause: str = "error"):
        return self.events.error(tick, text, robot_id, cause)

    def warm_up(self) -> None:
        """Pay the first-use costs before "ready", not in tick 0 (tick 0 was the worst real-time
        tick, ~250 ms, and so the whole run's p99): the actor's first pass per batch shape and
        Module 1's numpy paths. Pure: the results are thrown away, no state of the edge changes."""
        self.module3.warm_up()
        self.twin.warm_up()

    # -- messages in -------------------------------------------------------------------------------
    def on_uplink(self, up: Uplink) -> Published:
        if up.robot_id not in self.robots:
            msg = f"uplink from unknown robot {up.robot_id!r} (not in the scenario)"
            return [self.error(up.h.tick, msg, cause="unknown_robot")]
        r = self.robots[up.robot_id]
        if r.dead:
            # in flight when its process died; a restarted robot declares a new token first
            self.counts["uplink_after_death"] += 1
            return []
        r.missed = 0
        ev = self.gate.offer_uplink(up)
        return [self.events.frame_event(ev)] if ev is not None else []

    def on_links(self, batch: LinkBatch) -> Published:
        """One AP's links of a tick (one message per AP and tick)."""
        out: Published = []
        tick = batch.h.tick
        for entry, reason in zip(batch.links, self.gate.offer_links(batch), strict=True):
            if reason is None:
                self.book.heard_link(tick, batch.ap_id)
            elif reason in (gate_mod.DROP_UNKNOWN_ROBOT, "unknown_ap"):
                text = f"link state {batch.ap_id}->{entry.robot_id}: {reason}"
                out.append(self.error(tick, text, cause=f"link_{reason}"))
        return out

    def mark_alive(self, robot_id: str, alive: bool, tick: int) -> Published:
        r = self.robots.get(robot_id)
        if r is None:
            return []
        if alive:
            r.alive_seen, r.dead, r.missed = True, False, 0
            return []
        if r.dead:
            return []
        r.dead = True
        self.gate.forget(robot_id)
        text = f"robot {robot_id} is dead (its liveliness token vanished); serving the others"
        return [self.error(tick, text, robot_id, cause="robot_dead")]

    # -- lockstep (edge.tickbook) --------------------------------------------------------------------
    def waited_robots(self) -> list[str]:
        return self.book.waited_robots()

    def complete(self, tick: int, live_aps) -> bool:
        return self.book.complete(tick, live_aps)

    def missing(self, tick: int, live_aps) -> list[str]:
        return self.book.missing(tick, live_aps)

    def unserved(self, tick: int) -> list[str]:
        return self.book.unserved(tick)

    def awaits_links(self, tick: int, live_aps) -> bool:
        return self.book.awaits_links(tick, live_aps)

    def ready_robots(self, tick: int, live_aps) -> list[str]:
        return self.book.ready(tick, live_aps)

    # -- one tick ------------------------------------------------------------------------------------
    def process_tick(self, tick: int, *, timed_out: bool = False) -> TickOutput:
        """One whole tick: `serve_tick` (commands and ack) then `update_twin` (Modules 1 and 2)."""
        out = self.serve_tick(tick, timed_out=timed_out)
        out.publish.extend(self.update_twin(tick))
        return out

    def serve_robots(self, tick: int, robot_ids: list[str]) -> Published:
        """Gate these robots for `tick` and decide for their passing frames (Module 3) now, each
        robot at most once per tick: the service serves a robot as soon as its frame and link states
        are in, so its latency does not wait for the slowest robot. Module 3 reads the raw frame,
        never the twin, so the twin update (`update_twin`) runs after the tick's commands and ack:
        it changes no command of the tick and would only add latency first (docs/edge.md)."""
        todo = self.book.take(tick, robot_ids)
        pub: Published = []
        t0 = time.perf_counter()
        results: list[GateResult] = []
        for rid in todo:
            res = self.gate.step(rid, tick)
            results.append(res)
            pub.extend(self.events.frame_event(ev) for ev in res.events)
        t1 = time.perf_counter()
        self.times.gate_s += t1 - t0
        # Module 3 (its time includes decoding the arrays it reads): actor, strategy, safety stop
        errors, passing = self.module3.frames(tick, results)
        pub.extend(errors)
        self.times.frames += len(passing)
        self.twin.add(tick, passing)
        if passing:
            hold = self.retraining.holding_for_retrain
            n_before = len(self.book.commanded)
            out, held = self.module3.decide(tick, passing, self.book.commanded, hold=hold)
            if held:
                self.retraining.note_held(tick)
            pub.extend(out)
            served = [self.robots[rid] for rid in self.book.commanded[n_before:]]
            pub.extend(self.retraining.on_progress(tick, served, held))
        self.times.m3_s += time.perf_counter() - t1
        return pub

    def serve_tick(self, tick: int, *, timed_out: bool = False, live_aps=None) -> TickOutput:
        """Close `tick`: serve every robot not served yet (all of them unless `serve_robots` ran),
        count deadlines missed, and end with the ack. The ack names the live robots whose uplink,
        and the live APs (default: all) whose link batch, of `tick` had not come: under
        `Clock(acks="edge")` the clock counts the tick as lost for them (scenarios/clock.py)."""
        out = TickOutput(tick)
        if timed_out:
            self.book.count_missed(tick)
        out.publish.extend(self.serve_robots(tick, self.unserved(tick)))
        out.served = list(self.book.commanded)
        self.twin.close(tick)
        self.times.ticks += 1
        without_robots, without_aps = self.book.close(tick, live_aps)
        out.publish.append(self.events.ack(tick, without_robots, without_aps))
        return out

    # -- Modules 1 and 2 (edge.twin_pipeline) ----------------------------------------------------------
    def update_twin(self, tick: int | None = None) -> Published:
        """Modules 1 and 2 on every closed tick still waiting (see `twin_step`)."""
        pub: Published = []
        while True:
            out, more = self.twin_step()
            pub.extend(out)
            if not more:
                return pub

    def twin_pending(self) -> bool:
        return self.twin.pending()

    def twin_step(self) -> tuple[Published, bool]:
        """One slice of twin work (`TwinPipeline.step`); the slice that folds a tick in also hands
        its firing and waiting safety stops to retrain control. Returns the events and whether
        more work is waiting."""
        pub, folded = self.twin.step()
        if folded is None:
            return pub, self.twin.pending()
        t0 = time.perf_counter()
        pub.extend(self.retraining.on_twin(folded, self.book.first_tick))
        self.times.m2_s += time.perf_counter() - t0
        return pub, self.twin.pending()

    # -- retraining (edge.retrain_control) -------------------------------------------------------------
    def _on_safety_stop(self, tick: int, r: RobotRecord, lv: float, av: float) -> Published:
        return self.retraining.on_safety_stop(tick, r, lv, av)

    def poll_retrain(self, tick: int) -> Published:
        """Between ticks: announce started jobs, swap finished weights in (atomic w.r.t. inference)."""
        return self.retraining.poll(tick, self.book.last_tick)

    def holding(self, tick: int) -> bool:
        return self.retraining.holding(tick)

    @property
    def holding_for_retrain(self) -> bool:
        return self.retraining.holding_for_retrain

    def summary(self) -> dict[str, Any]:
        """What the edge prints at exit: errors apart from the other counts."""
        c = self.counts
        return {
            "ticks": self.times.ticks,
            "frames": self.times.frames,
            **{k: c[k] for k in TOP_COUNTS},
            "counts": {k: n for k, n in sorted(c.items()) if k not in TOP_COUNTS},
            "errors": dict(self.errors),
            "gate": {rid: self.gate.counts(rid) for rid in self.robots},
            "dead": [rid for rid, r in self.robots.items() if r.dead],
            "localization": {rid: dict(r.loc_counts) for rid, r in self.robots.items() if r.loc_counts},
        }
