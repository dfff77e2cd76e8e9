"""One valid example of every message type, on its key: for the exchange demo, tests and benchmarks."""

from __future__ import annotations

import numpy as np

from proto import keys
from proto.messages import (
    Ack,
    Clock,
    Command,
    EdgeEvent,
    LinkBatch,
    LinkEntry,
    Obstacle,
    RobotTruth,
    TruthBatch,
    Uplink,
    WorldLayout,
    WorldOp,
    WorldOpReply,
    _Msg,
    float32_bin,
)
from proto.stamp import Stamper


def sample_uplink(stamper: Stamper, tick: int, robot_id: str = "r0", columns: int = 1920) -> Uplink:
    laser = np.linspace(0.12, 3.5, 360)
    camera = np.linspace(0.5, 5.0, columns)
    return Uplink(
        h=stamper.header(tick, "uplink"),
        robot_id=robot_id,
        odom_x_m=0.1,
        odom_y_m=-0.2,
        odom_yaw_rad=0.3,
        lv_mps=0.2,
        av_radps=-0.5,
        imu_wz_radps=-0.5,
        imu_ax_mps2=0.01,
        laser_n=360,
        laser=float32_bin(laser),
        camera_n=columns,
        camera=float32_bin(camera),
        cmd_seq=tick,
    )


def sample_messages(run: str, tick: int = 1) -> list[tuple[str, _Msg]]:
    """(key, message) for every message type, stamped by plausible senders."""
    st = {s: Stamper(run, s, boot=1) for s in ("clock", "r0", "ap1", "edge", "world", "cli")}
    boxes = [Obstacle(id="A", cx_m=-1.5, cy_m=1.0, w_m=0.56, h_m=0.77)]
    truth = RobotTruth(
        h=st["r0"].header(tick, "truth"),
        robot_id="r0",
        x_m=0.1,
        y_m=-0.2,
        yaw_rad=0.3,
        lv_mps=0.2,
        av_radps=-0.5,
        collided=False,
        reached=False,
        ap_id="ap1",
    )
    return [
        (keys.clock(run), Clock(h=st["clock"].header(tick), dt_s=0.1)),
        (keys.truth(run, "r0"), truth),
        (keys.uplink(run, "r0"), sample_uplink(st["r0"], tick)),
        (
            keys.cmd(run, "r0"),
            Command(
                h=st["edge"].header(tick, "cmd/r0"),
                robot_id="r0",
                lv_mps=0.2,
                av_radps=0.1,
                ap_id="ap1",
                for_tick=tick + 1,
            ),
        ),
        (
            keys.world(run),
            WorldLayout(h=st["world"].header(tick), revision=3, obstacles=boxes, cause="add A"),
        ),
        (keys.world_op(run), WorldOp(h=st["cli"].header(0), op="move", obstacle_id="A", cx_m=-1.2, cy_m=1.0)),
        (
            keys.world_op(run),
            WorldOpReply(h=st["world"].header(tick, "reply"), ok=True, revision=4, obstacles=boxes),
        ),
        (
            keys.edge_event(run),
            EdgeEvent(
                h=st["edge"].header(tick, "event"),
                kind="trigger",
                similarity=0.82,
                values={"moved": 1.0},
                obstacles=boxes,
            ),
        ),
        (keys.ack(run, "robot", "r0"), Ack(h=st["r0"].header(tick, "ack"), role="robot", ident="r0")),
        (
            keys.links(run, "ap1"),
            LinkBatch(
                h=st["ap1"].header(tick, "links"),
                ap_id="ap1",
                links=[
                    LinkEntry(
                        robot_id=rid,
                        snr_db=12.5,
                        associated=True,
                        outage=False,
                        in_handover=False,
                        until_tick=tick,
                    )
                    for rid in ("r0", "r1")
                ],
            ),
        ),
        (keys.truths(run), TruthBatch(h=st["clock"].header(tick, "truths"), truths=[truth])),
    ]
