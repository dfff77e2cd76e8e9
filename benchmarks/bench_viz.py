"""Rerun sink throughput: frames per second that the sink decodes and logs, K = 1, 4, 16 robots.

Full frames: every tick carries a clock, per robot a truth, an uplink (360 laser rays, 1920
camera columns, ~9.4 kB), a command and one link state per AP, plus a twin instance and a
similarity event from the edge: 5 K + 3 frames a tick on S2's two APs. The frames are encoded up
front; the timed part is `scenarios.rerun.sink.Recorder.handle` (key parse, strict decode,
archetype logging into a recording streamed to an .rrd file, and the step reward of Eq. 6 that
every command after a robot's first carries), with the final flush included.

Baseline, measured in the same run on the same frames: key parse + strict decode alone (what any
subscriber pays). The ratio says how much the Rerun logging adds. The live run needs 10 ticks/s
(dt = 0.1 s) in real time and, for lockstep, keeps up with the project's target of 200 ticks/s at
K = 4 only if the sink is not the bottleneck (it is off the lockstep path: it never acks).

    nice .venv/bin/python benchmarks/bench_viz.py [--ticks N] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from machine import print_machine

from proto import keys
from proto.codec import decode_any, encode
from proto.messages import (
    Clock,
    Command,
    EdgeEvent,
    LinkBatch,
    LinkEntry,
    Obstacle,
    RobotTruth,
    StepReward,
    Uplink,
    float32_bin,
)
from proto.stamp import Stamper
from scenarios.rerun.blueprint import default_blueprint
from scenarios.rerun.logger import VizLogger
from scenarios.rerun.recording import new_recording
from scenarios.rerun.scene import SceneInfo
from scenarios.rerun.sink import Recorder
from twin.scenario import Scenario, load_scenario

RUN = "bench"


def step_reward(tick: int) -> StepReward:
    """A plausible step reward (the sink logs whatever the edge computed; only its shape matters)."""
    nav = dict(progress=8.4, arrival=0.0, obstacle=0.0, laser=-3.2, linear=-2.0, angular=0.0)
    return StepReward(tick=tick, **nav, omega=0.6, phi=0.0, network=0.6, total=sum(nav.values()) + 0.6)


def frames(k_robots: int, ticks: int, ap_ids: tuple[str, ...]) -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(7)
    rids = [f"r{i}" for i in range(k_robots)]
    st = {s: Stamper(RUN, s, boot=1) for s in ("clock", "edge", *rids, *ap_ids)}
    boxes = [Obstacle(id=f"o{i}", cx_m=-1.5 + i, cy_m=0.5, w_m=0.5, h_m=0.7) for i in range(3)]
    out: list[tuple[str, bytes]] = []
    for t in range(1, ticks + 1):
        out.append((keys.clock(RUN), encode(Clock(h=st["clock"].header(t), dt_s=0.1))))
        for i, rid in enumerate(rids):
            x, y, yaw = -2.0 + 0.02 * t, -1.2 + 0.15 * i % 2.4, 0.1 * t
            out.append(
                (
                    keys.truth(RUN, rid),
                    encode(
                        RobotTruth(
                            h=st[rid].header(t, "truth"),
                            robot_id=rid,
                            x_m=x,
                            y_m=y,
                            yaw_rad=yaw,
                            lv_mps=0.2,
                            av_radps=0.1,
                            collided=False,
                            reached=False,
                            ap_id=ap_ids[t % 2],
                        )  # fmt: skip
                    ),
                )
            )
            laser = np.where(rng.random(360) < 0.3, 3.5, rng.uniform(0.12, 3.5, 360))
            camera = rng.uniform(0.5, 100.0, 1920)
            out.append(
                (
                    keys.uplink(RUN, rid),
                    encode(
                        Uplink(
                            h=st[rid].header(t, "uplink"),
                            robot_id=rid,
                            odom_x_m=x,
                            odom_y_m=y,
                            odom_yaw_rad=yaw,
                            lv_mps=0.2,
                            av_radps=0.1,
                            imu_wz_radps=0.1,
                            imu_ax_mps2=0.0,
                            laser_n=360,
                            laser=float32_bin(laser),
                            camera_n=1920,
                            camera=float32_bin(camera),
                        )  # fmt: skip
                    ),
                )
            )
            out.append(
                (
                    keys.cmd(RUN, rid),
                    encode(
                        Command(
                            h=st["edge"].header(t, f"cmd/{rid}"),
                            robot_id=rid,
                            lv_mps=0.2,
                            av_radps=0.1,
                            ap_id=ap_ids[0],
                            for_tick=t + 1,
                            reward=step_reward(t) if t > 1 else None,
                        )  # fmt: skip
                    ),
                )
            )
        for a, aid in enumerate(ap_ids):  # one batch per AP and tick, as the APs publish
            entries = [
                LinkEntry(
                    robot_id=rid,
                    snr_db=float(rng.uniform(0, 30)),
                    associated=a == t % 2,
                    outage=False,
                    in_handover=False,
                    until_tick=t,
                )
                for rid in rids
            ]
            batch = LinkBatch(h=st[aid].header(t, "links"), ap_id=aid, links=entries)
            out.append((keys.links(RUN, aid), encode(batch)))
        ev = st["edge"]
        out.append(
            (
                keys.edge_event(RUN),
                encode(EdgeEvent(h=ev.header(t, "ev"), kind="twin_instance", obstacles=boxes)),
            )
        )
        out.append(
            (
                keys.edge_event(RUN),
                encode(EdgeEvent(h=ev.header(t, "ev"), kind="similarity", similarity=0.97)),
            )
        )
    return out


def time_decode(data: list[tuple[str, bytes]]) -> float:
    t0 = time.perf_counter()
    for key, payload in data:
        decode_any(payload, robot_id=keys.parse(key).robot_id)
    return time.perf_counter() - t0


def with_ids(sc: Scenario, k_robots: int) -> Scenario:
    """K robots r0..r{K-1} with r0's start and target (the frames place them; S2 holds fewer than 16
    free starts, and the sink does not care where the robots start)."""
    r0 = sc.robots[0]
    return replace(sc, robots=tuple(replace(r0, id=f"r{i}") for i in range(k_robots)))


def time_sink(data: list[tuple[str, bytes]], sc: Scenario, out: Path) -> tuple[float, int, int]:
    scene = SceneInfo.from_scenario(sc)
    rec = new_recording(f"bench-{out.stem}")
    rec.save(str(out), default_blueprint=default_blueprint(scene))
    logger = VizLogger(rec, scene)
    recorder = Recorder(logger, logging.getLogger("bench"))
    t0 = time.perf_counter()
    for key, payload in data:
        recorder.handle(key, payload)
    recorder.viz.finish()
    rec.flush()
    elapsed = time.perf_counter() - t0
    rec.disconnect()
    assert recorder.stats.malformed == 0, recorder.stats.errors[:3]
    return elapsed, out.stat().st_size, logger.counts.get("Command", 0)


def main(argv: list[str] | None = None) -> int:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ticks", type=int, default=0, help="ticks per K (default: ~5000 frames per K)")
    parser.add_argument("--repeat", type=int, default=2, help="runs per K; the fastest counts (default 2)")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args(argv)
    sc = load_scenario("s2")
    ap_ids = tuple(a.id for a in sc.aps)
    results = []
    print(f"{'K':>3} {'frames/tick':>11} {'ticks':>6} {'decode msg/s':>13} {'sink msg/s':>11} "
          f"{'sink ticks/s':>13} {'x slower':>9} {'x 10 Hz':>8} {'rrd kB/tick':>12}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for k in (1, 4, 16):
            per_tick = 5 * k + 3
            ticks = args.ticks or max(20, math.ceil(5000 / per_tick))
            data = frames(k, ticks, ap_ids)
            time_decode(data[: min(len(data), 200)])  # warm-up
            dec_s = min(time_decode(data) for _ in range(3))
            runs = [time_sink(data, with_ids(sc, k), Path(tmp) / f"k{k}_{r}.rrd") for r in range(args.repeat)]
            sink_s, size, commands = min(runs)
            assert commands == k * ticks, (commands, k, ticks)  # every command was logged
            row = {
                "robots": k,
                "frames_per_tick": per_tick,
                "ticks": ticks,
                "decode_msgs_per_s": len(data) / dec_s,
                "sink_msgs_per_s": len(data) / sink_s,
                "sink_ticks_per_s": ticks / sink_s,
                "sink_over_decode": sink_s / dec_s,
                "realtime_headroom_x": ticks / sink_s / 10.0,
                "rrd_kb_per_tick": size / 1024 / ticks,
            }
            results.append(row)
            print(
                f"{k:>3} {per_tick:>11} {ticks:>6} {row['decode_msgs_per_s']:>13,.0f} "
                f"{row['sink_msgs_per_s']:>11,.0f} {row['sink_ticks_per_s']:>13,.1f} "
                f"{row['sink_over_decode']:>9.1f} {row['realtime_headroom_x']:>8.1f} {row['rrd_kb_per_tick']:>12.1f}"
            )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
