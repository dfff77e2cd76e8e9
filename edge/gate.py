"""The edge's link gate (docs/architecture.md, "The lockstep tick", step 4): pure, no I/O, no clock.

Per robot the gate keeps the association and the newest link entry (`LinkEntry`, as it came in its
AP's `LinkBatch`) from every AP, and decides for each tick `t` what happens to the robot's uplink
frame of `t` and to the command for `t + 1`, using the *associated* AP's entry for `t`:

- **outage** (Eq. 12: SNR of the associated AP < lambda): the uplink of `t` is dropped and the
  downlink command is withheld, so the robot keeps its previous action (Sec. 4.3.5);
- **handover** (the new link is unusable for `ceil(handover_delay_s / dt_s)` ticks): the uplink is
  held (delayed) until the link's `until_tick`; at that tick it is released if it is still the
  newest frame of that robot, otherwise dropped as `superseded` (a stale frame must never drive the
  policy when a fresher one exists). No command is sent while the link is unusable;
- **stale or out of order** (`proto.stamp.Freshness` over (boot, seq), or a tick the gate has
  already closed): dropped when offered;
- **no link entry** from the associated AP for `t` (AP process dead or late beyond the edge's
  timeout): dropped as `no_link`; the emulator only knows a link exists from its AP's report.

Every dropped or delayed frame is counted per robot and per reason, and returned as a
`FrameEvent` so that the service can publish `EdgeEvent(kind="frame_dropped" | "frame_delayed")`.
Counter names are `"<direction>:<reason>"`, direction `uplink` or `downlink`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from proto.messages import Header, LinkBatch, LinkEntry, Uplink
from proto.runtime import Counters
from proto.stamp import Freshness

DROP_OUTAGE = "outage"
DELAY_HANDOVER = "handover"
DROP_SUPERSEDED = "superseded"  # a held frame that is no longer the robot's newest at release
DROP_NO_LINK = "no_link"
DROP_LATE = "late"  # arrived after the gate closed its tick
DROP_UNKNOWN_ROBOT = "unknown_robot"
DROP_DUPLICATE_TICK = "duplicate_tick"
DROP_OVERFLOW = "overflow"  # more than `keep_ticks` frames waiting: the oldest is dropped
# plus proto.stamp.Freshness's "stale_seq", "stale_boot" and "foreign_run"

Direction = Literal["uplink", "downlink"]
EventKind = Literal["dropped", "delayed"]


@dataclass(frozen=True)
class FrameEvent:
    """One dropped or delayed frame: what the service publishes as an EdgeEvent."""

    kind: EventKind
    robot_id: str
    tick: int  # the tick the frame belongs to (uplink) or was computed for (downlink: t)
    reason: str
    direction: Direction = "uplink"
    until_tick: int | None = None  # for delays: when the link is usable again


@dataclass(frozen=True)
class GateResult:
    """The gate's verdict on one robot for one tick."""

    robot_id: str
    tick: int
    frame: Uplink | None  # the uplink that passes this tick (its own, or a released held one)
    downlink_usable: bool  # a command for t + 1 may be sent
    ap_id: str | None  # the associated AP for tick t (None: unknown)
    link: LinkEntry | None  # the associated AP's (`ap_id`) entry for t
    snr_db: dict[str, float]  # newest SNR per AP (tick t where known)
    events: tuple[FrameEvent, ...] = ()
    released: bool = False  # `frame` is a held frame released after a handover


@dataclass
class _RobotLinks:
    assoc_ap: str | None = None
    newest: dict[str, tuple[int, LinkEntry]] = field(default_factory=dict)  # per AP: (tick, entry)
    by_tick: dict[int, dict[str, LinkEntry]] = field(default_factory=dict)  # tick -> AP -> entry
    pending: dict[int, Uplink] = field(default_factory=dict)  # offered, not yet gated
    held: Uplink | None = None
    held_until_tick: int = 0
    newest_uplink_tick: int = -1
    closed_tick: int = -1  # every tick <= this one has been gated


