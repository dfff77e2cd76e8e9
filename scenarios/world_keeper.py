"""The world keeper: owns the true obstacle layout of a run, with a revision number.

`python -m scenarios.world_keeper --scenario s2 --run R` (the launcher starts it with
`--config FILE`, the `world` section of its run config file; flags given override it):
- answers queries on `darwin/<run>/world` with the current `WorldLayout` (late joiners);
- publishes every new revision on `darwin/<run>/world`;
- answers `WorldOp` queries on `darwin/<run>/world/op` with a `WorldOpReply`, validating every op
  (twin.layout): an invalid op gets a clear error and leaves the layout unchanged;
- follows robot truth poses (no obstacle may be dropped on a robot) and the clock (each revision
  records the tick it took effect, for the summary's time-to-adapt).

The edge never reads this layout: true layouts go to Rerun and to evaluation only.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field

import zenoh

from proto import acl, keys, runtime
from proto.codec import ProtoError, decode, encode
from proto.messages import Clock, RobotTruth, TruthBatch, WorldLayout, WorldOp, WorldOpReply
from proto.stamp import Freshness, Stamper, clock_tick_window
from twin.layout import Layout, LayoutError, apply_op, initial_layout, to_wire
from twin.scenario import Scenario, ScenarioError, load_scenario, with_robot_count


@dataclass
class WorldKeeper:
    """The keeper's state and rules, without I/O (the loop below feeds it)."""

    scenario: Scenario
    stamper: Stamper
    layout: Layout = field(init=False)
    tick: int = 0
    robot_xy: dict[str, tuple[float, float]] = field(default_factory=dict)
    history: list[tuple[int, int, str]] = field(default_factory=list)  # (revision, tick, cause)
    counters: runtime.Counters = field(default_factory=runtime.Counters)
    rejects: runtime.Rejects = field(default_factory=runtime.Rejects)  # by (key kind, reason)

    def __post_init__(self) -> None:
        self.layout = initial_layout(self.scenario)
        # Until the robots report truth, assume they stand at their scenario start poses.
        self.robot_xy.update({r.id: (r.start.x_m, r.start.y_m) for r in self.scenario.robots})
        self.history.append((self.layout.revision, 0, "scenario"))

    def layout_msg(self, cause: str = "") -> WorldLayout:
        return WorldLayout(
            h=self.stamper.header(self.tick, "world"),
            revision=self.layout.revision,
            obstacles=[to_wire(b) for b in self.layout.obstacles],
            cause=cause,
        )

    def handle_op(self, op: WorldOp) -> tuple[WorldOpReply, WorldLayout | None]:
        try:
            new = apply_op(
                self.layout,
                op.op,
                self.scenario,
                self.robot_xy,
                op.obstacle_id,
                op.cx_m,
                op.cy_m,
                op.w_m,
                op.h_m,
            )
        except LayoutError as exc:
            self.counters.add("op_refused")
            self.rejects.add("world_op", "refused")
            reply = WorldOpReply(
                h=self.stamper.header(self.tick, "reply"),
                ok=False,
                revision=self.layout.revision,
                error=str(exc),
            )
            return reply, None
        changed = new.revision != self.layout.revision
        self.layout = new
        cause = f"{op.op} {op.obstacle_id}".strip()
        if changed:
            self.history.append((new.revision, self.tick, cause))
        reply = WorldOpReply(
            h=self.stamper.header(self.tick, "reply"),
            ok=True,
            revision=new.revision,
            obstacles=[to_wire(b) for b in new.obstacles],
        )
        return reply, (self.layout_msg(cause) if changed else None)


