"""Rows buffered per entity and sent in columns (`rr.send_columns`): one SDK call per entity per
batch instead of one per message (each call costs ~60-300 µs on the shared test machine).

A batch goes out after FLUSH_TICKS ticks (1 s of sim time) or FLUSH_WALL_S of wall time,
whichever comes first: a lockstep run batches 10 ticks, a live run at 10 Hz is drawn within ~0.1 s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import rerun as rr

from scenarios.rerun.paths import SIM_TIME, TICK

FLUSH_TICKS = 10
FLUSH_WALL_S = 0.1


@dataclass
class _Rows:
    """Buffered rows of one Points2D (+ Arrows2D) entity: per tick, its points and one colour."""

    ticks: list[int] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    colors: list[int] = field(default_factory=list)
    vectors: list[np.ndarray] = field(default_factory=list)


class ColumnBuffer:
    """Time-series points (Scalars) and point rows (Points2D, with Arrows2D headings) of many
    entities, on both timelines of the sim tick, until `flush`."""

    def __init__(self, dt_s: float):
        self.dt_s = dt_s
        self._series: dict[str, tuple[list[int], list]] = {}
        self._rows: dict[str, _Rows] = {}
        self._first_tick: int | None = None
        self._first_wall = 0.0

    def _added(self, tick: int) -> None:
        if self._first_tick is None:
            self._first_tick = tick
            self._first_wall = time.monotonic()

    def scalar(self, path: str, tick: int, value: float | list[float]) -> None:
        """One point of a series (a list: one value per named series of the entity)."""
        ticks, values = self._series.setdefault(path, ([], []))
        ticks.append(tick)
        values.append(value)
        self._added(tick)

    def row(
        self,
        path: str,
        tick: int,
        positions: np.ndarray,
        color: np.ndarray,
        vectors: np.ndarray | None = None,
    ) -> None:
        """One tick's points (and heading arrows) of an entity; an empty `positions` clears what
        the entity showed. `color` is a packed 0xRRGGBBAA array (scene.packed)."""
        rows = self._rows.get(path)
        if rows is None:
            rows = self._rows[path] = _Rows()
        rows.ticks.append(tick)
        rows.positions.append(positions)
        rows.colors.append(int(color[0]))
        if vectors is not None:
            rows.vectors.append(vectors)
        self._added(tick)

    def due(self, tick: int | None = None) -> bool:
        """Something is buffered and its batch is full at `tick`, or its wall-clock deadline passed."""
        if self._first_tick is None:
            return False
        if tick is not None and tick - self._first_tick >= FLUSH_TICKS:
            return True
        return time.monotonic() - self._first_wall >= FLUSH_WALL_S

    def flush(self, rec: rr.RecordingStream) -> None:
        """Send every buffered row as columns and empty the buffer."""
        dt_s = self.dt_s
        for path, (ticks, values) in self._series.items():
            t = np.asarray(ticks, dtype=np.int64)
            v = np.asarray(values, dtype=np.float64)
            if v.ndim == 1:
                cols = rr.Scalars.columns(scalars=v)
            else:
                cols = rr.Scalars.columns(scalars=v.ravel()).partition([v.shape[1]] * v.shape[0])
            index = [rr.TimeColumn(TICK, sequence=t), rr.TimeColumn(SIM_TIME, duration=t * dt_s)]
            rec.send_columns(path, indexes=index, columns=cols)
        for path, rows in self._rows.items():
            t = np.asarray(rows.ticks, dtype=np.int64)
            lengths = [len(p) for p in rows.positions]
            pos = np.concatenate(rows.positions) if sum(lengths) else np.zeros((0, 2))
            colors = np.asarray(rows.colors, dtype=np.uint32)
            cols = [
                *rr.Points2D.columns(positions=pos).partition(lengths),
                *rr.Points2D.columns(colors=colors),
            ]
            if rows.vectors:
                arrows = rr.Arrows2D.columns(origins=pos, vectors=np.concatenate(rows.vectors))
                cols += [*arrows.partition(lengths), *rr.Arrows2D.columns(colors=colors)]
            index = [rr.TimeColumn(TICK, sequence=t), rr.TimeColumn(SIM_TIME, duration=t * dt_s)]
            rec.send_columns(path, indexes=index, columns=cols)
        self._series.clear()
        self._rows.clear()
        self._first_tick = None
