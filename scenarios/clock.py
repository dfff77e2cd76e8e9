"""The run's clock: lockstep (wait for every ack) or real time (`--rtf X`), and the stop rule.

Lockstep (docs/architecture.md, "The lockstep tick"): publish `Clock(tick=t, dt_s)`, then wait
until every expected robot, AP and the edge has published `Ack` for `t`, or until the ack timeout;
a party that did not ack in time has tick `t` counted as lost (logged, and in the summary), and
the clock moves on so that one stuck process cannot freeze the run. In lockstep the clock also
relays every robot's truth of `t` in one `TruthBatch` on darwin/<run>/truths (`TruthRelay`):
robots, APs and the world keeper started with `--truth-relay` read that one message instead of
every robot's own (fewer deliveries a tick). With `edge_acks`
(`darwin up` turns it on when it starts the edge itself) the clock publishes `Clock(acks="edge")`
and waits for the edge's ack alone: the edge closes `t` only once every live robot's uplink and
every live AP's link states of `t` are in, so its ack implies theirs, and it names the robots and
APs it closed `t` without (its timeout), whose tick is then counted as lost as before. Robots and
APs publish no ack then (K + M fewer messages a tick). Real time: publish tick `t`
at `t * dt_s / rtf` wall seconds after the start and never wait; a party whose ack for `t` has not
arrived when `t + 1` is due has missed its deadline and `t` is counted as lost for it.

The run ends with `Clock(stop=True)` after `steps` ticks, or as soon as every robot that is still
part of the run has reached its target or collided (learned from `RobotTruth`), or when the owner
asks (signal, dead edge).

`Lockstep` and `ClockRunner` are pure: time, sleep and the transport are injected, so the tests
drive them with a fake clock. `ZenohClockTransport` is the thin zenoh shell; `python -m
scenarios.clock` runs a clock alone (for runs whose processes were started by hand or on other
hosts).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

from proto import keys
from proto.codec import ProtoError, decode_any, encode
from proto.messages import Ack, AckMode, Clock, LinkBatch, Message, RobotTruth, TruthBatch, WorldLayout
from proto.stamp import LayoutRevisions, Stamper, tick_window

log = logging.getLogger("darwin.clock")

DEFAULT_ACK_TIMEOUT_S = 2.0
# An event-driven transport's longest block with nothing arriving: the owner's hook (dead children,
# signals) runs at least this often.
MAX_WAIT_S = 0.05


@dataclass(frozen=True, order=True)
class Party:
    """A process that acks every tick: role is robot, ap or edge (proto.messages.Ack.role)."""

    role: str
    ident: str

    def __str__(self) -> str:
        return f"{self.role} {self.ident}"


@dataclass(frozen=True)
class TickOutcome:
    tick: int
    laggards: tuple[Party, ...]  # expected parties whose ack for `tick` did not arrive in time
    wall_s: float  # wall time from publishing the tick to closing it


EDGE = Party("edge", "edge")


class Lockstep:
    """Which acks tick `t` still waits for, and which ticks were lost for whom. No I/O, no clock.

    `covered`: parties that do not ack themselves because the edge's ack speaks for them
    (`Clock(acks="edge")`); the edge's `without_robots` / `without_aps` name those it lacked."""

    def __init__(
        self,
        parties: Iterable[Party],
        timeout_s: float = DEFAULT_ACK_TIMEOUT_S,
        covered: Iterable[Party] = (),
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"ack timeout must be > 0 s, got {timeout_s!r}")
        self.expected: set[Party] = set(parties)
        self.covered: set[Party] = set(covered) - self.expected
        self.timeout_s = float(timeout_s)
        self.tick: int | None = None
        self.started_s = 0.0
        self.waiting: set[Party] = set()
        self.lacked: set[Party] = set()  # covered parties the edge's ack for `tick` names
        self.lost: dict[Party, list[int]] = {}
        self.late_acks = 0  # acks for a tick that was already closed (a laggard catching up)
        self.unknown_acks: dict[Party, int] = {}

    def begin(self, tick: int, now_s: float) -> None:
        self.tick = tick
        self.started_s = now_s
        self.waiting = set(self.expected)
        self.lacked = set()

    def ack(self, role: str, ident: str, tick: int, without: Iterable[Party] = ()) -> None:
        party = Party(role, ident)
        if party not in self.expected:
            # e.g. a process of another launch on the same run id, the world keeper, or a party
            # the edge speaks for that acks anyway (an older build)
            self.unknown_acks[party] = self.unknown_acks.get(party, 0) + 1
            return
        if self.tick is None or tick < self.tick:
            self.late_acks += 1
            return
        if tick == self.tick:
            self.waiting.discard(party)
            # the edge closed t without them: their tick t is lost, as their missing ack would be
            self.lacked.update(p for p in without if p in self.covered)

    def complete(self) -> bool:
        return not self.waiting

    def timed_out(self, now_s: float) -> bool:
        return now_s - self.started_s >= self.timeout_s

    def finish(self, now_s: float) -> TickOutcome:
        """Close the current tick; every party still awaited, or lacked by the edge, has lost it."""
        if self.tick is None:
            raise RuntimeError("finish() before begin()")
        laggards = tuple(sorted(self.waiting | self.lacked))
        for party in laggards:
            self.lost.setdefault(party, []).append(self.tick)
        self.waiting, self.lacked = set(), set()
        return TickOutcome(self.tick, laggards, now_s - self.started_s)

    def drop(self, party: Party) -> None:
        """A dead process is no longer waited for (its remaining ticks are not counted as lost)."""
        self.expected.discard(party)
        self.covered.discard(party)
        self.waiting.discard(party)


