"""A run's recording: its stream (one per run, the recording id derived from the run id), the
sim-tick time cursor, where it goes (file, gRPC server, viewer) and reading an .rrd back."""

from __future__ import annotations

import uuid
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rerun as rr

from scenarios.rerun.paths import APP_ID, SIM_TIME, TICK


def new_recording(run: str, recording_id: str | None = None) -> rr.RecordingStream:
    """One recording per run: the application id is fixed, the recording id derives from the run id
    so that every tool that names the run (sink, launcher, a later viewer) finds the same one."""
    rid = recording_id or str(uuid.uuid5(uuid.NAMESPACE_URL, f"darwin-edge/{run}"))
    return rr.RecordingStream(APP_ID, recording_id=rid)


def set_tick(rec: rr.RecordingStream, tick: int, dt_s: float) -> None:
    """Both timelines from the sim tick; set_time is per thread, so call it where you log."""
    rec.set_time(TICK, sequence=int(tick))
    rec.set_time(SIM_TIME, duration=float(tick) * dt_s)


def build_sinks(
    record: Path | None, *, headless: bool = False, viewer: bool = False, grpc_port: int = 0,
    server_memory: str = "32MiB",
) -> list:  # fmt: skip
    """Where the recording goes: an .rrd file, a gRPC server on 127.0.0.1 (never 0.0.0.0: the
    network is closed and a server on all interfaces would be reachable from outside), and/or the viewer the sink started on 127.0.0.1:`grpc_port`."""
    sinks: list = []
    if record is not None:
        record.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(record)))
    if headless:
        sinks.append(
            rr.GrpcServerSink(bind_ip="127.0.0.1", port=grpc_port, server_memory_limit=server_memory)
        )
    if viewer:
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{grpc_port}/proxy"))
    return sinks


@dataclass
class RrdRows:
    """Every row logged on one entity: tick (None when static) and component values by column."""

    ticks: list[int | None] = field(default_factory=list)
    values: dict[str, list] = field(default_factory=lambda: defaultdict(list))

    def at(self, tick: int, column: str) -> Any:
        """The value of `column` logged at `tick` (the last one if several); KeyError if none."""
        col = self.values.get(column, [])
        hits = [k for k, t in enumerate(self.ticks) if t == tick and k < len(col) and col[k] is not None]
        if not hits:
            raise KeyError(f"nothing in {column} at tick {tick}; ticks {self.ticks}")
        return self.values[column][hits[-1]]

    def series(self, column: str = "Scalars:scalars") -> dict[int, float]:
        return {
            t: v[0]
            for t, v in zip(self.ticks, self.values.get(column, [None] * len(self.ticks)), strict=True)
            if t is not None and v is not None
        }


def read_rrd(path: str | Path) -> dict[str, RrdRows]:
    """Every entity of the first recording in an .rrd, by path without the leading "/" (for tests
    and quick analysis; rerun.dataframe is gone in 0.41, so this reads chunks with RrdReader)."""
    from rerun.chunk import RrdReader

    out: dict[str, RrdRows] = defaultdict(RrdRows)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n not in ("rerun.controls.RowId", "log_time", "sim_time")]
        cols = {n: batch.column(n).to_pylist() for n in names}
        rows = out[chunk.entity_path.lstrip("/")]
        ticks = cols.pop("tick", [None] * batch.num_rows)
        start = len(rows.ticks)
        rows.ticks.extend(ticks)
        for n, v in cols.items():
            col = rows.values[n]
            col.extend([None] * (start - len(col)))
            col.extend(v)
        for col in rows.values.values():
            col.extend([None] * (len(rows.ticks) - len(col)))
    return dict(out)
