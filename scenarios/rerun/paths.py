"""Entity paths and timeline names of the recording: one place, so that the logger, the blueprint
and the tests agree (paths mirror the world: an entity path names the robot, AP or shelf it draws).

Timelines: `tick` (sequence, the message header's sim tick) and `sim_time` (duration, tick * dt_s).
Sim time is authoritative; the wall clock never orders the recording.
"""

from __future__ import annotations

APP_ID = "darwin-edge"
TICK = "tick"
SIM_TIME = "sim_time"


def map_path() -> str:
    return "world/map"


def obstacle_path(source: str, obstacle_id: str) -> str:
    if source not in ("truth", "twin"):
        raise ValueError(f"obstacle source {source!r}: use 'truth' or 'twin'")
    return f"world/obstacles/{source}/{obstacle_id}"


# pose: the truth's body (Points2D) + heading (Arrows2D); odom: the pose the robot reports (uplink);
# corrected: the edge's localized pose (twin event values `<rid>.x_m`, `.y_m`, `.yaw_rad`)
ROBOT_PARTS = ("pose", "laser", "camera", "path", "target", "odom", "corrected")


def robot_path(robot_id: str, part: str) -> str:
    if part not in ROBOT_PARTS:
        raise ValueError(f"robot part {part!r}: use one of {ROBOT_PARTS}")
    return f"world/robots/{robot_id}/{part}"


def ap_path(ap_id: str) -> str:
    return f"world/aps/{ap_id}"


def heatmap_path(ap_id: str) -> str:
    return f"world/aps/{ap_id}/snr_map"


# cmd: [lv_mps, av_radps] as two series; dropped / delayed: the edge gate's running counts.
LINK_PARTS = ("assoc", "outage", "handover", "cmd", "dropped", "delayed")


def link_path(robot_id: str, part: str, ap_id: str | None = None) -> str:
    """links/<rid>/snr/<aid> (SNR per AP), or links/<rid>/{assoc,outage,handover}."""
    if part == "snr":
        if not ap_id:
            raise ValueError("links/<rid>/snr needs an AP id")
        return f"links/{robot_id}/snr/{ap_id}"
    if part not in LINK_PARTS:
        raise ValueError(f"link part {part!r}: use snr or one of {LINK_PARTS}")
    return f"links/{robot_id}/{part}"


# pose_error / odom_error: per robot, the distance (m) of the edge's corrected pose / the robot's
# odometry pose from the truth of the same tick (the sink has the truth; the edge never does)
# reward: the step reward f (Eq. 6) the edge publishes in `Command.reward`; reward_terms: its terms
EDGE_SERIES = ("similarity", "trigger", "reward", "reward_terms", "steps", "pose_error", "odom_error")
# the series of edge/reward_terms/<rid>, fields of proto.messages.StepReward (Table 3, Eq. 6-10)
REWARD_TERMS = ("progress", "arrival", "obstacle", "laser", "linear", "angular", "network")


def edge_path(name: str, robot_id: str | None = None) -> str:
    if name not in EDGE_SERIES:
        raise ValueError(f"edge series {name!r}: use one of {EDGE_SERIES}")
    return f"edge/{name}/{robot_id}" if robot_id else f"edge/{name}"


# Fleet statistics, the quantities of the paper's Tables 5 and 6, as running values.
STATS = ("collisions", "avg_steps", "avg_reward", "outage_ratio", "handovers_per_trial", "trials")


def stats_path(name: str, ap_id: str | None = None) -> str:
    if name == "share":
        if not ap_id:
            raise ValueError("stats/share needs an AP id")
        return f"stats/share/{ap_id}"
    if name not in STATS:
        raise ValueError(f"stats series {name!r}: use share or one of {STATS}")
    return f"stats/{name}"


LOG_EVENTS = "log/events"
LOG_ERRORS = "log/errors"
LOG_WORLD = "log/world"