DEFAULT_RELAY_TIMEOUT_S = 0.4  # below the robots' 0.5 s peer wait: a late robot delays the others less


class TruthRelay:
    """Which robots' truths of a tick are in, and when the tick's `TruthBatch` goes out (pure).

    A tick's batch goes out once every active robot's truth of it is in, or `timeout_s` after its
    first truth, or when a newer tick's goes out; a truth for a tick already relayed goes out at
    once in a batch of its own (never dropped: an AP's replay stream must advance)."""

    def __init__(self, timeout_s: float = DEFAULT_RELAY_TIMEOUT_S) -> None:
        self.timeout_s = timeout_s
        self.pending: dict[int, tuple[float, list[RobotTruth]]] = {}  # tick -> (first seen, truths)
        self.sent_tick = -1  # newest tick whose batch went out
        self.late = 0
        self.partial = 0
        self.duplicates = 0

    def offer(self, truth: RobotTruth, robots: set[str], now_s: float) -> list[tuple[int, list[RobotTruth]]]:
        """Take one truth; returns what goes out now: the truth alone if its tick went out, the
        tick's batch if this truth completes it (at once: the robots wait for it)."""
        tick = truth.h.tick
        if tick <= self.sent_tick:
            self.late += 1
            return [(tick, [truth])]
        truths = self.pending.setdefault(tick, (now_s, []))[1]
        if any(t.robot_id == truth.robot_id for t in truths):
            self.duplicates += 1  # a batch names each robot once (proto.codec refuses it otherwise)
            return []
        truths.append(truth)
        return self.due(robots, now_s) if robots <= {t.robot_id for t in truths} else []

    def due(self, robots: set[str], now_s: float) -> list[tuple[int, list[RobotTruth]]]:
        out: list[tuple[int, list[RobotTruth]]] = []
        for tick in sorted(self.pending):
            first_s, truths = self.pending[tick]
            complete = robots <= {t.robot_id for t in truths}
            if not complete and now_s - first_s < self.timeout_s:
                continue
            for older in [t for t in self.pending if t < tick]:
                out.append((older, self.pending.pop(older)[1]))
                self.partial += 1
            del self.pending[tick]
            self.partial += not complete
            self.sent_tick = tick
            out.append((tick, truths))
        return out

    def awaited(self, robots: set[str]) -> int:
        """Truths still missing from the newest open tick (all robots when none is open)."""
        if not self.pending:
            return len(robots)
        have = {t.robot_id for t in self.pending[max(self.pending)][1]}
        return len(robots - have)