def serve(
    session: zenoh.Session,
    keeper: WorldKeeper,
    run: str,
    stop,
    log,
    ready=lambda: None,
    truth_relay: bool = False,
) -> None:
    """`truth_relay`: read the robots' poses from the lockstep clock's TruthBatch (one a tick)."""
    world_key = keys.world(run)
    publisher = runtime.reliable_publisher(session, world_key)
    # zenoh callbacks only append to the inbox; the loop blocks on it (no polling)
    inbox = runtime.Inbox()
    layout_q = inbox.queryable(session, world_key, 256)
    op_q = inbox.queryable(session, keys.world_op(run), 256)
    # poses and the tick matter only when an op comes: they queue quietly (no wake-up per sample)
    truth_key = keys.truths(run) if truth_relay else keys.all_truth(run)
    truth_sub = inbox.subscribe(session, truth_key, 1024, wake=False)
    clock_sub = inbox.subscribe(session, keys.clock(run), 16, wake=False)
    token = runtime.declare_alive(session, run, "world", "world")
    clock_fresh = Freshness(run)
    last_clock: int | None = None  # the newest clock tick taken (None: none yet, a late joiner)
    try:
        publisher.put(encode(keeper.layout_msg("scenario")))
        ready()  # only now: every queryable and subscriber is declared (no race with a fast CLI)
        while not stop.is_set():
            busy = False
            for sample in runtime.drain(clock_sub):
                try:
                    clock = decode(Clock, sample.payload.to_bytes())
                except ProtoError as exc:
                    keeper.counters.add("malformed_clock")
                    keeper.rejects.add("clock", "malformed", exc)
                    continue
                # each revision records the tick it took effect: a forged tick must not move it
                # the window first: Freshness records what it accepts (see robot_agent.service)
                reason = (None if clock.stop else clock_tick_window(clock.h.tick, last_clock)) or (
                    clock_fresh.check(clock.h, "clock")
                )
                if reason is not None:
                    keeper.rejects.add("clock", reason, f"tick {clock.h.tick}")
                    continue
                if not clock.stop:
                    last_clock = max(last_clock or 0, clock.h.tick)
                keeper.tick = max(keeper.tick, clock.h.tick)
            for sample in runtime.drain(truth_sub):
                busy = True
                try:
                    if truth_relay:
                        truths = decode(TruthBatch, sample.payload.to_bytes()).truths
                    else:
                        rid = keys.parse(str(sample.key_expr)).robot_id
                        truths = [decode(RobotTruth, sample.payload.to_bytes(), robot_id=rid)]
                    for t in truths:
                        keeper.robot_xy[t.robot_id] = (t.x_m, t.y_m)
                except (ProtoError, keys.KeyExprError) as exc:
                    keeper.counters.add("malformed_truth")
                    keeper.rejects.add("truth", "malformed", exc)
            while (query := layout_q.try_recv()) is not None:
                busy = True
                query.reply(world_key, encode(keeper.layout_msg("query")))
            while (query := op_q.try_recv()) is not None:
                busy = True
                reply, update = _answer_op(keeper, query, log)
                query.reply(keys.world_op(run), encode(reply))
                if update is not None:
                    publisher.put(encode(update))
                    log.info("revision %d at tick %d: %s", update.revision, keeper.tick, update.cause)
            if not busy:
                inbox.wait(0.1)  # the timeout only bounds how late a stop is seen
    finally:
        token.undeclare()
        inbox.close()
        publisher.undeclare()


def _answer_op(keeper: WorldKeeper, query: zenoh.Query, log) -> tuple[WorldOpReply, WorldLayout | None]:
    payload = query.payload.to_bytes() if query.payload is not None else b""
    try:
        op = decode(WorldOp, payload)
    except ProtoError as exc:
        keeper.counters.add("malformed_op")
        keeper.rejects.add("world_op", "malformed", exc)
        reply = WorldOpReply(
            h=keeper.stamper.header(keeper.tick, "reply"),
            ok=False,
            revision=keeper.layout.revision,
            error=f"malformed request: {exc}",
        )
        return reply, None
    reply, update = keeper.handle_op(op)
    if not reply.ok:
        log.warning("refused %s %s: %s", op.op, op.obstacle_id, reply.error)
    return reply, update


@dataclass(frozen=True)
class KeeperConfig:
    """What `python -m scenarios.world_keeper` runs with (its flags, checked here)."""

    scenario: Scenario
    run: str
    zenoh: runtime.ZenohOptions
    truth_relay: bool = False  # read the robots' poses from the lockstep clock's relay

    def __post_init__(self) -> None:
        keys.check_id("run id", self.run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m scenarios.world_keeper", description=__doc__)
    parser.add_argument("--scenario", required=True, help="scenario file or shipped name")
    parser.add_argument("--robots", type=int, help="robot count K (twin.scenario.with_robot_count)")
    parser.add_argument("--seed", type=int, help="accepted like every process's; the keeper draws nothing")
    parser.add_argument(
        "--truth-relay",
        action="store_true",
        help="read the robots' poses from the lockstep clock's relay (darwin up sets it)",
    )
    runtime.add_run_args(parser)
    runtime.add_zenoh_args(parser)
    runtime.add_config_arg(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = runtime.parse_with_config(build_parser(), argv, "world")
    log = runtime.setup_logging(args.log_level, "world")
    try:
        scenario = load_scenario(args.scenario)
        if args.robots is not None:
            scenario = with_robot_count(scenario, args.robots)
        cfg = KeeperConfig(
            scenario=scenario,
            run=args.run,
            zenoh=runtime.options_from_args(args, user=acl.user_for("world")),
            truth_relay=args.truth_relay,
        )
    except (ScenarioError, ValueError) as exc:  # CredentialsError is a ValueError
        print(f"world keeper: {exc}", file=sys.stderr)
        return 2
    stop = runtime.stop_on_signals()
    keeper = WorldKeeper(cfg.scenario, Stamper(cfg.run, "world", boot=time.time_ns()))
    keeper.rejects.log = log
    with runtime.open_session(cfg.zenoh) as session:
        serve(
            session,
            keeper,
            cfg.run,
            stop,
            log,
            ready=lambda: print(
                f"world keeper ready: run {cfg.run}, revision {keeper.layout.revision}", flush=True
            ),
            truth_relay=cfg.truth_relay,
        )
    log.info("stopped; counters %s", keeper.counters.counts)
    print(keeper.rejects.report_line("world"), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
