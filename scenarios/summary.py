"""The run summary, built only from the messages a launcher sees on the wire (pure, no I/O).

Fed with `RobotTruth` (reached, collisions, steps, association), `LinkBatch` (outage, Eq. 12),
`EdgeEvent` (frames dropped and delayed by the gate, triggers, retrains, swaps, safety stops) and
`WorldLayout` (the true layout's revision history, for time to adapt), plus what the launcher and
the clock know (dead processes, lost ticks). `to_dict()` is the `--summary` JSON; `table()` is
the short terminal table.

Definitions:
- steps: ticks until the robot first reported `reached` (tick + 1), else ticks it reported truth;
  the paper's "number of steps" to the target (Tables 5, 6).
- collisions: rising edges of `collided` (a robot pressed against a wall for 30 ticks is one).
- outage ratio: ticks whose associated link entry says outage (SNR < lambda, Eq. 12) over ticks
  with an associated link entry (Tables 5, 6 "outage ratio").
- share per AP: fraction of truth ticks associated with each AP (Table 5 "time on each AP").
- handovers: changes of the radio's AP between consecutive truth ticks.
- roams: those of the handovers the radio made by itself (client-side roaming, twin.link.RoamRule):
  the AP changed while the applied command (`cmd_seq`) did not, so no command carried the switch.
- time to adapt, per change of the true layout after the start: tick of the change (world keeper
  revision), of detection (first `trigger` at or after it) and of the swap (first `swap` at or
  after the detection).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from proto.messages import EdgeEvent, LinkBatch, Message, RobotTruth, WorldLayout


@dataclass
class RobotSummary:
    robot_id: str
    reached: bool = False
    reached_tick: int | None = None
    collisions: int = 0
    truth_ticks: int = 0
    last_tick: int = -1
    final_xy_m: tuple[float, float] | None = None
    ap_ticks: dict[str, int] = field(default_factory=dict)
    handovers: int = 0
    roams: int = 0
    link_ticks: int = 0
    outage_ticks: int = 0
    outage_tick_list: list[int] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)  # reason -> frames
    delayed: int = 0
    lost: bool = False
    lost_reason: str = ""
    lost_ticks: list[int] = field(default_factory=list)  # ticks the clock closed without its ack
    _collided: bool = False
    _ap: str = ""
    _cmd_seq: int = 0
    _link_seen: set[int] = field(default_factory=set)

    @property
    def steps(self) -> int:
        return self.reached_tick + 1 if self.reached_tick is not None else self.truth_ticks

    @property
    def outage_ratio(self) -> float:
        return self.outage_ticks / self.link_ticks if self.link_ticks else 0.0

    def to_dict(self) -> dict[str, Any]:
        total = sum(self.ap_ticks.values())
        return {
            "reached": self.reached,
            "reached_tick": self.reached_tick,
            "collisions": self.collisions,
            "steps": self.steps,
            "outage_ratio": round(self.outage_ratio, 6),
            "outage_ticks": self.outage_ticks,
            "share_per_ap": {a: round(n / total, 6) for a, n in sorted(self.ap_ticks.items())}
            if total
            else {},
            "handovers": self.handovers,
            "roams": self.roams,
            "frames_dropped": sum(self.dropped.values()),
            "frames_dropped_by_reason": dict(sorted(self.dropped.items())),
            "frames_delayed": self.delayed,
            "lost": self.lost,
            "lost_reason": self.lost_reason,
            "lost_ticks": len(self.lost_ticks),
            "final_xy_m": list(self.final_xy_m) if self.final_xy_m else None,
        }


@dataclass
class Adaptation:
    revision: int
    cause: str
    change_tick: int
    detect_tick: int | None = None
    swap_tick: int | None = None

    def to_dict(self, dt_s: float) -> dict[str, Any]:
        def after(t: int | None) -> float | None:
            return None if t is None else round((t - self.change_tick) * dt_s, 6)

        return {
            "revision": self.revision,
            "cause": self.cause,
            "change_tick": self.change_tick,
            "detect_tick": self.detect_tick,
            "swap_tick": self.swap_tick,
            "detect_after_s": after(self.detect_tick),
            "swap_after_s": after(self.swap_tick),
        }


class RunSummary:
    """Accumulates one run. Feed it every message with `feed`; robots unknown at start are added."""

    def __init__(self, run: str, scenario: str, robot_ids: list[str], dt_s: float) -> None:
        self.run, self.scenario, self.dt_s = run, scenario, dt_s
        self.robots: dict[str, RobotSummary] = {r: RobotSummary(r) for r in robot_ids}
        self.edge_counts: dict[str, int] = {}
        self.trigger_ticks: list[int] = []
        self.swap_ticks: list[int] = []
        # swaps whose guard kept the serving weights (edge.retrain: a no-op swap, new_won = 0)
        self.swaps_kept = 0
        self.errors: list[str] = []
        self.revisions: dict[int, tuple[int, str]] = {}  # revision -> (tick, cause)
        self.deaths: list[dict[str, Any]] = []
        self.clock: dict[str, Any] = {}
        self.lost_ticks: dict[str, int] = {}
        self.malformed: dict[str, int] = {}  # frames the launcher could not decode, per stream
        # every process's refused input: process name -> {"kind/reason": n} (proto.runtime.Rejects)
        self.rejects: dict[str, dict[str, int]] = {}

    def _robot(self, rid: str) -> RobotSummary:
        if rid not in self.robots:
            self.robots[rid] = RobotSummary(rid)
        return self.robots[rid]

    def feed(self, msg: Message) -> None:
        if isinstance(msg, RobotTruth):
            self.on_truth(msg)
        elif isinstance(msg, LinkBatch):
            self.on_links(msg)
        elif isinstance(msg, EdgeEvent):
            self.on_event(msg)
        elif isinstance(msg, WorldLayout):
            self.on_layout(msg)

    def on_truth(self, t: RobotTruth) -> None:
        r = self._robot(t.robot_id)
        if t.h.tick <= r.last_tick:
            return  # duplicate or replay: a tick counts once
        r.last_tick = t.h.tick
        r.truth_ticks += 1
        r.final_xy_m = (t.x_m, t.y_m)
        if t.collided and not r._collided:
            r.collisions += 1
        r._collided = t.collided
        if t.reached and not r.reached:
            r.reached, r.reached_tick = True, t.h.tick
        if t.ap_id:
            r.ap_ticks[t.ap_id] = r.ap_ticks.get(t.ap_id, 0) + 1
            if r._ap and t.ap_id != r._ap:
                r.handovers += 1
                r.roams += t.cmd_seq == r._cmd_seq  # no new command applied: the radio roamed
            r._ap = t.ap_id
        r._cmd_seq = t.cmd_seq

    def on_links(self, batch: LinkBatch) -> None:
        tick = batch.h.tick
        for e in batch.links:
            if not e.associated:
                continue
            r = self._robot(e.robot_id)
            if tick in r._link_seen:
                continue
            r._link_seen.add(tick)
            r.link_ticks += 1
            if e.outage:
                r.outage_ticks += 1
                r.outage_tick_list.append(tick)

    def on_event(self, e: EdgeEvent) -> None:
        self.edge_counts[e.kind] = self.edge_counts.get(e.kind, 0) + 1
        n = int(e.values.get("count", 1)) if e.values else 1
        if e.kind == "frame_dropped" and e.robot_id:
            r = self._robot(e.robot_id)
            reason = e.text or "unspecified"
            r.dropped[reason] = r.dropped.get(reason, 0) + n
        elif e.kind == "frame_delayed" and e.robot_id:
            self._robot(e.robot_id).delayed += n
        elif e.kind == "trigger":
            self.trigger_ticks.append(e.h.tick)
        elif e.kind == "swap":
            self.swap_ticks.append(e.h.tick)
            self.swaps_kept += int(bool(e.values) and e.values.get("new_won", 1.0) < 1.0)
        elif e.kind == "error":
            self.errors.append(f"tick {e.h.tick}: {e.text}"[:300])

    def on_layout(self, w: WorldLayout) -> None:
        # The keeper stamps each revision with the tick it took effect; the first sighting counts.
        self.revisions.setdefault(w.revision, (w.h.tick, w.cause))

    def mark_lost(self, rid: str, reason: str) -> None:
        r = self._robot(rid)
        r.lost, r.lost_reason = True, reason

    def record_death(self, role: str, ident: str, returncode: int | None, tick: int | None) -> None:
        self.deaths.append({"role": role, "id": ident, "exit_code": returncode, "tick": tick})

    def record_clock(self, ticks: int, reason: str, wall_s: float, lost: dict[str, list[int]]) -> None:
        self.clock = {
            "ticks": ticks,
            "stop_reason": reason,
            "wall_s": round(wall_s, 3),
            "ticks_per_s": round(ticks / wall_s, 2) if wall_s > 0 else None,
        }
        self.lost_ticks = {party: len(t) for party, t in lost.items()}
        for party, t in lost.items():
            role, _, ident = party.partition(" ")
            if role == "robot":
                self._robot(ident).lost_ticks = list(t)

    def record_rejects(self, who: str, counts: dict[str, int]) -> None:
        """One process's reject counts (its `darwin-rejects` exit line, or the launcher's own)."""
        self.rejects[who] = dict(sorted(counts.items()))

    def rejects_by_kind(self) -> dict[str, int]:
        """Every process's rejects summed by "kind/reason"."""
        total: dict[str, int] = {}
        for counts in self.rejects.values():
            for k, n in counts.items():
                total[k] = total.get(k, 0) + n
        return dict(sorted(total.items()))

    def adaptations(self) -> list[Adaptation]:
        if not self.revisions:
            return []
        first = min(self.revisions)
        out = []
        for rev in sorted(self.revisions):
            tick, cause = self.revisions[rev]
            if rev == first:
                continue
            a = Adaptation(rev, cause, tick)
            a.detect_tick = next((t for t in sorted(self.trigger_ticks) if t >= tick), None)
            if a.detect_tick is not None:
                a.swap_tick = next((t for t in sorted(self.swap_ticks) if t >= a.detect_tick), None)
            out.append(a)
        return out

    def to_dict(self) -> dict[str, Any]:
        c = self.edge_counts
        return {
            "run": self.run,
            "scenario": self.scenario,
            "dt_s": self.dt_s,
            "clock": self.clock,
            "robots": {rid: r.to_dict() for rid, r in sorted(self.robots.items())},
            "edge": {
                "triggers": c.get("trigger", 0),
                "retrains": c.get("retrain_end", 0),
                "retrain_starts": c.get("retrain_start", 0),
                "swaps": c.get("swap", 0),
                "swaps_kept_serving": self.swaps_kept,
                "safety_stops": c.get("safety_stop", 0),
                "stalls": c.get("stall", 0),
                "errors": self.errors[:50],
                "events": dict(sorted(c.items())),
                "time_to_adapt": [a.to_dict(self.dt_s) for a in self.adaptations()],
            },
            "world_revisions": [
                {"revision": rev, "tick": t, "cause": cause}
                for rev, (t, cause) in sorted(self.revisions.items())
            ],
            "deaths": self.deaths,
            "lost_ticks": self.lost_ticks,
            "malformed_frames": dict(sorted(self.malformed.items())),
            "rejects": {who: c for who, c in sorted(self.rejects.items())},
            "rejects_total": self.rejects_by_kind(),
        }

    def write_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        tmp.replace(path)  # atomic: a reader never sees half a summary
        return path

    def table(self) -> str:
        d = self.to_dict()
        lines = [
            f"run {self.run} ({self.scenario}): {d['clock'].get('ticks', '?')} ticks in "
            f"{d['clock'].get('wall_s', '?')} s ({d['clock'].get('ticks_per_s', '?')}/s), "
            f"{d['clock'].get('stop_reason', '')}",
            f"  {'robot':<8}{'reached':>8}{'steps':>7}{'coll':>6}{'outage':>8}{'HOs':>5}{'roams':>6}"
            f"{'dropped':>9}{'delayed':>9}  share per AP",
        ]
        for rid, r in d["robots"].items():
            share = " ".join(f"{a}:{s:.0%}" for a, s in r["share_per_ap"].items())
            status = "LOST" if r["lost"] else ("yes" if r["reached"] else "no")
            lines.append(
                f"  {rid:<8}{status:>8}{r['steps']:>7}{r['collisions']:>6}{r['outage_ratio']:>8.1%}"
                f"{r['handovers']:>5}{r['roams']:>6}{r['frames_dropped']:>9}{r['frames_delayed']:>9}  {share}"
            )
        for rid, r in self.robots.items():
            if r.link_ticks and r.outage_ticks == r.link_ticks:
                ap = next(iter(r.ap_ticks), "?")
                lines.append(
                    f"  note: {rid} was in outage on every tick (on {ap}): no command, nor an AP switch, "
                    "could reach it (Sec. 4.3.5: it keeps its last command, here none)"
                )
        e = d["edge"]
        lines.append(
            f"  edge: {e['triggers']} trigger(s), {e['retrains']} retrain(s), {e['swaps']} swap(s) "
            f"({e['swaps'] - e['swaps_kept_serving']} new policy, {e['swaps_kept_serving']} serving kept), "
            f"{e['safety_stops']} safety stop(s)" + (f", {e['stalls']} stall(s)" if e.get("stalls") else "")
        )
        for a in e["time_to_adapt"]:
            detect = "-" if a["detect_tick"] is None else f"tick {a['detect_tick']}"
            swap = "-" if a["swap_tick"] is None else f"tick {a['swap_tick']}"
            lines.append(
                f"  layout rev {a['revision']} ({a['cause']}) at tick {a['change_tick']}: "
                f"detected {detect}, swapped {swap}"
            )
        for death in self.deaths:
            lines.append(
                f"  died: {death['role']} {death['id']} exit code {death['exit_code']} at tick {death['tick']}"
            )
        if self.malformed:
            lines.append(
                "  malformed frames dropped: "
                + ", ".join(f"{k} {n}" for k, n in sorted(self.malformed.items()))
            )
        for who, counts in sorted(self.rejects.items()):
            if counts:
                lines.append(f"  rejects {who}: " + ", ".join(f"{k} {n}" for k, n in counts.items()))
        lost = {p: n for p, n in self.lost_ticks.items() if n}
        if lost:
            lines.append("  lost ticks: " + ", ".join(f"{p} {n}" for p, n in lost.items()))
        return "\n".join(lines)