class ClockTransport(Protocol):
    """`publish_clock` and `poll` (everything that arrived since the last poll, a list or an
    iterator). A transport may
    also have `wait(timeout_s)`: block until something arrives or the timeout passes; the runner
    then waits on it instead of sleeping `poll_s` between polls (ZenohClockTransport does)."""

    def publish_clock(self, tick: int, dt_s: float, stop: bool, acks: AckMode = "all") -> None: ...

    def poll(self) -> Iterable[Message]: ...


@dataclass(frozen=True)
class ClockConfig:
    dt_s: float = 0.1  # scenario.dt_s: the TurtleBot3 DDPG control period
    steps: int | None = None  # None: until every robot is done (or the owner stops the run)
    rtf: float | None = None  # None: lockstep; X: real time at X times wall speed
    ack_timeout_s: float = DEFAULT_ACK_TIMEOUT_S
    stop_when_done: bool = True
    poll_s: float = 0.0005  # idle sleep between polls of a transport that has no wait()
    # lockstep with an edge party: wait for the edge's ack alone (see the module docstring)
    edge_acks: bool = False
    # lockstep: relay every robot's truth of a tick in one TruthBatch (see the module docstring)
    truth_relay: bool = True
    relay_timeout_s: float = DEFAULT_RELAY_TIMEOUT_S

    def __post_init__(self) -> None:
        """Every field in its range, else ValueError naming the field (and its flag)."""
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"dt_s must be > 0, got {self.dt_s!r}")
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"steps: --steps must be >= 1, got {self.steps}")
        if self.rtf is not None and not (math.isfinite(self.rtf) and 0 < self.rtf <= 1e4):
            raise ValueError(f"rtf: --rtf must be in (0, 1e4], got {self.rtf!r}")
        if not (math.isfinite(self.ack_timeout_s) and self.ack_timeout_s > 0):
            raise ValueError(
                f"ack_timeout_s: ack timeout must be > 0 s (--ack-timeout), got {self.ack_timeout_s!r}"
            )
        if not (math.isfinite(self.relay_timeout_s) and self.relay_timeout_s > 0):
            raise ValueError(f"relay_timeout_s must be > 0 s, got {self.relay_timeout_s!r}")
        if not (math.isfinite(self.poll_s) and self.poll_s >= 0):
            raise ValueError(f"poll_s must be >= 0 s, got {self.poll_s!r}")


@dataclass
class ClockResult:
    ticks: int = 0  # ticks published (0 .. ticks-1)
    reason: str = ""  # why the run ended: steps, all robots done, or the owner's reason
    lost: dict[str, list[int]] = field(default_factory=dict)  # "robot r0" -> lost ticks
    wall_s: float = 0.0
    ticks_per_s: float = 0.0


