"""The lockstep tick book: which robots the open tick waits for, who is ready, who is served, and
what the tick's ack says is missing (docs/edge.md, "One tick", step 1).

After `Clock(t)` the edge serves each robot as soon as its uplink of `t` and every live AP's link
state for (robot, `t`) are in (`ready`), and closes `t` when every waited-for robot is served or
has them in (`complete`), on a timeout, or when a newer tick comes. A robot whose liveliness
token vanished is not waited for; nor is one that missed `MISSED_DEADLINES_BEFORE_ABSENT`
deadlines in a row without a token (one robot that stopped publishing cannot halve the tick
rate), until it sends again. The ack of `t` names the live robots whose uplink and the live APs
whose link batch of `t` had not come when it closed: under `Clock(acks="edge")` the clock counts
`t` as lost for them (scenarios/clock.py).

Pure: it reads the gate (`has_uplink`, `has_links`) and the robots' liveness, no clock.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from edge.gate import Gate
from edge.records import RobotRecord

MISSED_DEADLINES_BEFORE_ABSENT = 2


class TickBook:
    """The open tick's bookkeeping (one tick open at a time; a new tick resets it)."""

    def __init__(self, robots: dict[str, RobotRecord], gate: Gate, ap_ids: Sequence[str]) -> None:
        self.robots = robots
        self.gate = gate
        self.ap_ids = tuple(ap_ids)
        self.open_tick = -1
        self.last_tick = -1  # the newest tick closed
        self.first_tick: int | None = None  # the first tick served (the trigger's warm-up counts from it)
        self.served: set[str] = set()
        self.commanded: list[str] = []  # robots a command was sent to in the open tick
        self._uplinks_in: set[str] = set()  # robots whose uplink of the open tick was in when served
        self._aps_heard: dict[int, set[str]] = {}  # tick -> APs whose link batch of it arrived

    # -- what arrived ----------------------------------------------------------------------------
    def heard_link(self, tick: int, ap_id: str) -> None:
        self._aps_heard.setdefault(tick, set()).add(ap_id)

    def _in(self, rid: str, tick: int, live_aps: Sequence[str]) -> bool:
        return self.gate.has_uplink(rid, tick) and self.gate.has_links(rid, tick, live_aps)

    # -- who the tick waits for --------------------------------------------------------------------
    def waited_robots(self) -> list[str]:
        return [
            rid for rid, r in self.robots.items() if not r.dead and r.missed < MISSED_DEADLINES_BEFORE_ABSENT
        ]

    def served_for(self, tick: int) -> set[str]:
        return self.served if self.open_tick == tick else set()

    def unserved(self, tick: int) -> list[str]:
        """Live robots not served yet for `tick`."""
        served = self.served_for(tick)
        return [rid for rid, r in self.robots.items() if not r.dead and rid not in served]

    def ready(self, tick: int, live_aps: Sequence[str]) -> list[str]:
        """Unserved robots whose uplink of `tick` and every live AP's link state have arrived."""
        return [rid for rid in self.unserved(tick) if self._in(rid, tick, live_aps)]

    def complete(self, tick: int, live_aps: Sequence[str]) -> bool:
        """Every waited-for robot is served for `tick` or has its uplink and link states in."""
        served = self.served_for(tick)
        return all(rid in served or self._in(rid, tick, live_aps) for rid in self.waited_robots())

    def missing(self, tick: int, live_aps: Sequence[str]) -> list[str]:
        """What the open tick still waits for, as `uplink <rid>` / `link <ap>-><rid>` (for the log)."""
        out = []
        served = self.served_for(tick)
        for rid in self.waited_robots():
            if rid in served:
                continue
            if not self.gate.has_uplink(rid, tick):
                out.append(f"uplink {rid}")
            for ap in live_aps:
                if not self.gate.has_links(rid, tick, [ap]):
                    out.append(f"link {ap}->{rid}")
        return out

    def awaits_links(self, tick: int, live_aps: Sequence[str]) -> bool:
        """Some unserved robot has its uplink of `tick` in but not every live AP's link state."""
        return any(
            self.gate.has_uplink(rid, tick) and not self.gate.has_links(rid, tick, live_aps)
            for rid in self.unserved(tick)
        )

    # -- serving and closing -------------------------------------------------------------------------
    def take(self, tick: int, robot_ids: Iterable[str]) -> list[str]:
        """Mark these robots served for `tick` (opening it if it is new) and return those not
        served before: each robot is served at most once per tick."""
        if self.open_tick != tick:
            self.open_tick, self.served, self.commanded = tick, set(), []
            self._uplinks_in = set()
            if self.first_tick is None:
                self.first_tick = tick
        todo = [
            rid
            for rid in robot_ids
            if rid in self.robots and rid not in self.served and not self.robots[rid].dead
        ]
        self.served.update(todo)
        self._uplinks_in.update(rid for rid in todo if self.gate.has_uplink(rid, tick))
        return todo

    def count_missed(self, tick: int) -> None:
        """The tick timed out: every waited-for robot without its uplink missed a deadline."""
        served = self.served_for(tick)
        for rid in self.waited_robots():
            if rid not in served and not self.gate.has_uplink(rid, tick):
                self.robots[rid].missed += 1

    def close(self, tick: int, live_aps: Sequence[str] | None = None) -> tuple[list[str], list[str]]:
        """Close `tick`: the live robots whose uplink, and the live APs (default: all) whose link
        batch, of `tick` had not come (the ack's `without_robots`, `without_aps`)."""
        self.last_tick = tick
        without_robots = [rid for rid, r in self.robots.items() if not r.dead and rid not in self._uplinks_in]
        heard = self._aps_heard.get(tick, set())
        without_aps = [a for a in (self.ap_ids if live_aps is None else live_aps) if a not in heard]
        for old in [t for t in self._aps_heard if t <= tick]:
            del self._aps_heard[old]
        return without_robots, without_aps
