"""The robot agent's zenoh shell: follows the clock (or paces itself), feeds `RobotCore`, publishes.

Per tick t (docs/architecture.md, "The lockstep tick"): drain commands; apply the newest with
for_tick <= t (or keep the last; watchdog); step the world; publish `RobotTruth(tick=t)`; wait
briefly (bounded by `peer_wait_s`) for the truth of tick t from every other live robot (with
`--truth-relay`: for the clock's `TruthBatch` of tick t, which carries them all) and put them
in the world as kinematic circles; sense; publish `Uplink(tick=t)` and `Ack(role="robot")` (none
when the clock says `acks="edge"`: the edge's ack, which waits for this uplink, speaks for it).

Every subscription is a `proto.runtime.Inbox` channel: zenoh's callback only appends the sample,
the loop blocks on the inbox until something arrives and drains it with try_recv (no work in
callbacks, so a busy main thread cannot starve them; no polling either, so no idle wake-ups).
Every frame is decoded strictly; a malformed or foreign one is counted, logged (the first few and
then every 100th per reason) and ignored.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass

import zenoh

from proto import keys, runtime
from proto.codec import ProtoError, decode, encode
from proto.messages import Ack, Clock, Command, RobotTruth, TruthBatch, Uplink, WorldLayout
from proto.stamp import Freshness, LayoutRevisions, Stamper, clock_tick_window, tick_window
from robot_agent.core import RobotCore
from twin.scenario import Scenario

DEFAULT_PEER_WAIT_S = 0.5  # longest wait for the other robots' truth of a tick
DEFAULT_WORLD_TIMEOUT_S = 1.0  # longest wait for the world keeper's layout at start
# Longest block on the inbox with nothing arriving: only bounds how late a stop signal is seen.
_MAX_WAIT_S = 0.1
# RobotCore's counters that are refused input (commands are counted as they are refused)
CORE_REJECTS = ("truth_foreign_run", "truth_out_of_order", "clock_stale_tick")


@dataclass(frozen=True)
class AgentConfig:
    scenario: Scenario
    robot_id: str
    run: str
    zenoh: runtime.ZenohOptions
    seed: int | None = None  # None: the scenario's seed
    rtf: float | None = None  # None: follow darwin/<run>/clock; X: pace itself at X x real time
    peer_wait_s: float = DEFAULT_PEER_WAIT_S
    world_timeout_s: float = DEFAULT_WORLD_TIMEOUT_S
    max_ticks: int | None = None  # with --rtf: stop after this many ticks (None: until signalled)
    # Read the other robots' truth from the lockstep clock's relay (one TruthBatch a tick on
    # darwin/<run>/truths) instead of from each robot (K - 1 deliveries become one)
    truth_relay: bool = False

    def __post_init__(self) -> None:
        """Every field in its range, else ValueError naming the field (KeyError: an unknown robot)."""
        if self.rtf is not None and not (math.isfinite(self.rtf) and 0.0 < self.rtf <= 1e4):
            raise ValueError(f"rtf: --rtf must be in (0, 1e4], got {self.rtf}")
        if not (math.isfinite(self.peer_wait_s) and 0.0 <= self.peer_wait_s <= 10.0):
            raise ValueError(f"peer_wait_s must be in [0, 10] s (--peer-wait), got {self.peer_wait_s}")
        if not (math.isfinite(self.world_timeout_s) and 0.0 < self.world_timeout_s <= 60.0):
            raise ValueError(
                f"world_timeout_s must be in (0, 60] s (--world-timeout), got {self.world_timeout_s}"
            )
        if self.max_ticks is not None and self.max_ticks < 1:
            raise ValueError(f"max_ticks must be >= 1 (--max-ticks), got {self.max_ticks}")
        self.scenario.robot(self.robot_id)  # KeyError naming the known robots
        keys.check_id("robot id", self.robot_id)
        keys.check_id("run id", self.run)


class RobotAgent:
    """One session's publishers and subscribers around a RobotCore."""

    def __init__(self, session: zenoh.Session, cfg: AgentConfig, stop, log: logging.Logger):
        self.session = session
        self.cfg = cfg
        self.stop = stop
        self.log = log
        rid, run = cfg.robot_id, cfg.run
        self.core = RobotCore(cfg.scenario, rid, run, cfg.seed)
        self.stamper = Stamper(run, rid, boot=time.time_ns())
        # every refused input by (key kind, reason), reported at exit for the run summary
        self.rejects = runtime.Rejects(log)
        self.clock_fresh = Freshness(run)
        self.layouts = LayoutRevisions()
        self._layout_query = None  # an asynchronous ask for the keeper's layout (after a gap)
        self.ticks_done = 0
        self.alive: set[str] = set()
        self.clock_stop = False
        self.ack_mode = "all"  # the newest clock's Clock.acks ("edge": no robot acks)
        self._entities: list = []
        self.inbox = runtime.Inbox()
        self.truth_pub = self._own(runtime.reliable_publisher(session, keys.truth(run, rid)))
        # Sensor frames may be dropped under congestion (the edge keeps the newest); truth and acks not.
        self.uplink_pub = self._own(session.declare_publisher(keys.uplink(run, rid)))
        self.ack_pub = self._own(runtime.reliable_publisher(session, keys.ack(run, "robot", rid)))
        inbox = self.inbox
        self.cmd_sub = inbox.subscribe(session, keys.cmd(run, rid), 1024)
        # the other robots' truth is needed in the peer wait only (do_tick makes it wake there);
        # between ticks it queues quietly and is drained with the next clock
        truth_key = keys.truths(run) if cfg.truth_relay else keys.all_truth(run)
        self.truth_sub = inbox.subscribe(session, truth_key, 4096, wake=False)
        self.relayed_tick = -1  # newest tick of a TruthBatch read (--truth-relay)
        self.world_sub = inbox.subscribe(session, keys.world(run), 256)
        self.clock_sub = inbox.subscribe(session, keys.clock(run), 1024) if cfg.rtf is None else None
        self.alive_sub = inbox.liveliness(session, f"{keys.run_prefix(run)}/alive/robot/*", 1024)
        self.token = self._own(runtime.declare_alive(session, run, "robot", rid))

    def _own(self, entity):
        self._entities.append(entity)
        return entity

    def close(self) -> None:
        self.inbox.close()
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as exc:  # noqa: BLE001 - closing must go on for the others
                self.log.debug("undeclare failed: %s", exc)
        self._entities.clear()

    # -- input -----------------------------------------------------------------------------------
    def _bad(self, reason: str, key: str, exc: Exception | str = "") -> None:
        self.core.counters.add(reason)
        self.rejects.add(runtime.kind_of(key), reason, f"{key}: {exc}" if exc else key)

    def fetch_layout(self) -> None:
        """Late joiner: ask the world keeper for the current layout; else keep the scenario's."""
        got = False
        try:
            replies = self.session.get(keys.world(self.cfg.run), timeout=self.cfg.world_timeout_s)
            for reply in replies:
                if reply.ok is None:
                    continue
                got = self._layout_sample(reply.ok, answered=True) or got
        except Exception as exc:  # noqa: BLE001 - zenoh errors: fall back to the scenario, say so
            self.log.warning("world layout query failed: %s", exc)
        if not got:
            self.log.warning(
                "no world keeper answered on %s within %.2g s: using the scenario's %d obstacles",
                keys.world(self.cfg.run),
                self.cfg.world_timeout_s,
                len(self.cfg.scenario.obstacles),
            )

    def _layout_sample(self, sample: zenoh.Sample, answered: bool = False) -> bool:
        """A layout from the keeper: applied only by `LayoutRevisions`' rule (the next revision,
        or the keeper's answer to our query); a gap makes us ask the keeper (asynchronously)."""
        key = str(sample.key_expr)
        try:
            msg = decode(WorldLayout, sample.payload.to_bytes())
            if msg.h.run != self.cfg.run:
                self.core.counters.add("world_foreign_run")
                self.rejects.add("world", "foreign_run")
                return False
            reason = self.layouts.accept(msg, answered=answered)
            if reason is not None:
                self.rejects.add("world", reason, f"revision {msg.revision} from {msg.h.sender}")
                if self.layouts.needs_query and self._layout_query is None:
                    self._layout_query = self.session.get(keys.world(self.cfg.run), timeout=2.0)
                return False
            if answered or msg.revision < self.core.layout_revision:
                self.core.layout_revision = msg.revision - 1  # the keeper's word (e.g. it restarted)
            if self.core.set_layout(msg.revision, list(msg.obstacles)):
                self.log.info("world layout revision %d: %d obstacles", msg.revision, len(msg.obstacles))
            return True
        except (ProtoError, ValueError, KeyError) as exc:
            self._bad("malformed_world", key, exc)
            return False

    def pump(self) -> bool:
        """Drain commands, other robots' truth, layout updates and liveliness; True if any."""
        busy = False
        for sample in runtime.drain(self.cmd_sub):
            busy = True
            key = str(sample.key_expr)
            try:
                cmd = decode(Command, sample.payload.to_bytes(), robot_id=self.cfg.robot_id)
            except ProtoError as exc:
                self._bad("foreign_robot_cmd" if exc.field == "robot_id" else "malformed_cmd", key, exc)
                continue
            reason = self.core.offer_command(cmd)
            if reason is not None:
                self.rejects.add("cmd", reason, f"seq {cmd.h.seq} boot {cmd.h.boot} for tick {cmd.for_tick}")
        for sample in runtime.drain(self.truth_sub):
            busy = True
            self._truth_sample(sample)
        for sample in runtime.drain(self.world_sub):
            busy = True
            self._layout_sample(sample)
        if self._layout_query is not None:
            busy = True
            try:
                while (reply := self._layout_query.try_recv()) is not None:
                    if reply.ok is not None:
                        self._layout_sample(reply.ok, answered=True)
            except zenoh.ZError:  # the query is over
                self._layout_query = None
        for sample in runtime.drain(self.alive_sub):
            busy = True
            try:
                ident = keys.parse(str(sample.key_expr)).ident
            except keys.KeyExprError as exc:
                self._bad("malformed_alive", str(sample.key_expr), exc)
                continue
            if ident is None or ident == self.cfg.robot_id:
                continue
            if sample.kind == zenoh.SampleKind.DELETE:
                self.alive.discard(ident)
                self.core.forget_robot(ident)
                self.log.info("robot %s left", ident)
            else:
                self.alive.add(ident)
        return busy

    def _truth_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if self.cfg.truth_relay:
            try:
                batch = decode(TruthBatch, sample.payload.to_bytes())
            except ProtoError as exc:
                self._bad("malformed_truth", key, exc)
                return
            self.relayed_tick = max(self.relayed_tick, batch.h.tick)
            for truth in batch.truths:
                if truth.robot_id != self.cfg.robot_id:
                    self._other_truth(truth, key)
            return
        try:
            rid = keys.parse(key).robot_id
            if rid == self.cfg.robot_id:
                return
            truth = decode(RobotTruth, sample.payload.to_bytes(), robot_id=rid)
        except (ProtoError, keys.KeyExprError, ValueError) as exc:
            self._bad("malformed_truth", key, exc)
            return
        self._other_truth(truth, key)

    def _other_truth(self, truth: RobotTruth, key: str) -> None:
        reason = tick_window(truth.h.tick, self.core.tick)
        if reason is not None:
            self.rejects.add("truth", reason, f"{truth.robot_id} tick {truth.h.tick}")
            return
        try:
            self.core.other_truth(truth)
        except ValueError as exc:
            self._bad("malformed_truth", key, exc)

    def next_clock(self) -> Clock | None:
        """The newest Clock waiting (older ones are skipped: the core steps the gap); a stop wins."""
        newest = None
        for sample in runtime.drain(self.clock_sub):
            try:
                clk = decode(Clock, sample.payload.to_bytes())
            except ProtoError as exc:
                self._bad("malformed_clock", str(sample.key_expr), exc)
                continue
            if clk.h.run != self.cfg.run:
                self.core.counters.add("clock_foreign_run")
                self.rejects.add("clock", "foreign_run")
                continue
            # no clock frame may lock this robot out: a boot in the future or a jump of more than
            # TICK_WINDOW ticks is refused (the real clock's next tick is then taken as usual)
            # the window first: Freshness records what it accepts, so a refused frame must not
            # reach it (a forged restart's boot would lock the real clock out)
            reason = (None if clk.stop else clock_tick_window(clk.h.tick, self.core.tick)) or (
                self.clock_fresh.check(clk.h, "clock")
            )
            if reason is not None:
                self.rejects.add("clock", reason, f"tick {clk.h.tick} boot {clk.h.boot}")
                continue
            if clk.stop:
                return clk
            if newest is None or clk.h.tick > newest.h.tick:
                newest = clk
        return newest

    # -- the tick ----------------------------------------------------------------------------------
    def do_tick(self, tick: int, dt_s: float, peer_wait_s: float) -> bool:
        self.pump()
        if abs(dt_s - self.cfg.scenario.dt_s) > 1e-9 and self.ticks_done == 0:
            self.log.warning(
                "clock dt_s %.4g differs from the scenario's %.4g: following the clock",
                dt_s,
                self.cfg.scenario.dt_s,
            )
        truth = self.core.step_to(tick, dt_s)
        if truth is None:
            return False
        run, rid = self.cfg.run, self.cfg.robot_id
        self.truth_pub.put(encode(RobotTruth(h=self.stamper.header(tick, "truth"), **truth)))
        # Sensing sees the other robots where they are in this tick: wait (bounded) for their truth.
        deadline = time.monotonic() + peer_wait_s
        truth_sub = self.truth_sub
        truth_sub.wake = True
        try:
            while not self.stop.is_set():
                self.pump()
                if self.cfg.truth_relay:  # the relay's batch of this tick holds every robot's
                    waiting = [] if self.relayed_tick >= tick or not self.alive else ["relay"]
                else:
                    waiting = [r for r in self.alive if self.core.other_ticks.get(r, -1) < tick]
                left_s = deadline - time.monotonic()
                if not waiting or left_s <= 0:
                    if waiting:
                        self.core.counters.add("peer_truth_late")
                    break
                # one wake-up when the truths still missing may all be in, not one per peer
                truth_sub.wake_at = len(waiting)  # --truth-relay: the one batch
                if len(truth_sub) < truth_sub.wake_at:
                    self.inbox.wait(min(left_s, _MAX_WAIT_S))
        finally:
            truth_sub.wake, truth_sub.wake_at = False, 1
        up = self.core.sense()
        self.uplink_pub.put(encode(Uplink(h=self.stamper.header(tick, "uplink"), **up)))
        if self.ack_mode == "all":
            self.ack_pub.put(encode(Ack(h=self.stamper.header(tick, "ack"), role="robot", ident=rid)))
        self.ticks_done += 1
        if self.ticks_done == 1:
            self.log.info("first tick %d on run %s", tick, run)
        return True

    def run_clocked(self) -> None:
        while not self.stop.is_set():
            busy = self.pump()
            clk = self.next_clock()
            if clk is not None:
                if clk.stop:
                    self.log.info("clock stop at tick %d", clk.h.tick)
                    self.clock_stop = True
                    return
                self.ack_mode = clk.acks
                self.do_tick(clk.h.tick, clk.dt_s, self.cfg.peer_wait_s)
                continue
            if not busy:
                self.inbox.wait(_MAX_WAIT_S)

    def run_paced(self) -> None:
        dt_s = self.cfg.scenario.dt_s
        period_s = dt_s / float(self.cfg.rtf)
        t0 = time.monotonic()
        tick = 0
        while not self.stop.is_set():
            if self.cfg.max_ticks is not None and tick >= self.cfg.max_ticks:
                return
            due = t0 + tick * period_s
            while not self.stop.is_set() and (left_s := due - time.monotonic()) > 0:
                if not self.pump():
                    self.inbox.wait(min(left_s, _MAX_WAIT_S))
            if self.stop.is_set():
                return
            self.do_tick(tick, dt_s, min(self.cfg.peer_wait_s, 0.5 * period_s))
            tick += 1
            late = time.monotonic() - (t0 + tick * period_s)
            if late > period_s:
                # Too slow for this rtf: skip the missed ticks rather than run in a burst.
                skipped = int(late // period_s)
                self.core.counters.add("rtf_ticks_skipped", skipped)
                tick += skipped


def serve(cfg: AgentConfig, stop, log: logging.Logger, out=print) -> int:
    """Run one robot until the clock stops it (exit 0), a signal (exit 0) or --max-ticks."""
    try:
        session_cm = runtime.open_session(cfg.zenoh)
        session = session_cm.__enter__()
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type; name the cause
        print(
            f"robot {cfg.robot_id}: cannot open a zenoh session ({', '.join(cfg.zenoh.connect)}): {exc}",
            file=sys.stderr,
        )
        return 2
    agent = None
    try:
        agent = RobotAgent(session, cfg, stop, log)
        agent.fetch_layout()
        agent.pump()
        # first-use costs (ray-cast caches, numpy paths) before "ready", not in tick 0: a noiseless
        # sense draws nothing from the seeded streams and changes no state
        agent.core.world.sense(agent.core.rid, None, noiseless=True)
        out(f"robot {cfg.robot_id} ready", flush=True)
        if cfg.rtf is None:
            agent.run_clocked()
        else:
            agent.run_paced()
        return 0
    finally:
        if agent is not None:
            counts = dict(sorted(agent.core.counters.counts.items()))
            counts.update({f"inbox_dropped {k}": n for k, n in agent.inbox.dropped().items()})
            out(
                f"robot {cfg.robot_id} stopped: ticks {agent.ticks_done}, "
                f"clock_stop {agent.clock_stop}, counters {counts}",
                flush=True,
            )
            agent.rejects.absorb(agent.core.counters.counts, CORE_REJECTS)
            out(agent.rejects.report_line(f"robot {cfg.robot_id}"), flush=True)
            agent.close()
        session_cm.__exit__(None, None, None)