class ClockRunner:
    """Drives ticks over a transport. `hook` runs in every wait iteration (the launcher checks its
    children there and may call `drop` or `request_stop`); `on_message` sees every polled message."""

    def __init__(
        self,
        cfg: ClockConfig,
        parties: Iterable[Party],
        robots: Iterable[str],
        transport: ClockTransport,
        *,
        now: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        on_message: Callable[[Message], None] | None = None,
        hook: Callable[[], None] | None = None,
    ) -> None:
        self.cfg = cfg
        parties = list(parties)
        # Clock.acks: "edge" only in lockstep and with an edge to speak for the others
        self.ack_mode: AckMode = "edge" if cfg.edge_acks and cfg.rtf is None and EDGE in parties else "all"
        if self.ack_mode == "edge":
            self.lockstep = Lockstep([EDGE], cfg.ack_timeout_s, covered=parties)
        else:
            self.lockstep = Lockstep(parties, cfg.ack_timeout_s)
        self.robots_active: set[str] = set(robots)
        self.robots_done: set[str] = set()
        self.transport = transport
        self.now, self.sleep = now, sleep
        self.on_message = on_message
        self.hook = hook
        self.stop_reason: str | None = None
        self.tick = 0  # next tick to publish
        # Lockstep: relay each tick's truths in one TruthBatch (for the processes started with
        # --truth-relay), if the transport can publish them
        relaying = cfg.truth_relay and cfg.rtf is None and hasattr(transport, "publish_truths")
        self.relay: TruthRelay | None = TruthRelay(cfg.relay_timeout_s) if relaying else None

    # -- owner controls -------------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason

    def drop(self, party: Party) -> None:
        self.lockstep.drop(party)
        if party.role == "robot":
            self.robots_active.discard(party.ident)

    # -- loop -----------------------------------------------------------------------------------
    def _pump(self) -> None:
        relay = self.relay
        for msg in self.transport.poll():
            if isinstance(msg, Ack):
                without = [Party("robot", r) for r in msg.without_robots]
                without += [Party("ap", a) for a in msg.without_aps]
                self.lockstep.ack(msg.role, msg.ident, msg.h.tick, without)
            elif isinstance(msg, RobotTruth):
                if msg.reached or msg.collided:
                    self.robots_done.add(msg.robot_id)
                if relay is not None:  # out as soon as complete: every robot waits for it
                    for tick, truths in relay.offer(msg, self.robots_active, self.now()):
                        self.transport.publish_truths(tick, truths)
            if self.on_message is not None:
                self.on_message(msg)
        if relay is not None:
            for tick, truths in relay.due(self.robots_active, self.now()):
                self.transport.publish_truths(tick, truths)
            self.transport.wake_on_truths(relay.awaited(self.robots_active))
        if self.hook is not None:
            self.hook()

    def _wait(self, timeout_s: float) -> None:
        """Block until the transport has something, for at most `timeout_s` (and MAX_WAIT_S, so
        the hook runs); a transport without `wait` is polled every `poll_s`."""
        wait = getattr(self.transport, "wait", None)
        if wait is None:
            self.sleep(min(self.cfg.poll_s, max(0.0, timeout_s)))
        else:
            wait(min(MAX_WAIT_S, max(0.0, timeout_s)))

    def _all_done(self) -> bool:
        return self.cfg.stop_when_done and bool(self.robots_active) and self.robots_active <= self.robots_done

    def _close_tick(self) -> None:
        outcome = self.lockstep.finish(self.now())
        for party in outcome.laggards:
            n = len(self.lockstep.lost[party])
            if n <= 5 or n % 100 == 0:  # a stuck party must not flood the terminal
                log.warning(
                    "tick %d lost for %s: %s within %.3g s (%d lost)",
                    outcome.tick,
                    party,
                    "not at the edge" if party in self.lockstep.covered else "no ack",
                    outcome.wall_s,
                    n,
                )

    def run(self) -> ClockResult:
        cfg = self.cfg
        t0 = self.now()
        while True:
            self._pump()
            if self.stop_reason is not None:
                break
            if cfg.steps is not None and self.tick >= cfg.steps:
                self.request_stop(f"{cfg.steps} steps")
                break
            if self._all_done():
                self.request_stop("all robots reached their target or collided")
                break
            if cfg.rtf is not None:
                due_s = t0 + self.tick * cfg.dt_s / cfg.rtf
                while self.now() < due_s and self.stop_reason is None:
                    self._pump()
                    self._wait(due_s - self.now())
                if self.stop_reason is not None:
                    break
                if self.lockstep.tick is not None:
                    self._close_tick()  # deadline: the next tick is due now
            self.lockstep.begin(self.tick, self.now())
            self.transport.publish_clock(self.tick, cfg.dt_s, False, acks=self.ack_mode)
            self.tick += 1
            if cfg.rtf is None:
                while self.stop_reason is None:
                    self._pump()
                    if self.lockstep.complete():
                        break
                    if self.lockstep.timed_out(self.now()):
                        break
                    self._wait(self.lockstep.started_s + self.lockstep.timeout_s - self.now())
                self._close_tick()
        if cfg.rtf is not None and self.lockstep.tick is not None and self.lockstep.waiting:
            # Give the last real-time tick its own period before judging it.
            deadline = self.now() + cfg.dt_s / cfg.rtf
            while not self.lockstep.complete() and self.now() < deadline:
                self._pump()
                self._wait(deadline - self.now())
            self._close_tick()
        self.transport.publish_clock(self.tick, cfg.dt_s, True, acks=self.ack_mode)
        wall_s = self.now() - t0
        return ClockResult(
            ticks=self.tick,
            reason=self.stop_reason or "",
            lost={str(p): ticks for p, ticks in sorted(self.lockstep.lost.items())},
            wall_s=wall_s,
            ticks_per_s=self.tick / wall_s if wall_s > 0 else 0.0,
        )


