"""One AP's rules without I/O: robot truth in, link batches and lockstep acks out.

Step 3 of the lockstep tick (docs/architecture.md): for every robot's `RobotTruth(tick=t)` the AP

1. draws the SNR *vector* of all APs at the true pose from the robot's replay stream
   `twin.seeds.stream(seed, "rf", rid)` (twin.replay.RadioTwin, Sec. 5.5.1). Every AP process
   draws the same vector (same stream, advanced once per tick per robot, in tick order), so the
   robot's `LinkTracker` state is identical in every AP and in the in-process environment;
2. steps that robot's `twin.link.LinkTracker` with the association the truth reports (`ap_id`, the
   AP the robot's radio is on; a truth without one (an older robot) counts as the strongest AP at
   the robot's pose, `twin.link.boot_ap_index`, which is where a radio starts);
3. builds the robot's `LinkEntry` of tick t for *its own* AP: snr_db, associated, outage (Eq. 12:
   associated and SNR < lambda), in_handover and until_tick (associated and inside the handover
   delay), keeps it for the tick's `LinkBatch` and returns it.

Once the links of every expected robot of tick t are in (or `ack_timeout_s` after the first truth of
t), `due` returns tick t's `LinkBatch` (one message for all robots: a put costs about the same
whatever its size) and, unless the clock said `acks="edge"`, its `Ack`; a robot whose liveliness
token went away is no longer waited for. A truth for a tick already published (a late robot) goes
out at once in a batch of its own. Stale or duplicate frames (proto.stamp.Freshness on (boot, seq))
and ticks that do not advance a robot are dropped and counted, so a replayed burst never advances a
stream.

World updates (`WorldLayout` revisions) move the shadows: `RadioTwin.set_obstacles` recomputes only
the shelves that moved. For a measured campaign the rule is "measured + model difference": the
measured samples stay the base and the propagation model adds the change caused by the moved
shelves (twin/replay.py, docs/rf.md).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from proto.messages import Ack, AckMode, Clock, LinkBatch, LinkEntry, RobotTruth, WorldLayout
from proto.runtime import Counters
from proto.stamp import Freshness, Stamper
from twin.layout import from_wire
from twin.link import LinkTracker, boot_ap_index
from twin.replay import RadioTwin
from twin.scenario import Scenario
from twin.seeds import stream

DEFAULT_ACK_TIMEOUT_S = 1.0  # wall time a tick waits for missing robots before a partial ack


class ApConfigError(ValueError):
    """The AP cannot start: names the bad argument and what is allowed."""


@dataclass
class _RobotLink:
    rng: np.random.Generator
    tracker: LinkTracker
    last_tick: int | None = None


@dataclass
class _Pending:
    first_seen_s: float
    done: set[str] = field(default_factory=set)  # expected robots whose link of the tick is in
    links: list[LinkEntry] = field(default_factory=list)  # the tick's batch (every robot)


class ApCore:
    """The AP emulator's state and rules; the zenoh loop in `service.py` feeds it."""

    def __init__(
        self,
        scenario: Scenario,
        ap_id: str,
        run: str,
        stamper: Stamper,
        seed: int | None = None,
        robot_ids: Iterable[str] | None = None,
        ack_timeout_s: float = DEFAULT_ACK_TIMEOUT_S,
        radio: RadioTwin | None = None,
    ):
        ids = [a.id for a in scenario.aps]
        if ap_id not in ids:
            raise ApConfigError(f"--ap {ap_id!r}: scenario {scenario.name} has APs {ids}")
        if not ack_timeout_s > 0 or not math.isfinite(ack_timeout_s):
            raise ApConfigError(f"ack timeout must be a positive number of seconds, got {ack_timeout_s}")
        self.scenario = scenario
        self.ap_id = ap_id
        self.ap_index = ids.index(ap_id)
        self.run = run
        self.stamper = stamper
        self.seed = scenario.seed if seed is None else seed
        self.expected = (
            frozenset(r.id for r in scenario.robots) if robot_ids is None else frozenset(robot_ids)
        )
        self.gone: set[str] = set()  # expected robots whose liveliness token went away
        self.ack_timeout_s = ack_timeout_s
        # The map's own randomness (fading of a modelled map, e.g. the warehouse) comes from the
        # scenario seed's "rf"/"map" stream, as in edge.env: every AP process builds the same map.
        self.radio = radio if radio is not None else RadioTwin(scenario, stream(scenario.seed, "rf", "map"))
        self._ap_lookup = {a: i for i, a in enumerate(ids)}
        self.links: dict[str, _RobotLink] = {}
        self.freshness = Freshness(run)
        self.counters = Counters()
        self.revision: int | None = None
        self.clock_tick = -1
        self._pending: dict[int, _Pending] = {}
        self._late: list[tuple[int, LinkEntry]] = []  # links of ticks already published or left
        self._last_acked = -1
        self.stop_seen = False
        self.ack_mode: AckMode = "all"  # the clock's (Clock.acks): "edge" = the APs do not ack

    # -- truth -> link entry ---------------------------------------------------------------------

    def _link(self, rid: str) -> _RobotLink:
        link = self.links.get(rid)
        if link is None:
            if rid not in self.expected:
                self.counters.add("unexpected_robot")
            tracker = LinkTracker(self.scenario.aps, self.scenario.dt_s, self.scenario.rf.outage_db)
            link = _RobotLink(stream(self.seed, "rf", rid), tracker)
            self.links[rid] = link
        return link

    def boot_ap(self, x_m: float, y_m: float) -> int:
        return boot_ap_index(self.radio.mean_snr_db(x_m, y_m))

    def handle_truth(self, truth: RobotTruth, now_s: float) -> LinkEntry | None:
        """This AP's link entry for the truth's robot and tick (kept for the tick's batch), or None
        if the frame is dropped."""
        reason = self.freshness.check(truth.h, f"truth/{truth.robot_id}")
        if reason is not None:
            self.counters.add(f"truth_{reason}")
            return None
        tick = truth.h.tick
        link = self._link(truth.robot_id)
        if link.last_tick is not None and tick <= link.last_tick:
            self.counters.add("truth_stale_tick")  # e.g. a restarted robot repeating a tick
            return None
        if tick <= self._last_acked and truth.robot_id in self.expected:
            self.counters.add("truth_after_ack")  # still computed: the stream must advance
        if truth.ap_id:
            assoc = self._ap_lookup.get(truth.ap_id)
            if assoc is None:
                # A radio cannot be on an AP that does not exist; keep the association it had.
                self.counters.add("truth_unknown_ap")
                assoc = link.tracker.assoc
        else:
            assoc = link.tracker.assoc
        if assoc is None:
            assoc = self.boot_ap(truth.x_m, truth.y_m)
        snr_db = self.radio.snr_db(truth.x_m, truth.y_m, link.rng)
        status = link.tracker.step(tick, snr_db, assoc)
        link.last_tick = tick
        self.counters.add("links")
        mine = status.assoc == self.ap_index
        entry = LinkEntry(
            robot_id=truth.robot_id,
            snr_db=float(status.snr_db[self.ap_index]),
            associated=mine,
            outage=mine and status.outage,
            in_handover=mine and status.in_handover,
            until_tick=status.until_tick if mine else tick,
        )
        if tick > self._last_acked and tick >= self.clock_tick:
            pending = self._pending.get(tick)
            if pending is None:
                pending = self._pending[tick] = _Pending(now_s)
            pending.links.append(entry)
            if truth.robot_id in self.expected:
                pending.done.add(truth.robot_id)
        else:
            self._late.append((tick, entry))  # its tick's batch is out (or left): on its own
        return entry

    # -- lockstep acks ---------------------------------------------------------------------------

    def _batch(self, tick: int, links: list[LinkEntry]) -> LinkBatch:
        # one seq stream for every batch of this AP: receivers see it rise batch after batch
        return LinkBatch(h=self.stamper.header(tick, "links"), ap_id=self.ap_id, links=links)

    def due(self, now_s: float) -> list[LinkBatch | Ack]:
        """Messages to publish now, oldest tick first: late links (a batch per tick), then for each
        complete tick, and each tick past the ack timeout, its batch and (acks "all") its ack."""
        out: list[LinkBatch | Ack] = []
        if self._late:
            by_tick: dict[int, list[LinkEntry]] = {}
            for tick, entry in self._late:
                by_tick.setdefault(tick, []).append(entry)
            self._late.clear()
            out.extend(self._batch(tick, links) for tick, links in sorted(by_tick.items()))
        for tick in sorted(self._pending):
            p = self._pending[tick]
            complete = (self.expected - self.gone) <= p.done
            timed_out = now_s - p.first_seen_s >= self.ack_timeout_s
            if not (complete or timed_out):
                continue
            if not complete:
                self.counters.add("partial_ack")
            for older in [t for t in self._pending if t < tick]:
                # a newer tick is done: the clock has moved past these; their links still go out
                out.append(self._batch(older, self._pending.pop(older).links))
                self.counters.add("ack_skipped")
            del self._pending[tick]
            self._last_acked = tick
            out.append(self._batch(tick, p.links))
            if self.ack_mode == "all":
                out.append(Ack(h=self.stamper.header(tick, "ack"), role="ap", ident=self.ap_id))
        return out

    def truths_awaited(self) -> int:
        """How many more truths the oldest open tick waits for (at least 1): the service's inbox
        wakes once that many are queued, not once per robot (a wake-up costs ~0.1 ms)."""
        live = self.expected - self.gone
        if self._pending:
            return max(1, len(live - self._pending[min(self._pending)].done))
        return max(1, len(live))

    def due_acks(self, now_s: float) -> list[Ack]:
        """The acks among `due(now_s)` (tests of the ack rule)."""
        return [m for m in self.due(now_s) if isinstance(m, Ack)]

    def robot_gone(self, rid: str) -> None:
        """A robot's liveliness token went away (it died or stopped): its ticks are not waited for."""
        if rid in self.expected and rid not in self.gone:
            self.gone.add(rid)
            self.counters.add("robot_gone")

    def robot_back(self, rid: str) -> None:
        """A robot's token (re)appeared: its truths are waited for again."""
        self.gone.discard(rid)

    def handle_clock(self, clock: Clock) -> None:
        """The clock's tick: ticks it has left behind are no longer waited for (their links go
        out with the next `due`, without an ack); its ack mode holds from now on."""
        self.clock_tick = max(self.clock_tick, clock.h.tick)
        self.stop_seen = self.stop_seen or clock.stop
        if not clock.stop:
            self.ack_mode = clock.acks
        for tick in [t for t in self._pending if t < self.clock_tick]:
            self._late.extend((tick, entry) for entry in self._pending.pop(tick).links)
            self.counters.add("ack_abandoned")

    # -- world -----------------------------------------------------------------------------------

    def handle_world(self, layout: WorldLayout) -> bool:
        """Apply a newer layout revision to the radio map; True if the map changed."""
        if self.revision is not None and layout.revision <= self.revision:
            self.counters.add("world_stale")
            return False
        self.revision = layout.revision
        boxes = tuple(from_wire(o) for o in layout.obstacles)
        if boxes == self.radio.obstacles:
            return False
        self.radio.set_obstacles(boxes)
        self.counters.add("world_updates")
        return True