class Gate:
    """Gates every robot's frames by its associated AP's link entry (see the module docstring).

    `keep_ticks` bounds the per-tick link memory (a real edge keeps only what it needs).
    """

    def __init__(
        self,
        run: str,
        robot_ids: list[str] | tuple[str, ...],
        ap_ids: list[str] | tuple[str, ...],
        *,
        initial_assoc: dict[str, str] | None = None,
        keep_ticks: int = 64,
    ):
        if not ap_ids:
            raise ValueError("the gate needs at least one AP id")
        self.run = run
        self.ap_ids = tuple(ap_ids)
        self.keep_ticks = int(keep_ticks)
        self._robots: dict[str, _RobotLinks] = {rid: _RobotLinks() for rid in robot_ids}
        for rid, ap in (initial_assoc or {}).items():
            if rid in self._robots:
                self._robots[rid].assoc_ap = ap
        self._uplink_fresh = Freshness(run)
        self._link_fresh = Freshness(run)
        self.counters: dict[str, Counters] = {rid: Counters() for rid in robot_ids}
        self.rejected = Counters()  # link entries and frames that name no known robot or AP

    # -- bookkeeping ------------------------------------------------------------------------------
    @property
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(self._robots)

    def association(self, robot_id: str) -> str | None:
        return self._robots[robot_id].assoc_ap

    def _count(self, ev: FrameEvent) -> FrameEvent:
        self.counters[ev.robot_id].add(f"{ev.direction}:{ev.reason}")
        return ev

    def counts(self, robot_id: str) -> dict[str, int]:
        return dict(self.counters[robot_id].counts)

    # -- input ------------------------------------------------------------------------------------
    def offer_link(self, ap_id: str, h: Header, entry: LinkEntry) -> str | None:
        """Store one entry of AP `ap_id`'s `LinkBatch` with header `h` (its tick is `h.tick`);
        returns a reject reason (unknown robot/AP, stale) or None."""
        r = self._robots.get(entry.robot_id)
        if r is None:
            self.rejected.add("link:unknown_robot")
            return DROP_UNKNOWN_ROBOT
        if ap_id not in self.ap_ids:
            self.rejected.add("link:unknown_ap")
            return "unknown_ap"
        # per robot: the batch's seq rises per AP, so each robot's stream sees it rise too
        reason = self._link_fresh.check(h, f"link/{entry.robot_id}")
        if reason is not None:
            self.rejected.add(f"link:{reason}")
            return reason
        tick = h.tick
        old = r.newest.get(ap_id)
        if old is None or tick >= old[0]:
            r.newest[ap_id] = (tick, entry)
        r.by_tick.setdefault(tick, {})[ap_id] = entry
        if len(r.by_tick) > self.keep_ticks:
            for t in sorted(r.by_tick)[: len(r.by_tick) - self.keep_ticks]:
                del r.by_tick[t]
        return None

    def offer_links(self, batch: LinkBatch) -> list[str | None]:
        """Every entry of one AP's batch (`offer_link`): each entry's reject reason, or None."""
        return [self.offer_link(batch.ap_id, batch.h, e) for e in batch.links]

    def offer_uplink(self, up: Uplink) -> FrameEvent | None:
        """Queue an uplink for gating at its tick; a stale or late frame is dropped (and returned)."""
        rid = up.robot_id
        r = self._robots.get(rid)
        if r is None:
            self.rejected.add("uplink:unknown_robot")
            return None
        tick = up.h.tick
        reason = self._uplink_fresh.check(up.h, f"uplink/{rid}")
        if reason is None and tick <= r.closed_tick:
            reason = DROP_LATE
        if reason is None and tick in r.pending:
            reason = DROP_DUPLICATE_TICK
        if reason is not None:
            return self._count(FrameEvent("dropped", rid, tick, reason))
        r.pending[tick] = up
        r.newest_uplink_tick = max(r.newest_uplink_tick, tick)
        if len(r.pending) > self.keep_ticks:
            # frames for ticks the edge never reaches (a robot far ahead of the clock, or a bogus
            # header tick) must not grow memory without bound: the oldest goes
            oldest = min(r.pending)
            old = r.pending.pop(oldest)
            return self._count(FrameEvent("dropped", rid, old.h.tick, DROP_OVERFLOW))
        return None

    def has_uplink(self, robot_id: str, tick: int) -> bool:
        return tick in self._robots[robot_id].pending

    def has_links(self, robot_id: str, tick: int, ap_ids: tuple[str, ...] | list[str] | None = None) -> bool:
        got = self._robots[robot_id].by_tick.get(tick, {})
        return all(a in got for a in (self.ap_ids if ap_ids is None else ap_ids))

    # -- the decision ------------------------------------------------------------------------------
    def step(self, robot_id: str, tick: int) -> GateResult:
        """Gate robot `robot_id` for tick `tick` (call once per tick, in increasing tick order)."""
        r = self._robots[robot_id]
        events: list[FrameEvent] = []
        links_t = r.by_tick.get(tick, {})
        # Association: the AP that reports `associated` for t (the APs' echo of the robot's radio,
        # `RobotTruth.ap_id`); otherwise the last one reported (at start: the strongest AP at the
        # robot's start pose, `initial_assoc`).
        for ap in self.ap_ids:
            e = links_t.get(ap)
            if e is not None and e.associated:
                r.assoc_ap = ap
                break
        link = links_t.get(r.assoc_ap) if r.assoc_ap is not None else None
        snr = {ap: e.snr_db for ap, (_, e) in r.newest.items()}
        snr.update({ap: e.snr_db for ap, e in links_t.items()})

        # Frames older than t that were never gated (a tick the service skipped) are dropped late.
        for old_tick in sorted(k for k in r.pending if k < tick):
            events.append(self._count(FrameEvent("dropped", robot_id, old_tick, DROP_LATE)))
            del r.pending[old_tick]
        frame = r.pending.pop(tick, None)
        r.closed_tick = max(r.closed_tick, tick)

        if link is None:
            usable, reason, until = False, DROP_NO_LINK, tick
        elif link.outage:
            usable, reason, until = False, DROP_OUTAGE, link.until_tick
        elif link.in_handover:
            usable, reason, until = False, DELAY_HANDOVER, max(link.until_tick, tick + 1)
        else:
            usable, reason, until = True, "", tick

        released = False
        # A held frame is released only while it is the newest; any newer frame supersedes it.
        if r.held is not None and (frame is not None or r.newest_uplink_tick > r.held.h.tick):
            events.append(self._count(FrameEvent("dropped", robot_id, r.held.h.tick, DROP_SUPERSEDED)))
            r.held = None
        if r.held is not None and usable and tick >= r.held_until_tick:
            frame, r.held, released = r.held, None, True

        passed: Uplink | None = None
        if frame is not None and not released:
            if usable:
                passed = frame
            elif reason == DELAY_HANDOVER:
                r.held, r.held_until_tick = frame, until
                events.append(self._count(FrameEvent("delayed", robot_id, tick, reason, until_tick=until)))
            else:
                events.append(self._count(FrameEvent("dropped", robot_id, tick, reason)))
        elif released:
            passed = frame
        if not usable and (frame is not None or r.held is not None):
            # The command for t + 1 is withheld over an unusable downlink (Sec. 4.3.5: the robot
            # keeps its previous action). A withheld command is never sent later (a fresher one
            # will exist), so it counts as dropped, once per tick a frame was waiting to be served.
            events.append(self._count(FrameEvent("dropped", robot_id, tick, reason, direction="downlink")))
        # forget link entries the gate can no longer need
        for t in [k for k in r.by_tick if k < tick - self.keep_ticks]:
            del r.by_tick[t]
        return GateResult(
            robot_id=robot_id,
            tick=tick,
            frame=passed,
            downlink_usable=usable,
            ap_id=r.assoc_ap,
            link=link,
            snr_db=snr,
            events=tuple(events),
            released=released,
        )

    def forget(self, robot_id: str) -> None:
        """A dead robot: drop its pending and held frames (not counted: nothing will be served)."""
        r = self._robots[robot_id]
        r.pending.clear()
        r.held = None
