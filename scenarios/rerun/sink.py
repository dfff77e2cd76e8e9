"""The Rerun sink's service: subscribe to every key of a run, strictly decode, log into one recording.

Processes do not log to Rerun themselves (docs/rerun.md): the sink records what crossed the
network, on the sim-tick timeline, so a robot on another host needs only Zenoh. `Recorder` (key +
payload -> decode -> `VizLogger`) is kept apart from the subscriptions (`Sink`) so that tests and
benchmarks can feed it frames directly; `main_config` owns the session, the viewer and the stream.

Malformed frames are counted, logged to stderr and into the recording's text log (`log/errors`),
never fatal. Every stream is a bounded `proto.runtime.Inbox` channel (the zenoh callback only
appends; the main loop drains it with try_recv): if the sink falls behind it loses the oldest
frames (and counts the gaps in seq) but it never back-pressures the run.
"""

from __future__ import annotations

import dataclasses
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from proto import keys, runtime
from proto.codec import ProtoError, decode_any
from proto.messages import Clock, WorldLayout
from proto.stamp import LayoutRevisions, clock_tick_window, tick_window
from scenarios.rerun.blueprint import default_blueprint
from scenarios.rerun.logger import VizLogger
from scenarios.rerun.recording import build_sinks, new_recording
from scenarios.rerun.scene import SceneInfo
from scenarios.rerun.viewer import display_missing, start_viewer, stop_process_group, wait_listening
from twin.scenario import Scenario, load_scenario, with_robot_count

SKIPPED_KINDS = ("alive", "ack", "world_op")  # liveliness and lockstep plumbing: nothing to draw
# Keys whose frames carry one seq stream that the sink sees in full. Not "world": the keeper's
# layout seq also counts the query replies it sends to others, so its gaps are not losses.
GAP_KINDS = ("clock", "truth", "uplink", "cmd", "links", "edge_event")
RING_SIZE = 1 << 14  # K = 16 robots, 2 APs: ~70 small frames a tick, so > 200 ticks of slack
UPLINK_RING_SIZE = 1 << 12  # ~9.4 kB each: at most ~40 MB queued
POLL_S = 0.02  # the main loop drains every stream this often (they do not wake it)
DRAIN_S = 2.0  # on stop; with the final flush the sink exits well inside the launcher's 5 s grace


@dataclass
class SinkConfig:
    scenario: str
    run: str
    zenoh: runtime.ZenohOptions
    robots: int | None = None
    record: Path | None = None
    viewer: bool = False
    headless: bool = False
    grpc_port: int = 0  # 0: a free port, chosen at start
    server_memory: str = "32MiB"  # the headless gRPC server's buffer for late viewers (Rerun's limit)
    recording_id: str | None = None
    heatmap: bool = True
    keep_viewer: bool = True  # --viewer: the window outlives a clean stop (killed on errors)

    def __post_init__(self) -> None:
        """Every field in its range, else ValueError naming the field (and its flag)."""
        keys.check_id("run id", self.run)
        if self.robots is not None and not 1 <= self.robots <= 256:
            raise ValueError(f"robots (--robots) {self.robots}: allowed 1..256")
        if not 0 <= self.grpc_port <= 65535:
            raise ValueError(f"grpc_port (--grpc-port) {self.grpc_port}: allowed 0 (a free one) .. 65535")
        if not re.fullmatch(r"[0-9]+(\.[0-9]+)?\s*(B|KiB|MiB|GiB|KB|MB|GB)", self.server_memory):
            raise ValueError(
                f"server_memory (--server-memory) {self.server_memory}: expected a size such as 128MiB"
            )
        if self.record is not None and Path(self.record).suffix != ".rrd":
            raise ValueError(f"record (--record) {self.record}: the file name must end in .rrd")
        if self.viewer and self.headless:
            raise ValueError("viewer and headless: choose one of --viewer, --headless")
        if not (self.record or self.viewer or self.headless):
            raise ValueError(
                "record, viewer, headless: give at least one of --record OUT.rrd, --viewer, --headless"
            )


@dataclass
class SinkStats:
    frames: dict[str, int] = field(default_factory=dict)
    malformed: int = 0
    missed: int = 0  # seq gaps per key: frames the sink lost (ring overrun) or the network lost
    errors: list[str] = field(default_factory=list)


def scene_and_heatmap(cfg: SinkConfig, log) -> tuple[Scenario, SceneInfo, tuple | None]:
    sc = load_scenario(cfg.scenario)
    if cfg.robots is not None:
        sc = with_robot_count(sc, cfg.robots)
    scene = SceneInfo.from_scenario(sc)
    heat = None
    if cfg.heatmap:
        try:
            from twin.replay import RadioTwin

            radio = RadioTwin(sc)
            heat = (radio.xs_m, radio.ys_m, radio.mean_map_db)
        except Exception as exc:  # noqa: BLE001 - a missing campaign must not stop the recording
            log.warning("no SNR heat map for %s: %s", sc.name, exc)
    return sc, scene, heat


