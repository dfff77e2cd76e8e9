"""The edge service: the Zenoh shell around `edge.core.EdgeCore` (pure core, imperative shell).

`EdgeService` owns the session's side: a `proto.runtime.Inbox` (callbacks only append; the loop
blocks on it until something arrives and drains it with `try_recv`), the liveliness of robots
and APs, the lockstep wait, the publishers and the clean close. Its `serve` loop is a few named
steps per pass (`_drain_inputs`, `_hold_for_retraining`, `_open_next_tick`, `_serve_open_tick`,
`_twin_slice`, `_wake_on_links`, `_idle`); every decision is the core's (docs/edge.md, "One
tick"). The edge never subscribes to robot truth or to the world keeper's layout: the twin
learns only from sensor frames (docs/architecture.md, "Module placement in the edge").

The names `python -m edge`, the tests and the benchmarks import from here (`EdgeCore`,
`EdgeSettings`, `EdgeConfigError`, `goto_target`) are re-exported from the modules that hold them.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from edge.core import EdgeCore
from edge.policy import Policy
from edge.records import (
    DEFAULT_TICK_TIMEOUT_S,
    EdgeConfigError,
    EdgeSettings,
    Published,
    default_policy_path,
)
from edge.serving import goto_target
from proto import keys
from proto.codec import ProtoError, decode
from proto.messages import Clock, EdgeEvent, LinkBatch, Uplink
from proto.stamp import Freshness

__all__ = [
    "DEFAULT_TICK_TIMEOUT_S",
    "EdgeConfigError",
    "EdgeCore",
    "EdgeService",
    "EdgeSettings",
    "default_policy_path",
    "goto_target",
    "load_policy",
]

log = logging.getLogger("darwin.edge")

# Longest block on the inbox with nothing arriving: bounds how late a stop signal is seen.
MAX_WAIT_S = 0.1
# The edge's main thread is busy most of a K = 16 tick (Modules 1-3). zenoh's receive thread runs
# the inbox callbacks and needs the GIL for each sample: at the default 5 ms switch interval a busy
# main thread lets in about one sample per 5 ms (a K = 16 tick brings ~150 uplinks and link states).
SWITCH_INTERVAL_S = 0.0005


def load_policy(path: Path | None) -> Policy | None:
    if path is None:
        return None
    from edge.ddpg import CheckpointError

    try:
        return Policy.load(path)
    except CheckpointError as exc:
        raise EdgeConfigError(f"cannot load policy: {exc}") from None


class EdgeService:
    """Subscribes, waits for each tick's frames, runs `EdgeCore`, publishes, acks (see module doc)."""

    def __init__(
        self, session: Any, core: EdgeCore, stop: threading.Event, *, out: Callable[[str], None] = print
    ):
        self.session = session
        self.core = core
        self.stop = stop
        self.out = out
        self.run = core.run
        self.clock_fresh = Freshness(core.run)
        self._pubs: dict[str, Any] = {}
        self.live_aps: set[str] = set(core.ap_ids)  # assumed up until a token says otherwise
        self._ap_dead: set[str] = set()
        self.malformed = 0
        # header rules and reject counts (docs/architecture.md "Header rules"), reported at exit
        from proto.runtime import Rejects

        self.rejects = Rejects(log)
        self.stopped_by_clock = False
        self._dt_warned = False
        self._clock_sub: Any = None
        # the loop's state: clock ticks waiting, the open tick and its deadline, the subscriptions
        self._clocks: list[Clock] = []
        self._current: Clock | None = None
        self._deadline = 0.0
        self._inbox: Any = None
        self._subs: dict[str, Any] = {}
        self._alive: dict[str, Any] = {}
        self._token: Any = None

    def _pub(self, key: str) -> Any:
        p = self._pubs.get(key)
        if p is None:
            from proto.runtime import reliable_publisher

            p = self._pubs[key] = reliable_publisher(self.session, key)
        return p

    def publish(self, items: Published) -> None:
        """Encode and put every message. A message that cannot be encoded is a bug in the edge, not
        a reason to stop serving: it is logged, counted and reported as an error event."""
        from proto.codec import encode

        for key, msg in items:
            try:
                data = encode(msg)
            except (TypeError, ValueError, OverflowError) as exc:
                self.core.errors["encode"] += 1
                log.error("cannot encode %s for %s: %s", type(msg).__name__, key, exc)
                if not isinstance(msg, EdgeEvent) or msg.kind != "error":
                    tick = max(msg.h.tick, 0)
                    self.publish(
                        [
                            self.core.event(
                                tick,
                                "error",
                                text=f"edge bug: cannot encode {type(msg).__name__} for {key}: {exc}",
                            )
                        ]
                    )
                continue
            self._pub(key).put(data)

    def _decode(self, sample: Any, cls: type, tick_hint: int) -> Any:
        key = str(sample.key_expr)
        try:
            parsed = keys.parse(key)
            return decode(cls, sample.payload.to_bytes(), robot_id=parsed.robot_id, ap_id=parsed.ap_id)
        except (ProtoError, keys.KeyExprError) as exc:
            self.malformed += 1
            from proto.runtime import kind_of

            if self.rejects.add(kind_of(key), "malformed") > self.rejects.LOGGED:
                return None  # counted; a broken or fuzzing sender must not flood the event key
            self.publish(
                [self.core.error(max(tick_hint, 0), f"malformed frame on {key}: {exc}", cause="malformed")]
            )
            return None

    def serve(self) -> int:
        """Subscribe, then loop over named steps until stopped: drain what arrived, let a
        modelled retraining hold the tick, open the next tick, serve and close it, one slice of
        twin work, then block until something arrives. Returns the exit code (0)."""
        self._subscribe()
        switch_s = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_s, SWITCH_INTERVAL_S))
        try:
            self.core.warm_up()
            self.out("edge ready")
            while not self.stop.is_set():
                got = self._drain_inputs()
                if self._hold_for_retraining():
                    continue
                opened = self._open_next_tick()
                if opened == "stop":
                    break
                if opened == "old":
                    continue
                got |= self._serve_open_tick()
                got |= self._twin_slice()
                got |= self._wake_on_links()
                if not got:
                    self._idle()
        finally:
            self._close(switch_s)
        return 0

    # -- the steps of one pass ---------------------------------------------------------------------
    def _subscribe(self) -> None:
        from proto import runtime

        run, core = self.run, self.core
        n_robots = max(len(core.robots), 1)
        self._inbox = inbox = runtime.Inbox()
        self._subs = {
            "clock": inbox.subscribe(self.session, keys.clock(run), 4096),
            # sensor frames and link states keep the newest (a ring): the oldest are dropped
            "uplink": inbox.subscribe(self.session, keys.all_uplink(run), 64 * n_robots),
            # link batches (one per AP a tick) wake the loop only while a frame waits for them
            # (`_wake_on_links`); otherwise the next clock or uplink drains them
            "link": inbox.subscribe(self.session, keys.all_links(run), 64 * max(core.n_aps, 1), wake=False),
        }
        self._alive = {
            "robot": inbox.liveliness(self.session, f"{keys.run_prefix(run)}/alive/robot/*"),
            "ap": inbox.liveliness(self.session, f"{keys.run_prefix(run)}/alive/ap/*"),
        }
        self._token = runtime.declare_alive(self.session, run, "edge", "edge")
        self._clock_sub = self._subs["clock"]

    def _tick_hint(self) -> int:
        return self._current.h.tick if self._current else self.core.last_tick

    def _live_aps(self) -> tuple[str, ...]:
        return tuple(a for a in self.core.ap_ids if a in self.live_aps)

    def _drain_inputs(self) -> bool:
        """Liveliness, clocks, link batches, then uplinks; True if any sample came."""
        from proto import runtime

        core, got, hint = self.core, False, self._tick_hint()
        for role, channel in self._alive.items():
            for sample in runtime.drain(channel):
                got = True
                self._on_alive(sample, role, hint)
        got |= self._drain_clocks(self._clocks, hint)
        for sample in runtime.drain(self._subs["link"]):
            got = True
            batch = self._decode(sample, LinkBatch, hint)
            if batch is not None and self._in_window(batch.h.tick, "links", hint):
                self.publish(core.on_links(batch))
        for sample in runtime.drain(self._subs["uplink"]):
            got = True
            up = self._decode(sample, Uplink, hint)
            if up is not None and self._in_window(up.h.tick, "uplink", hint):
                self.publish(core.on_uplink(up))
        return got

    def _hold_for_retraining(self) -> bool:
        """Between ticks, swap in retrained weights and announce retrains. With
        `--retrain-hold-ticks` the open tick waits for the earlier ticks' twin and for the
        retraining due by it: True while it does (the pass ends here)."""
        core, current = self.core, self._current
        held = current is not None and core.holding(current.h.tick)
        if current is None or held:
            self.publish(core.poll_retrain(max(core.last_tick, 0)))
        if not held:
            return False
        self._deadline = time.monotonic() + core.settings.tick_timeout_s
        if core.twin_pending():
            out, _ = core.twin_step()
            self.publish(out)
        else:
            self._inbox.wait(0.001)  # the retrainer's thread does not wake the inbox
        return True

    def _open_next_tick(self) -> str:
        """With no tick open, open the next clock tick: "open" (or nothing to open), "stop"
        (the clock said stop) or "old" (a tick already closed; the pass ends)."""
        core = self.core
        if self._current is not None or not self._clocks:
            return "open"
        clocks = self._clocks
        if len(clocks) > 1 and not any(c.stop for c in clocks[:-1]):
            # behind (real time, or the clock timed out on us): serve the newest tick; the
            # skipped ticks' frames are dropped as late, the clock counts them lost
            skipped = clocks[:-1]
            del clocks[:-1]
            core.counts["ticks_skipped"] += len(skipped)
            log.info("behind: skipping ticks %d..%d", skipped[0].h.tick, skipped[-1].h.tick)
        current = clocks.pop(0)
        if current.stop:
            self.stopped_by_clock = True
            log.info("clock stop at tick %d", current.h.tick)
            return "stop"
        if current.h.tick <= core.last_tick:
            core.errors["clock_old_tick"] += 1
            return "old"
        self._current = current
        self._deadline = time.monotonic() + core.settings.tick_timeout_s
        return "open"

    def _serve_open_tick(self) -> bool:
        """Serve each robot of the open tick as soon as its frame and link states are in; close
        the tick when complete, on its deadline, or when a newer tick came (commands and ack
        first: the twin, Modules 1 and 2, does not change them). True if anything was done."""
        core, current = self.core, self._current
        if current is None:
            return False
        got = False
        t, aps = current.h.tick, self._live_aps()
        ready = core.ready_robots(t, aps)
        if ready:
            self.publish(core.serve_robots(t, ready))
            got = True
        done = core.complete(t, aps)
        if done or self._clocks or time.monotonic() >= self._deadline:
            if not done:
                log.info("tick %d closed without %s", t, ", ".join(core.missing(t, aps)) or "nothing")
            self.publish(core.serve_tick(t, timed_out=not done, live_aps=aps).publish)
            self._current = None
            got = True
        return got

    def _twin_slice(self) -> bool:
        """One slice of twin work (one frame's Module 1, or D_t + Module 2) per pass, so a robot's
        frame that arrives meanwhile is served after at most one detection."""
        if not self.core.twin_pending():
            return False
        out, _ = self.core.twin_step()
        self.publish(out)
        return True

    def _wake_on_links(self) -> bool:
        """Link batches wake the loop only while the open tick has a frame waiting for them; True
        if some arrived before they could wake it (drain them now)."""
        link_ch, current = self._subs["link"], self._current
        link_ch.wake = current is not None and self.core.awaits_links(current.h.tick, self._live_aps())
        return bool(link_ch.wake and len(link_ch))

    def _idle(self) -> None:
        """Nothing to do: block until a frame arrives, or the open tick's deadline; a finished
        retraining (real time) is picked up by the next wake-up."""
        wait_s = MAX_WAIT_S if self._current is None else self._deadline - time.monotonic()
        self._inbox.wait(min(wait_s, MAX_WAIT_S))

    def _close(self, switch_s: float) -> None:
        """Stop the retrainer, report the summary (event and stdout), undeclare and close."""
        core = self.core
        if core.retrainer is not None:
            core.retrainer.close()
        summary = core.summary()
        try:
            self.publish([core.event(max(core.last_tick, 0), "info", text=f"edge stopped: {summary}"[:4096])])
        except Exception:  # noqa: BLE001 - the session may already be closing
            pass
        sys.setswitchinterval(switch_s)
        if self._token is not None:
            self._token.undeclare()
        if self._inbox is not None:
            if dropped := self._inbox.dropped():
                log.warning("inbox overflow, oldest dropped: %s", dropped)
            self._inbox.close()
        for p in self._pubs.values():
            p.undeclare()
        self.out(f"edge stopped: {summary}")
        self.out(self.rejects.report_line("edge"))

    def _in_window(self, tick: int, kind: str, current: int) -> bool:
        """A frame's tick within TICK_WINDOW of the clock's (proto.stamp.tick_window), else counted."""
        from proto.stamp import tick_window

        reason = tick_window(tick, current)
        if reason is not None:
            self.rejects.add(kind, reason, f"tick {tick}")
        return reason is None

    def _drain_clocks(self, clocks: list[Clock], tick_hint: int) -> bool:
        """Move waiting Clock messages into `clocks` (fresh ones only); True if any sample came."""
        from proto import runtime

        core = self.core
        got = False
        for sample in runtime.drain(self._clock_sub):
            got = True
            c = self._decode(sample, Clock, tick_hint)
            if c is None:
                continue
            from proto.stamp import clock_tick_window

            newest = clocks[-1].h.tick if clocks else core.last_tick
            # the window first: Freshness records what it accepts, so a refused frame must not
            # reach it (a forged restart's boot would lock the real clock out)
            reason = (None if c.stop else clock_tick_window(c.h.tick, newest)) or (
                self.clock_fresh.check(c.h, "clock")
            )
            if reason is not None:
                core.errors[f"clock_{reason}"] += 1
                self.rejects.add("clock", reason, f"tick {c.h.tick} boot {c.h.boot}")
                continue
            if not self._dt_warned and abs(c.dt_s - core.dt_s) > 1e-9:
                self._dt_warned = True
                self.publish(
                    [
                        core.error(
                            c.h.tick,
                            f"clock dt_s {c.dt_s:g} differs from scenario {core.scenario.name}'s dt_s "
                            f"{core.dt_s:g}: the edge predicts motion (safety stop) with the scenario's",
                            cause="clock_dt",
                        )
                    ]
                )
            clocks.append(c)
        return got

    def _on_alive(self, sample: Any, role: str, tick: int) -> None:
        import zenoh

        try:
            ident = keys.parse(str(sample.key_expr)).ident or ""
        except keys.KeyExprError:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        if role == "robot":
            self.publish(self.core.mark_alive(ident, alive, max(tick, 0)))
        elif ident in self.core.ap_ids:
            if alive:
                self.live_aps.add(ident)
                self._ap_dead.discard(ident)
            elif ident not in self._ap_dead:
                self._ap_dead.add(ident)
                self.live_aps.discard(ident)
                self.publish(
                    [
                        self.core.error(
                            max(tick, 0),
                            f"AP {ident} is dead (its liveliness token vanished)",
                            cause="ap_dead",
                        )
                    ]
                )