class ZenohClockTransport:
    """Publishes Clock on darwin/<run>/clock; polls acks, truth and whatever else `extra_keys` names.

    Every key is a `proto.runtime.Inbox` channel (the zenoh callback only appends) drained with
    try_recv in `poll`; `wait` blocks until something arrives. Every frame is decoded strictly; a
    malformed frame is counted and logged, never fatal.
    """

    def __init__(
        self,
        session,
        run: str,
        extra_keys: Iterable[str] = (),
        *,
        boot: int | None = None,
        wake_on_acks: bool = True,
    ):
        from proto import runtime

        self.run = run
        self.stamper = Stamper(run, "clock", boot=time.time_ns() if boot is None else boot)
        self.publisher = runtime.reliable_publisher(session, keys.clock(run))
        self.truth_publisher = runtime.reliable_publisher(session, keys.truths(run))
        # truth first: `poll` decodes lazily, so the relay's batch leaves before the rest is read
        wanted = [keys.all_truth(run), keys.all_acks(run), *extra_keys]
        self.inbox = runtime.Inbox()
        # Only acks wake the lockstep wait (and none in real time, whose wait ends at the due time):
        # truth, link states and events queue quietly and are drained with them (a wake-up per
        # sample cost the launcher ~1,000 wake-ups a tick at K = 16).
        self.subscribers = [
            self.inbox.subscribe(session, k, 65536, wake=wake_on_acks and k == keys.all_acks(run))
            for k in dict.fromkeys(wanted)
        ]
        self.truth_channel = self.subscribers[0]  # wakes only for the relay (`wake_on_truths`)
        self.malformed = runtime.Counters()
        # every refused frame by (key kind, reason): malformed ones, and the header rules'
        self.rejects = runtime.Rejects(log)
        self.session = session
        self.tick: int | None = None  # the newest tick published
        self.layouts = LayoutRevisions()  # the summary's layout history follows the keeper's rule
        self._layout_query = None

    def wait(self, timeout_s: float) -> None:
        self.inbox.wait(timeout_s)

    def publish_clock(self, tick: int, dt_s: float, stop: bool, acks: AckMode = "all") -> None:
        clock = Clock(h=self.stamper.header(tick, "clock"), dt_s=dt_s, stop=stop, acks=acks)
        self.publisher.put(encode(clock))
        self.tick = tick

    def publish_truths(self, tick: int, truths: list[RobotTruth]) -> None:
        ordered = sorted(truths, key=lambda t: t.robot_id)  # the same order whatever the arrival order
        batch = TruthBatch(h=self.stamper.header(tick, "truths"), truths=ordered)
        self.truth_publisher.put(encode(batch))

    def wake_on_truths(self, n: int) -> None:
        """Wake the wait once `n` truths are queued (the relay's next batch may be complete)."""
        self.truth_channel.wake, self.truth_channel.wake_at = n > 0, max(1, n)

    def poll(self) -> Iterator[Message]:
        """Every message waiting, decoded one at a time as the caller takes it (truth first)."""
        from proto import runtime

        yield from self._layout_answers()
        for sub in self.subscribers:
            for sample in runtime.drain(sub):
                key = str(sample.key_expr)
                try:
                    parsed = keys.parse(key)
                    msg = decode_any(sample.payload.to_bytes(), robot_id=parsed.robot_id, ap_id=parsed.ap_id)
                    if isinstance(msg, (RobotTruth, LinkBatch)) and (
                        reason := tick_window(msg.h.tick, self.tick)
                    ):
                        # e.g. tick 2^62: the relay would close its batches on it for good
                        self.rejects.add(parsed.kind, reason, f"tick {msg.h.tick}")
                        continue
                    if isinstance(msg, WorldLayout) and (reason := self.layouts.accept(msg)):
                        self.rejects.add(parsed.kind, reason, f"revision {msg.revision} from {msg.h.sender}")
                        if self.layouts.needs_query and self._layout_query is None:
                            self._layout_query = self.session.get(keys.world(self.run), timeout=2.0)
                        continue
                    yield msg
                except (ProtoError, keys.KeyExprError) as exc:
                    parts = key.split("/")
                    # the stream: truth, link, ack, ... (the last chunk that is not an id)
                    stream = next(
                        (
                            p
                            for p in ("truth", "uplink", "cmd", "links", "ack", "event", "world")
                            if p in parts
                        ),
                        "other",
                    )
                    self.malformed.add(stream)
                    self.rejects.add(runtime.kind_of(key), "malformed", f"{key}: {exc}")

    def _layout_answers(self) -> Iterator[Message]:
        """The keeper's answer to the query a layout gap started (`LayoutRevisions`)."""
        import zenoh

        if self._layout_query is None:
            return
        try:
            while (reply := self._layout_query.try_recv()) is not None:
                if reply.ok is None:
                    continue
                try:
                    layout = decode_any(reply.ok.payload.to_bytes())
                except ProtoError:
                    self.rejects.add("world", "malformed")
                    continue
                if isinstance(layout, WorldLayout) and self.layouts.accept(layout, answered=True) is None:
                    yield layout
        except zenoh.ZError:  # the query is over
            self._layout_query = None

    def close(self) -> None:
        if dropped := self.inbox.dropped():
            log.warning("inbox overflow, oldest dropped: %s", dropped)
        self.inbox.close()
        self.publisher.undeclare()
        self.truth_publisher.undeclare()


