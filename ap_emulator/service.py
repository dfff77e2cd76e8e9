"""The AP process shell: zenoh in and out around `ApCore` (one process per AP).

Subscribes to `darwin/<run>/robot/*/truth` (FIFO: a truth must not be lost to a ring, it advances
the replay stream; with `--truth-relay` to the lockstep clock's `darwin/<run>/truths` instead, one
`TruthBatch` a tick), `darwin/<run>/world` (layout revisions; the current one is queried at start,
so a late joiner knows the layout), `darwin/<run>/clock` and the robots' liveliness tokens (a robot
that is gone is not waited for); publishes one `LinkBatch` per tick on `darwin/<run>/ap/<aid>/links`
(every robot's link entry of the tick, in one message) and, unless the clock says `acks="edge"`,
`darwin/<run>/ack/ap/<aid>` once per tick.
Every subscription is a `proto.runtime.Inbox` channel (the zenoh callback only appends); the loop
blocks on the inbox until something arrives, then drains it with try_recv (no polling, so no
wake-ups while idle).
Malformed frames are logged (the first few per reason), counted and skipped.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from ap_emulator.core import ApCore
from proto import keys, runtime
from proto.codec import ProtoError, decode, encode
from proto.messages import Ack, Clock, RobotTruth, TruthBatch, WorldLayout
from proto.stamp import Freshness, LayoutRevisions, clock_tick_window, tick_window

MAX_LOGGED_PER_REASON = 5
# ApCore's counters that are refused input (it also counts links, updates and partial acks)
CORE_REJECTS = tuple(
    f"truth_{r}"
    for r in (
        "foreign_run",
        "future_boot",
        "stale_seq",
        "stale_boot",
        "seq_window",
        "stale_tick",
        "unknown_ap",
    )
)
WORLD_QUERY_TIMEOUT_S = 2.0
# Longest block on the inbox with nothing arriving: bounds how late a stop or an ack timeout
# (ApCore.due, a wall-clock rule) is seen.
MAX_WAIT_S = 0.02


@dataclass
class _Loop:
    session: zenoh.Session
    core: ApCore
    log: logging.Logger
    now: Callable[[], float]

    def __post_init__(self) -> None:
        self.publishers: dict[str, zenoh.Publisher] = {}
        self.logged: dict[str, int] = {}
        # every refused input by (key kind, reason), reported at exit for the run summary
        self.rejects = runtime.Rejects()
        self.clock_fresh = Freshness(self.core.run)
        self.layouts = LayoutRevisions()
        self.layout_query = None  # an asynchronous ask for the keeper's layout (after a gap)

    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self.publishers.get(key)
        if pub is None:
            pub = runtime.reliable_publisher(self.session, key)
            self.publishers[key] = pub
        return pub

    def bad(self, reason: str, key: str, exc: Exception | str) -> None:
        self.core.counters.add(reason)
        self.rejects.add(runtime.kind_of(key), reason)
        n = self.logged.get(reason, 0)
        if n < MAX_LOGGED_PER_REASON:
            self.log.warning(
                "dropped %s on %s: %s%s",
                reason,
                key,
                exc,
                " (further ones counted only)" if n == MAX_LOGGED_PER_REASON - 1 else "",
            )
        self.logged[reason] = n + 1

    def on_truth(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            rid = keys.parse(key).robot_id
            truth = decode(RobotTruth, sample.payload.to_bytes(), robot_id=rid)
        except (ProtoError, keys.KeyExprError) as exc:
            self.bad("malformed_truth", key, exc)
            return
        self.on_truth_msg(truth, key)

    def on_truths(self, sample: zenoh.Sample) -> None:
        """The lockstep clock's relay of a tick's truths (`--truth-relay`), one robot at a time."""
        key = str(sample.key_expr)
        try:
            batch = decode(TruthBatch, sample.payload.to_bytes())
        except ProtoError as exc:
            self.bad("malformed_truth", key, exc)
            return
        for truth in batch.truths:
            self.on_truth_msg(truth, key)

    def on_truth_msg(self, truth: RobotTruth, key: str) -> None:
        reason = tick_window(truth.h.tick, self.core.clock_tick)
        if reason is not None:  # e.g. tick 2^62: it would hold a batch open for a tick that never comes
            self.bad("truth_tick_window", key, f"{truth.robot_id} tick {truth.h.tick}")
            return
        try:
            self.core.handle_truth(truth, self.now())  # kept for the tick's batch (`publish_due`)
        except ValueError as exc:  # a frame the rules refuse must not end the AP
            self.bad("refused_truth", key, exc)

    def on_world(self, payload: bytes, key: str, answered: bool = False) -> None:
        try:
            layout = decode(WorldLayout, payload)
        except ProtoError as exc:
            self.bad("malformed_world", key, exc)
            return
        reason = self.layouts.accept(layout, answered=answered)
        if reason is not None:  # only the keeper's next revision (proto.stamp.LayoutRevisions)
            self.bad(f"world_{reason}", key, f"revision {layout.revision} from {layout.h.sender}")
            if self.layouts.needs_query and self.layout_query is None:
                self.layout_query = self.session.get(keys.world(self.core.run), timeout=WORLD_QUERY_TIMEOUT_S)
            return
        if answered or (self.core.revision is not None and layout.revision <= self.core.revision):
            self.core.revision = None  # the keeper's word (its answer, or it restarted)
        try:
            changed = self.core.handle_world(layout)
        except ValueError as exc:
            self.bad("refused_world", key, exc)
            return
        if changed:
            self.log.info(
                "layout revision %d (%s): %d shelf terms recomputed",
                layout.revision,
                layout.cause or "-",
                self.core.radio.recomputed_boxes,
            )

    def on_clock(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            clock = decode(Clock, sample.payload.to_bytes())
        except ProtoError as exc:
            self.bad("malformed_clock", key, exc)
            return
        # the window first: Freshness records what it accepts (see robot_agent.service)
        reason = (None if clock.stop else clock_tick_window(clock.h.tick, self.core.clock_tick)) or (
            self.clock_fresh.check(clock.h, "clock")
        )
        if reason is not None:
            self.bad(f"clock_{reason}", key, f"tick {clock.h.tick} boot {clock.h.boot}")
            return
        self.core.handle_clock(clock)

    def drain_layout_query(self) -> None:
        if self.layout_query is None:
            return
        try:
            while (reply := self.layout_query.try_recv()) is not None:
                if reply.ok is not None:
                    self.on_world(reply.ok.payload.to_bytes(), str(reply.ok.key_expr), answered=True)
        except zenoh.ZError:  # the query is over
            self.layout_query = None

    def on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            parsed = keys.parse(key)
        except keys.KeyExprError as exc:
            self.bad("malformed_alive", key, exc)
            return
        if parsed.kind != "alive" or parsed.role != "robot" or parsed.ident is None:
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            self.core.robot_gone(parsed.ident)
            self.log.info("robot %s is gone: its ticks are no longer waited for", parsed.ident)
        else:
            self.core.robot_back(parsed.ident)

    def publish_due(self) -> None:
        """The link batches (and acks) of every tick that is complete or past its timeout."""
        run, aid = self.core.run, self.core.ap_id
        for msg in self.core.due(self.now()):
            key = keys.ack(run, "ap", aid) if isinstance(msg, Ack) else keys.links(run, aid)
            self.publisher(key).put(encode(msg))

    def query_world(self) -> None:
        key = keys.world(self.core.run)
        try:
            replies = list(self.session.get(key, timeout=WORLD_QUERY_TIMEOUT_S))
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
            self.log.warning("world query failed: %s; keeping the scenario layout", exc)
            return
        for reply in replies:
            if reply.ok is None:
                continue
            self.on_world(reply.ok.payload.to_bytes(), key, answered=True)
        if not replies:
            self.log.info("no world keeper answered; the scenario layout stands until an update")


def serve(
    session: zenoh.Session,
    core: ApCore,
    stop: threading.Event,
    log: logging.Logger,
    ready: Callable[[], None] = lambda: None,
    now: Callable[[], float] = time.monotonic,
    truth_relay: bool = False,
    rejects: runtime.Rejects | None = None,
) -> None:
    """Run the AP until `stop` is set; every zenoh entity is undeclared on the way out.
    `truth_relay`: read the robots' truth from the lockstep clock's TruthBatch (one a tick).
    `rejects`: receives every refused input's count on the way out."""
    rejects = rejects if rejects is not None else runtime.Rejects()
    run = core.run
    loop = _Loop(session, core, log, now)
    inbox = runtime.Inbox()
    truth_sub = inbox.subscribe(session, keys.truths(run) if truth_relay else keys.all_truth(run), 65536)
    on_truth = loop.on_truths if truth_relay else loop.on_truth
    world_sub = inbox.subscribe(session, keys.world(run), 256)
    clock_sub = inbox.subscribe(session, keys.clock(run), 64, wake=False)  # read with the truths
    alive_sub = inbox.liveliness(session, f"{keys.run_prefix(run)}/alive/robot/*", 1024)
    token = runtime.declare_alive(session, run, "ap", core.ap_id)
    try:
        loop.query_world()
        ready()
        while not stop.is_set():
            busy = False
            for sample in runtime.drain(world_sub):
                busy = True
                loop.on_world(sample.payload.to_bytes(), str(sample.key_expr))
            loop.drain_layout_query()
            for sample in runtime.drain(clock_sub):
                loop.on_clock(sample)
            for sample in runtime.drain(alive_sub):
                loop.on_alive(sample)
            for sample in runtime.drain(truth_sub, limit=4096):
                busy = True
                on_truth(sample)
            loop.publish_due()
            truth_sub.wake_at = 1 if truth_relay else core.truths_awaited()
            if not busy and len(truth_sub) < truth_sub.wake_at:
                inbox.wait(MAX_WAIT_S)
    finally:
        token.undeclare()
        rejects.counts.update(loop.rejects.counts)
        rejects.absorb(core.counters.counts, CORE_REJECTS)
        if dropped := inbox.dropped():
            log.warning("inbox overflow, oldest dropped: %s", dropped)
        inbox.close()
        for entity in loop.publishers.values():
            entity.undeclare()
