"""The reward the edge reports with each command: f (Eq. 6) of the step its served frame ended.

Pure. The edge scores each robot's step from what it received, with `edge.reward.reward_terms`
(the function the training environment uses), and publishes the terms in `Command.reward` so the
recording plots them without computing a reward of its own (docs/rerun.md, "Reward"):

- progress: the distance to the target from the uplink's odometry pose, against the previous
  frame the edge scored (the edge never sees the true pose; after frames lost in an outage the
  progress spans the gap, so a trial's progress still sums to its start distance minus its end one)
- arrival: that odometry distance below the scenario's arrival radius
- obstacle and laser: the uplink's 360 rays (minimum, and the 16 pooled sectors of the state)
- linear and angular: the velocities the robot reports in the uplink (what it executed)
- Omega (Eq. 9): the SNR of the AP the link states name as associated for the frame's tick;
  Phi (Eq. 10): when that AP differs from the one of the previous scored frame

The first frame of a robot has no previous distance: it is remembered, not scored.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from edge.reward import reward_terms
from edge.state import LASER_RAYS, pool_laser, target_error
from proto.messages import StepReward, Uplink
from twin.scenario import Point2D, Scenario
from twin.sensors import LASER_MAX_M


@dataclass(frozen=True)
class ScoredFrame:
    """What the next step's reward needs of the last frame scored for a robot."""

    tick: int
    dist_m: float
    ap_id: str


def step_reward(
    prev: ScoredFrame | None,
    up: Uplink,
    laser_m: np.ndarray,
    *,
    ap_id: str | None,
    snr_db: Mapping[str, float],
    target: Point2D,
    scenario: Scenario,
) -> tuple[StepReward | None, ScoredFrame | None]:
    """The wire record of the step that `up` ended (None for a robot's first frame, or a frame no
    newer than the last scored one) and what to remember for the next: (report, memo).

    `laser_m` is the uplink's laser as float64 (the edge decodes it once for the state), `ap_id`
    the associated AP of the frame's tick and `snr_db` every AP's SNR (gate.GateResult). A frame
    with another ray count than the state's, or no known association, is not scored and leaves
    the memo as it was."""
    tick = up.h.tick
    if laser_m.shape != (LASER_RAYS,) or not ap_id or (prev is not None and tick <= prev.tick):
        return None, prev
    dist_m, _ = target_error(up.odom_x_m, up.odom_y_m, up.odom_yaw_rad, target.x_m, target.y_m)
    memo = ScoredFrame(tick, dist_m, ap_id)
    if prev is None:
        return None, memo
    snr = [float(v) for v in snr_db.values()]
    t = reward_terms(
        prev_dist_m=prev.dist_m,
        dist_m=dist_m,
        arrived=dist_m < scenario.robot_model.target_radius_m,
        min_laser_m=float(laser_m.min()),
        laser_unit=pool_laser(laser_m) / LASER_MAX_M,
        lv_mps=up.lv_mps,
        av_radps=up.av_radps,
        assoc_snr_db=float(snr_db.get(ap_id, 0.0)),  # no report from it: no usable signal
        max_snr_db=max(snr, default=0.0),
        handover=ap_id != prev.ap_id,
        omega=scenario.reward.omega,
        kappa=scenario.reward.kappa,
    )
    report = StepReward(
        tick=tick,
        progress=t.progress,
        arrival=t.arrival,
        obstacle=t.obstacle,
        laser=t.laser,
        linear=t.linear,
        angular=t.angular,
        omega=t.omega,
        phi=t.phi,
        network=t.network,
        total=t.total,
    )
    return report, memo