def parties_for(robot_ids: Iterable[str], ap_ids: Iterable[str], edge: bool = True) -> list[Party]:
    parties = [Party("robot", r) for r in robot_ids] + [Party("ap", a) for a in ap_ids]
    return parties + ([Party("edge", "edge")] if edge else [])


def main(argv: list[str] | None = None) -> int:
    from proto import runtime
    from twin.scenario import ScenarioError, load_scenario, with_robot_count

    parser = argparse.ArgumentParser(prog="python -m scenarios.clock", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--robots", type=int, help="robot count K (twin.scenario.with_robot_count)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="wait for every ack (default)")
    mode.add_argument("--rtf", type=float, help="real time at this factor; never waits for acks")
    parser.add_argument("--steps", type=int, help="ticks to run (default: until every robot is done)")
    parser.add_argument("--ack-timeout", type=float, default=DEFAULT_ACK_TIMEOUT_S)
    parser.add_argument("--no-edge", action="store_true", help="do not wait for an edge's acks")
    parser.add_argument(
        "--edge-acks",
        action="store_true",
        help="lockstep: wait for the edge's ack alone (robots and APs of this build then do not ack)",
    )
    runtime.add_run_args(parser)
    runtime.add_zenoh_args(parser)
    args = parser.parse_args(argv)
    runtime.setup_logging(args.log_level, "clock")
    try:
        sc = load_scenario(args.scenario)
        if args.robots is not None:
            sc = with_robot_count(sc, args.robots)
        cfg = ClockConfig(
            dt_s=sc.dt_s,
            steps=args.steps,
            rtf=args.rtf,
            ack_timeout_s=args.ack_timeout,
            edge_acks=args.edge_acks and not args.no_edge,
        )
        keys.check_id("run id", args.run)
    except (ScenarioError, ValueError) as exc:
        print(f"clock: {exc}", file=sys.stderr)
        return 2
    stop = runtime.stop_on_signals()
    robot_ids = [r.id for r in sc.robots]
    try:
        opts = runtime.options_from_args(args, user="clock")  # proto.acl: the clock's Zenoh user
    except ValueError as exc:
        print(f"clock: {exc}", file=sys.stderr)
        return 2
    with runtime.open_session(opts) as session:
        transport = ZenohClockTransport(session, args.run, wake_on_acks=args.rtf is None)
        runner = ClockRunner(
            cfg,
            parties_for(robot_ids, [a.id for a in sc.aps], not args.no_edge),
            robot_ids,
            transport,
            hook=lambda: stop.is_set() and runner.request_stop("signal"),
        )
        try:
            result = runner.run()
        finally:
            transport.close()
    print(
        f"clock: {result.ticks} ticks in {result.wall_s:.2f} s ({result.ticks_per_s:.1f}/s): {result.reason}"
    )
    for party, ticks in result.lost.items():
        print(f"clock: {party} lost {len(ticks)} tick(s), first {ticks[:5]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
