"""Every message on the wire, as typed records (msgspec Structs) with bounds.

Each Struct encodes to a msgpack *map* with field names (plain `msgpack.unpackb` reads it), tagged
by a `msg` field that names the message type. Every message starts with a `Header`. Sensor arrays
travel as little-endian float32 `bin` fields next to their declared length (`laser_n`,
`camera_n`); `proto.codec.decode` checks that the length matches and that every value is finite.

Bounds are generous but finite: they exist so that a malformed or hostile frame is rejected with a
clear error instead of reaching the physics or the policy. Non-finite floats fail every bound.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
import numpy as np

# 3: a link travels only as a `LinkBatch` entry (no single `LinkState`), and the edge's choice of AP
# only in `Command.ap_id` (no `Association`). A process of an older build is rejected by name
# ("unknown schema version 2") instead of waiting on keys nobody publishes.
SCHEMA_VERSION = 3

MAX_LASER_RAYS = 4096
MAX_CAMERA_COLUMNS = 8192
MAX_OBSTACLES = 10_000
MAX_TEXT = 4096
MAX_ROBOTS = 4096  # entries of one LinkBatch (one per robot of the run)

# Scalar types with bounds. Ids are safe in key expressions: no '/', '*', '$', '?', '#'.
Id = Annotated[str, msgspec.Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
OptId = Annotated[str, msgspec.Meta(max_length=64, pattern=r"^[A-Za-z0-9_.-]*$")]
Text = Annotated[str, msgspec.Meta(max_length=MAX_TEXT)]
Count = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
Coord = Annotated[float, msgspec.Meta(ge=-1e4, le=1e4)]  # metres; no floor is larger than 10 km
Size = Annotated[float, msgspec.Meta(gt=0.0, le=1e4)]  # metres
Angle = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]  # radians; unwrapped odometry may exceed pi
Speed = Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)]  # m/s or rad/s
Accel = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]
Db = Annotated[float, msgspec.Meta(ge=-200.0, le=200.0)]
Real = Annotated[float, msgspec.Meta(ge=-1e12, le=1e12)]
Seconds = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
# one step's reward or one of its terms: progress is 420 x the distance moved, and odometry may jump
RewardValue = Annotated[float, msgspec.Meta(ge=-1e8, le=1e8)]
LaserBin = Annotated[bytes, msgspec.Meta(max_length=4 * MAX_LASER_RAYS)]
CameraBin = Annotated[bytes, msgspec.Meta(max_length=4 * MAX_CAMERA_COLUMNS)]


class Header(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    v: Count  # schema version; decode rejects versions it does not know
    run: Id  # run namespace, also the second element of every key expression
    sender: Id  # e.g. "r0", "ap1", "edge", "clock", "world", "cli"
    boot: Count  # sender's boot epoch (ns since the Unix epoch at start): a restart is not a replay
    tick: Count  # sim tick the message belongs to (sim time is authoritative)
    seq: Count  # per-sender, per-stream sequence number, strictly increasing within one boot


class _Msg(msgspec.Struct, forbid_unknown_fields=True, frozen=True, tag_field="msg"):
    h: Header


AckMode = Literal["all", "edge"]


class Clock(_Msg, tag="clock"):
    """The lockstep clock: every process steps to `h.tick`. `stop` ends the run.

    `acks` says who acks the tick (docs/architecture.md, "The lockstep tick"): "all" (every robot,
    AP and the edge) or "edge" (lockstep with an edge: the edge's ack implies the robots' and the
    APs', since it waits for their uplinks and link states; robots and APs then publish none).
    """

    dt_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)]
    stop: bool = False
    acks: AckMode = "all"


class RobotTruth(_Msg, tag="truth"):
    """True pose after the tick's physics step: a physics channel for the APs, never a network frame."""

    robot_id: Id
    x_m: Coord
    y_m: Coord
    yaw_rad: Angle
    lv_mps: Speed
    av_radps: Speed
    collided: bool
    reached: bool
    cmd_seq: Count = 0  # seq of the command applied in this tick (0: none yet)
    stopped_by_watchdog: bool = False
    # The AP the robot's radio is associated with during this tick, the one source of truth of the
    # association: the `ap_id` of the last command it applied, or the AP it roamed to (at start:
    # the strongest AP at its start pose). APs read it from here and echo it as
    # `LinkEntry.associated`, so a command lost in an outage also loses its AP switch, as on a
    # real radio.
    ap_id: OptId = ""


class TruthBatch(_Msg, tag="truths"):
    """Every robot's `RobotTruth` of tick `h.tick`, relayed in one message by the lockstep
    clock: robots, APs and the world keeper started with `--truth-relay` read this one message
    instead of K truths each (K x (K - 1 + M + 1) deliveries a tick become K + M + 1). Each truth
    keeps its robot's own header, so receivers check (boot, seq) per robot as before. A truth
    that reaches the clock after its tick's batch went out is relayed in a batch of its own."""

    truths: Annotated[list[RobotTruth], msgspec.Meta(max_length=MAX_ROBOTS)]


class Uplink(_Msg, tag="uplink"):
    """The robot's sensor frame: odometry estimate, IMU, laser and depth-camera row."""

    robot_id: Id
    odom_x_m: Coord
    odom_y_m: Coord
    odom_yaw_rad: Angle
    lv_mps: Speed
    av_radps: Speed
    imu_wz_radps: Speed
    imu_ax_mps2: Accel
    laser_n: Annotated[int, msgspec.Meta(ge=0, le=MAX_LASER_RAYS)]
    laser: LaserBin  # little-endian float32, ray k at yaw + k * 360/laser_n degrees, CCW
    camera_n: Annotated[int, msgspec.Meta(ge=0, le=MAX_CAMERA_COLUMNS)]
    camera: CameraBin  # little-endian float32 z-depth per column, left to right
    cmd_seq: Count = 0  # seq of the newest command the robot has applied

    def laser_m(self) -> np.ndarray:
        return np.frombuffer(self.laser, dtype="<f4").astype(np.float64)

    def camera_m(self) -> np.ndarray:
        return np.frombuffer(self.camera, dtype="<f4").astype(np.float64)


class StepReward(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """The step reward f (Eq. 6) of one robot's step that ended at `tick`, term by term, as the edge
    computed it from the frames it received (`edge.reward_report`): the robot's odometry pose, its
    laser and velocities, and the APs' link states. The edge never sees the truth, so this is the
    reward of the edge's view, the one the recording plots. `codec.decode` checks that `total` is
    the sum of the six navigation terms and `network`."""

    tick: Count  # the uplink's tick (a frame held in a handover is served later: <= the command's)
    progress: RewardValue  # Table 3: (d' - d) x 420
    arrival: RewardValue
    obstacle: RewardValue
    laser: RewardValue
    linear: RewardValue
    angular: RewardValue
    omega: RewardValue  # Omega, Eq. 9 (normalised SNR of the associated AP)
    phi: RewardValue  # Phi, Eq. 10 (0 unless the AP changed)
    network: RewardValue  # omega_w (Omega + Phi), Eq. 6
    total: RewardValue  # f, Eq. 6


class Command(_Msg, tag="cmd"):
    """Downlink: the edge's joint action for one robot (Sec. 4.3.2)."""

    robot_id: Id
    lv_mps: Speed
    av_radps: Speed
    ap_id: Id  # the AP the edge chose: a request the robot's radio applies (`RobotTruth.ap_id`)
    for_tick: Count  # the tick this command is meant to be applied in
    stop: bool = False  # safety stop (Sec. 4.2): lv 0, the turn in av_radps kept; or edge shutdown
    reward: StepReward | None = None  # the step that the served frame ended (None: not scored)


class LinkEntry(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """One robot's link on the batch's AP for the batch's tick (Eq. 12 outage, handover delay).

    The one form of a link fact: the AP builds it (`ap_emulator.core`), the edge's gate keeps and
    reads it (`edge.gate`), the launcher's summary and the Rerun sink read it as it came. The AP
    and the tick are the batch's (`LinkBatch.ap_id`, `LinkBatch.h.tick`)."""

    robot_id: Id
    snr_db: Db
    associated: bool  # the robot's radio is on this AP (the AP's echo of `RobotTruth.ap_id`)
    outage: bool  # associated and snr_db < lambda
    in_handover: bool  # associated and still inside the handover delay
    until_tick: Count  # first tick at which the link is usable again (== tick when usable now)


class LinkBatch(_Msg, tag="links"):
    """One AP's links of tick `h.tick`, one entry per robot, in one message.

    An AP publishes one batch per tick once it has every live robot's truth of the tick (or at its
    ack timeout, with the robots it has; a truth that comes later goes out in a batch of its own).
    One message instead of K: each put and each delivery cost ~0.1 ms of CPU, whatever its size.
    The header's seq rises batch after batch, so a receiver's per-robot freshness check on it sees
    one strictly rising seq per AP.
    """

    ap_id: Id
    links: Annotated[list[LinkEntry], msgspec.Meta(max_length=MAX_ROBOTS)]

    def entry(self, robot_id: str) -> LinkEntry | None:
        """This batch's entry for `robot_id`, or None."""
        return next((e for e in self.links if e.robot_id == robot_id), None)


class Obstacle(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    id: Id
    cx_m: Coord
    cy_m: Coord
    w_m: Size
    h_m: Size
    height_m: Size = 0.88
    confidence: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 1.0
    last_seen_tick: Count = 0


class WorldLayout(_Msg, tag="world"):
    """The true layout with its revision (world keeper), or a twin instance inside an EdgeEvent."""

    revision: Count
    obstacles: Annotated[list[Obstacle], msgspec.Meta(max_length=MAX_OBSTACLES)]
    cause: Text = ""  # the op that produced this revision


WorldOpKind = Literal["list", "add", "move", "remove"]


class WorldOp(_Msg, tag="world_op"):
    """An obstacle request from the CLI; the world keeper answers with WorldOpReply."""

    op: WorldOpKind
    obstacle_id: OptId = ""
    cx_m: Coord | None = None
    cy_m: Coord | None = None
    w_m: Size | None = None
    h_m: Size | None = None


class WorldOpReply(_Msg, tag="world_op_reply"):
    ok: bool
    revision: Count
    error: Text = ""
    obstacles: Annotated[list[Obstacle], msgspec.Meta(max_length=MAX_OBSTACLES)] = []


EdgeEventKind = Literal[
    "twin_instance",
    "similarity",
    "trigger",
    "retrain_start",
    "retrain_end",
    "swap",
    "safety_stop",
    "stall",
    "frame_dropped",
    "frame_delayed",
    "error",
    "info",
]


class EdgeEvent(_Msg, tag="edge_event"):
    kind: EdgeEventKind
    robot_id: OptId = ""
    text: Text = ""
    similarity: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] | None = None
    values: Annotated[dict[Id, Real], msgspec.Meta(max_length=64)] = {}
    obstacles: Annotated[list[Obstacle], msgspec.Meta(max_length=MAX_OBSTACLES)] = []


class Ack(_Msg, tag="ack"):
    """Lockstep: a process reports that it has finished its part of tick `h.tick`.

    Robots ack after publishing truth and uplink, APs after publishing link states, the edge after
    publishing (or deliberately withholding) every command for the tick. The clock advances once
    every expected ack has arrived, or after a timeout that counts the tick as lost for the laggard.
    Under `Clock(acks="edge")` only the edge acks (see `Clock`).
    """

    role: Literal["robot", "ap", "edge"]  # the parties the clock waits for (the world keeper never acks)
    ident: Id
    # The edge's ack only: the robots whose uplink and the APs whose link states of the tick it
    # did not have when it closed the tick (its timeout). Under `Clock(acks="edge")` the clock
    # counts the tick as lost for each of them, as it would have for their missing acks.
    without_robots: Annotated[list[Id], msgspec.Meta(max_length=MAX_ROBOTS)] = []
    without_aps: Annotated[list[Id], msgspec.Meta(max_length=MAX_ROBOTS)] = []


MESSAGE_TYPES: tuple[type[_Msg], ...] = (
    Clock,
    RobotTruth,
    TruthBatch,
    Uplink,
    Command,
    LinkBatch,
    WorldLayout,
    WorldOp,
    WorldOpReply,
    EdgeEvent,
    Ack,
)

Message = (
    Clock
    | RobotTruth
    | TruthBatch
    | Uplink
    | Command
    | LinkBatch
    | WorldLayout
    | WorldOp
    | WorldOpReply
    | EdgeEvent
    | Ack
)


def float32_bin(values: np.ndarray | list[float]) -> bytes:
    """Pack an array as little-endian float32 bytes for a `bin` field."""
    return np.ascontiguousarray(values, dtype="<f4").tobytes()