class Recorder:
    """Key + payload -> strict decode -> VizLogger; malformed frames counted and logged, never raised.

    Kept apart from the subscriptions so that benchmarks and tests can feed it frames directly."""

    def __init__(self, logger: VizLogger, log):
        self.viz = logger
        self.log = log
        self.stats = SinkStats()
        self._last_seq: dict[str, tuple[int, int]] = {}
        self.rejects = runtime.Rejects()  # by (key kind, reason), reported at exit
        self.layouts = LayoutRevisions()  # the recorded layout follows the keeper's rule too
        self.clock_tick: int | None = None  # the newest clock tick recorded (the tick window's centre)

    def handle_layout_answer(self, key: str, payload: bytes) -> None:
        """The keeper's answer to a layout query: applied whatever its revision."""
        self.handle(key, payload, answered=True)

    def handle(self, key: str, payload: bytes, answered: bool = False) -> None:
        try:
            parsed = keys.parse(key)
        except keys.KeyExprError as exc:
            self._malformed(key, str(exc))
            return
        if parsed.kind in SKIPPED_KINDS:
            return
        try:
            msg = decode_any(payload, robot_id=parsed.robot_id, ap_id=parsed.ap_id)
        except ProtoError as exc:
            self._malformed(key, str(exc))
            return
        except Exception as exc:  # noqa: BLE001 - a frame must never kill the sink
            self._malformed(key, f"{type(exc).__name__}: {exc}")
            return
        if isinstance(msg, WorldLayout) and (reason := self.layouts.accept(msg, answered=answered)):
            self.rejects.add(parsed.kind, reason)
            return
        if isinstance(msg, Clock) and not msg.stop:
            reason = clock_tick_window(msg.h.tick, self.clock_tick)
            if reason is None:
                self.clock_tick = max(self.clock_tick or 0, msg.h.tick)
        else:  # a tick far from the clock's would stretch the recording's timeline
            reason = None if isinstance(msg, WorldLayout) else tick_window(msg.h.tick, self.clock_tick)
        if reason is not None:
            self.rejects.add(parsed.kind, reason)
            return
        self.stats.frames[parsed.kind] = self.stats.frames.get(parsed.kind, 0) + 1
        if parsed.kind in GAP_KINDS:
            self._check_gap(key, msg.h.boot, msg.h.seq)
        try:
            self.viz.log(msg)
        except Exception as exc:  # noqa: BLE001 - a logging failure is reported, not fatal
            self._malformed(key, f"could not log {type(msg).__name__}: {type(exc).__name__}: {exc}")

    def _check_gap(self, key: str, boot: int, seq: int) -> None:
        last = self._last_seq.get(key)
        if last is not None and last[0] == boot and seq > last[1] + 1:
            self.stats.missed += seq - last[1] - 1
        if last is None or last[0] != boot or seq > last[1]:
            self._last_seq[key] = (boot, seq)

    def _malformed(self, key: str, reason: str) -> None:
        self.stats.malformed += 1
        self.rejects.add(runtime.kind_of(key), "malformed")
        text = f"malformed frame on {key}: {reason}"
        if self.stats.malformed <= 20 or self.stats.malformed % 1000 == 0:
            self.log.warning("%s (%d so far)", text, self.stats.malformed)
        if len(self.stats.errors) < 100:
            self.stats.errors.append(text)
        self.viz.log_error(text)


class Sink:
    """The subscriptions of one run; `poll()` drains everything waiting into the recorder."""

    def __init__(self, session: zenoh.Session, run: str, recorder: Recorder):
        self.session = session
        self.run = run
        self.recorder = recorder
        prefix = keys.run_prefix(run)
        # Uplinks (~9 kB each) get their own ring so that a burst of sensor frames can never push
        # a world layout or an edge event out of the other ones.
        # Every stream is quiet (no wake-up per sample, ~1,000 a tick at K = 16): the loop drains
        # them every POLL_S, in batches.
        self.inbox = inbox = runtime.Inbox()
        self.subs = [
            inbox.subscribe(session, keys.all_uplink(run), UPLINK_RING_SIZE, wake=False),
            inbox.subscribe(session, keys.all_truth(run), RING_SIZE, wake=False),
            inbox.subscribe(session, f"{prefix}/robot/*/cmd", RING_SIZE, wake=False),
            # link batches, and single link states from tools that still publish them
            inbox.subscribe(session, f"{prefix}/ap/**", RING_SIZE, wake=False),
            inbox.subscribe(session, f"{prefix}/edge/**", RING_SIZE, wake=False),
            inbox.subscribe(session, keys.clock(run), 1024, wake=False),
            inbox.subscribe(session, keys.world(run), 1024, wake=False),
        ]

    def fetch_layout(self, timeout_s: float = 1.0) -> None:
        """Late joiner: ask the world keeper for the current layout (it may not exist yet)."""
        try:
            for reply in self.session.get(keys.world(self.run), timeout=timeout_s):
                if reply.ok is not None:
                    self.recorder.handle_layout_answer(str(reply.ok.key_expr), reply.ok.payload.to_bytes())
        except Exception as exc:  # noqa: BLE001 - no world keeper is not an error for the sink
            self.recorder.log.info("no layout from a world keeper yet: %s", exc)

    def poll(self) -> int:
        n = 0
        if self.recorder.layouts.needs_query:  # a layout gap: the keeper's current one (rare)
            self.recorder.layouts.needs_query = False
            self.fetch_layout()
        for sub in self.subs:
            for sample in runtime.drain(sub, limit=4096):
                self.recorder.handle(str(sample.key_expr), sample.payload.to_bytes())
                n += 1
        return n

    def wait(self, timeout_s: float) -> None:
        self.inbox.wait(timeout_s)

    def close(self) -> None:
        if dropped := self.inbox.dropped():
            self.recorder.log.warning("inbox overflow, oldest dropped: %s", dropped)
        self.inbox.close()


