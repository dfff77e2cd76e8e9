"""Headers out, freshness in: the sender side stamps (boot, seq); the receiver side drops replays.

A restarted sender gets a new boot epoch, so its seq restarting from 1 is not mistaken for a replay;
an old boot epoch after a newer one has been seen is stale, so a burst a restarted sender left
queued is not applied after its newer frames.

Header sanity (docs/architecture.md, "Header rules"): no single frame may lock out a real sender,
whatever the values in its header. So a value that would raise the bar for every later frame is
bounded first:
- `Freshness`: a boot epoch more than `BOOT_FUTURE_SLACK_NS` ahead of the receiver's wall clock is
  refused (`future_boot`) and changes nothing; a real sender's next boot (a restart) is always
  above its last one and never in the future, so it is accepted again.
- `tick_window`: a tick more than `TICK_WINDOW` ticks away from the clock's current tick is refused.
- `LayoutRevisions`: a layout is applied only from the world keeper and only as the next revision;
  anything else is refused, and a gap makes the receiver ask the keeper for its current layout.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from proto.messages import SCHEMA_VERSION, Header, WorldLayout

# A boot epoch may lie at most this far in the receiver's future: the senders' clocks may differ
# by NTP's error (milliseconds) across hosts; 10 s is generous for that and bounds what a forged
# boot within the slack can do: lock its sender's stream out for at most 10 s.
BOOT_FUTURE_SLACK_NS = 10 * 1_000_000_000
# A frame's tick may lie at most this many ticks from the receiver's current clock tick (10 s of
# sim time at dt 0.1 s). A robot steps a larger jump of the clock as this many ticks anyway
# (robot_agent.core.MAX_CATCH_UP_TICKS); nothing legitimate is further away.
TICK_WINDOW = 100
# Within one boot a stream's seq may jump at most this far past the last one accepted (a receiver
# would have to miss a million frames of one stream in a row to see a larger gap): a forged seq
# 2^63 - 1 with the sender's real boot is refused instead of locking the sender out for good.
SEQ_WINDOW = 1 << 20
KEEPER = "world"  # the world keeper's sender id (scenarios/world_keeper.py)


@dataclass
class Stamper:
    """Makes headers for one sender. One seq counter per stream (e.g. per key expression)."""

    run: str
    sender: str
    boot: int  # pass time.time_ns() at process start; injected so tests stay deterministic
    _seq: dict[str, int] = field(default_factory=dict)

    def header(self, tick: int, stream: str = "") -> Header:
        seq = self._seq.get(stream, 0) + 1
        self._seq[stream] = seq
        return Header(v=SCHEMA_VERSION, run=self.run, sender=self.sender, boot=self.boot, tick=tick, seq=seq)


@dataclass
class Freshness:
    """Accepts a header only if it is newer than everything seen from that sender on that stream.

    Order is (boot, seq): a higher boot epoch wins (the sender restarted), then a higher seq.
    Returns a reason string for rejects so callers can count drops per reason.
    """

    run: str
    _last: dict[tuple[str, str], tuple[int, int]] = field(default_factory=dict)
    now_ns: Callable[[], int] = time.time_ns  # the receiver's wall clock (tests inject one)

    def check(self, h: Header, stream: str = "") -> str | None:
        if h.run != self.run:
            return "foreign_run"
        if h.boot > self.now_ns() + BOOT_FUTURE_SLACK_NS:
            return "future_boot"  # refused before it can raise the bar for the real sender
        key = (h.sender, stream)
        last = self._last.get(key)
        if last is not None and (h.boot, h.seq) <= last:
            return "stale_seq" if h.boot == last[0] else "stale_boot"
        if last is not None and h.boot == last[0] and h.seq > last[1] + SEQ_WINDOW:
            return "seq_window"
        self._last[key] = (h.boot, h.seq)
        return None


def tick_window(tick: int, current: int | None, window: int = TICK_WINDOW) -> str | None:
    """ "tick_window" if `tick` lies more than `window` ticks from the current clock tick (None or
    negative: no tick known yet, anything goes), else None."""
    if current is None or current < 0 or abs(tick - current) <= window:
        return None
    return "tick_window"


def clock_tick_window(tick: int, current: int | None, window: int = TICK_WINDOW) -> str | None:
    """A Clock's tick may not jump more than `window` ticks ahead of the last one taken (a tick
    behind is the receiver's stale rule)."""
    if current is None or current < 0 or tick <= current + window:
        return None
    return "tick_window"


@dataclass
class LayoutRevisions:
    """Which `WorldLayout`s a receiver applies (the rule every layout reader shares).

    - only the world keeper's (`h.sender == KEEPER`; on the wire only its user may put layouts);
    - a published layout only as the next revision of the keeper's boot it follows
      (`revision == current + 1`): an equal or lower one is `stale_revision`, any other
      `revision_gap`;
    - after a gap, or a refused layout of another boot (a restarted keeper starts again at
      revision 1), `needs_query` is set: the receiver asks the keeper for its current layout, and
      the keeper's answer (`answered=True`) is applied whatever its revision. So a forged
      revision 2^63 - 1 is refused and costs one query, and a later real edit still applies;
    - the first layout seen is applied whatever its revision (a late joiner); the current one
      again (a push seen after the query answer that carried it) is accepted: applying it is a
      no-op.
    """

    revision: int | None = None
    boot: int | None = None
    needs_query: bool = False

    def accept(self, layout: WorldLayout, answered: bool = False) -> str | None:
        h = layout.h
        if h.sender != KEEPER:
            return "not_keeper"
        if not answered and self.revision is not None:
            if h.boot == self.boot and layout.revision == self.revision:
                return None  # the same layout again (a push and a query answer): idempotent
            if h.boot != self.boot or layout.revision > self.revision + 1:
                self.needs_query = True
            if layout.revision <= self.revision:
                return "stale_revision"
            if layout.revision != self.revision + 1 or h.boot != self.boot:
                return "revision_gap"
        self.revision, self.boot = layout.revision, h.boot
        if answered:
            self.needs_query = False
        return None
