"""The edge's events and counters: every `EdgeEvent`, `Ack` and error the edge publishes is built
here, and every count it reports at exit is kept here.

Two `collections.Counter`s, kept apart so that a reader of the summary can tell trouble from
bookkeeping:

- `errors`: input the edge could not use or a fault it hit (an unknown robot, a bad laser, a
  dead robot or AP, a frame Module 1 rejected, an event that would not encode, a failed
  retraining...). Each `error()` call publishes an `error` event and counts its cause.
- `counts`: what happened, good or bad but expected: triggers, safety stops, swaps, held ticks,
  ticks skipped because the edge fell behind, uplinks in flight from a robot that died.

Pure: no session, no clock.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any

import numpy as np

from edge.gate import FrameEvent
from proto import keys
from proto.messages import Ack, EdgeEvent, Obstacle
from proto.stamp import Stamper

log = logging.getLogger("darwin.edge")


class EdgeEvents:
    """Builds the edge's messages (events, errors, acks) and keeps its counters."""

    def __init__(self, run: str, stamper: Stamper) -> None:
        self.run = run
        self.stamper = stamper
        self.errors: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()

    def event(
        self, tick: int, kind: str, robot_id: str = "", text: str = "", **kw: Any
    ) -> tuple[str, EdgeEvent]:
        values = {k: float(v) for k, v in kw.pop("values", {}).items()}
        msg = EdgeEvent(
            h=self.stamper.header(tick, "event"),
            kind=kind,
            robot_id=robot_id,
            text=text[:4096],
            values=values,
            **kw,
        )
        return keys.edge_event(self.run), msg

    def error(self, tick: int, text: str, robot_id: str = "", cause: str = "error") -> tuple[str, EdgeEvent]:
        """An `error` event, its cause counted in `errors` and logged."""
        self.errors[cause] += 1
        log.warning("%s", text)
        return self.event(tick, "error", robot_id, text)

    def ack(self, tick: int, without_robots=(), without_aps=()) -> tuple[str, Ack]:
        msg = Ack(
            h=self.stamper.header(tick, "ack"),
            role="edge",
            ident="edge",
            without_robots=list(without_robots),
            without_aps=list(without_aps),
        )
        return keys.ack(self.run, "edge", "edge"), msg

    def frame_event(self, ev: FrameEvent) -> tuple[str, EdgeEvent]:
        """A gate decision as `frame_dropped` / `frame_delayed` (downlink reasons prefixed)."""
        kind = "frame_dropped" if ev.kind == "dropped" else "frame_delayed"
        text = ev.reason if ev.direction == "uplink" else f"downlink:{ev.reason}"
        values: dict[str, float] = {"tick": ev.tick}
        if ev.until_tick is not None:
            values["until_tick"] = ev.until_tick
        return self.event(max(ev.tick, 0), kind, ev.robot_id, text, values=values)


def obstacles(boxes) -> list[Obstacle]:
    """Tracks or boxes as wire obstacles: plain floats inside the codec's bounds (msgspec does
    not validate on construction, and numpy scalars do not encode)."""
    out = []
    for b in boxes:
        out.append(
            Obstacle(
                id=str(b.id),
                cx_m=float(np.clip(b.cx_m, -1e4, 1e4)),
                cy_m=float(np.clip(b.cy_m, -1e4, 1e4)),
                w_m=float(np.clip(b.w_m, 0.01, 1e4)),
                h_m=float(np.clip(b.h_m, 0.01, 1e4)),
                confidence=float(np.clip(getattr(b, "confidence", 1.0), 0.0, 1.0)),
                last_seen_tick=max(int(getattr(b, "last_seen_tick", 0)), 0),
            )
        )
    return out