def main_config(cfg: SinkConfig, stop: threading.Event, log) -> int:
    if not (cfg.record or cfg.viewer or cfg.headless):
        raise ValueError("the sink needs somewhere to send the recording: --record, --viewer or --headless")
    if cfg.viewer and (why := display_missing()):
        raise ValueError(why)
    if cfg.grpc_port == 0 and (cfg.headless or cfg.viewer):
        # a free port of this host: two runs at once must not fight over 9876
        cfg = dataclasses.replace(cfg, grpc_port=runtime.free_tcp_port())
    sc, scene, heat = scene_and_heatmap(cfg, log)
    rec = new_recording(cfg.run, cfg.recording_id)
    viewer = start_viewer(cfg.grpc_port) if cfg.viewer else None
    try:
        if viewer is not None:
            wait_listening(viewer, cfg.grpc_port)
        rec.set_sinks(
            *build_sinks(
                cfg.record,
                headless=cfg.headless,
                viewer=cfg.viewer,
                grpc_port=cfg.grpc_port,
                server_memory=cfg.server_memory,
            ),
            default_blueprint=default_blueprint(scene),
        )
        logger = VizLogger(rec, scene)
        logger.log_scene(heat, sc.rf.outage_db)
        with runtime.open_session(cfg.zenoh) as session:
            recorder = Recorder(logger, log)
            sink = Sink(session, cfg.run, recorder)
            token = runtime.declare_alive(session, cfg.run, "sink", "rerun")
            try:
                sink.fetch_layout()
                where = f"; viewers: rerun --connect rerun+http://127.0.0.1:{cfg.grpc_port}/proxy"
                print("sink ready" + (where if cfg.headless else ""), flush=True)
                last_flush = time.monotonic()
                while not stop.is_set():
                    if sink.poll() == 0:
                        logger.flush_due()  # idle: draw what is buffered without waiting for more
                        # the streams are quiet: drain every POLL_S (bounds a stop's and the
                        # buffered rows' lateness; the logger's FLUSH_WALL_S is 0.1 s)
                        sink.wait(POLL_S)
                    if time.monotonic() - last_flush > 2.0:
                        logger.flush_buffers()
                        rec.flush(timeout_sec=1.0)  # an .rrd on disk is at most ~2 s behind
                        last_flush = time.monotonic()
                    if viewer is not None and viewer.poll() is not None:
                        log.warning("viewer exited (%s); recording goes on", viewer.returncode)
                        viewer = None
                # Drain what is still queued (a lockstep run can outpace the sink), for at most
                # DRAIN_S: a stop must stay prompt.
                t_stop = time.monotonic()
                drain_until = t_stop + DRAIN_S
                while sink.poll() and time.monotonic() < drain_until:
                    pass
                logger.finish()
                log.info("stopping: drained in %.2f s; closing the zenoh session", time.monotonic() - t_stop)
            finally:
                token.undeclare()
                sink.close()
        t_flush = time.monotonic()
        rec.flush(timeout_sec=2.0)
        log.info("recording flushed in %.2f s", time.monotonic() - t_flush)
        st = recorder.stats
        print(
            f"sink stopped: frames {dict(sorted(st.frames.items()))}, malformed {st.malformed}, "
            f"missed {st.missed}, logged {dict(sorted(logger.counts.items()))}",
            flush=True,
        )
        print(recorder.rejects.report_line("sink"), flush=True)
        if viewer is not None and viewer.poll() is None and cfg.keep_viewer:
            # The run is over but its user is probably still looking: leave the window open (it
            # has its own session, so the launcher's stop does not reach it; init reaps it).
            print(f"viewer left open (pid {viewer.pid}): close its window to end it", flush=True)
            viewer = None
        return 0
    finally:
        rec.disconnect()
        if viewer is not None:
            stop_process_group(viewer)
