"""Module 3 serving: from a robot's passing frame to its command (docs/edge.md, "One tick", 3-4).

For every frame the gate passes: the state (`edge.state.build_state` from the uplink's *odometry*
pose and the float32 sensor arrays as received, the per-AP SNR from the link states of the tick,
the previous command sent), one actor pass (one (1, N) pass per robot by default, bit-identical
to single-robot inference; one batched pass with `batch_inference`), then
`edge.policy.command_from_action`, the decision path the training env shares: decode, AP
strategy, 25 cm safety stop. Where the downlink is usable it builds `Command(for_tick=t+1)`,
which carries the chosen AP (`Command.ap_id`, the edge's only record of its choice on the wire).
Without a policy (`--policy none`) a deterministic go-to-target controller (`goto_target`) drives
instead.

Pure: no session; the policy's weights are swapped in between ticks by retrain control.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from edge.events import EdgeEvents
from edge.gate import GateResult
from edge.policy import Policy, command_from_action, encode_action
from edge.records import EdgeConfigError, EdgeSettings, Published, RobotRecord, StageTimes
from edge.reward_report import step_reward
from edge.safety import Command as DriveCommand
from edge.state import CAMERA_BINS, LASER_RAYS, build_state, state_size, target_error
from edge.strategies import ap_distances_m
from proto import keys
from proto.messages import Command, StepReward
from proto.stamp import Stamper
from twin.scenario import Point2D, Pose2D
from twin.sensors import CAMERA_MAX_M

Passing = list[tuple[GateResult, np.ndarray, np.ndarray]]  # (gate result, laser_m, camera_m)
# a safety stop of robot r at tick t with the proposed (lv, av): the events it raises
OnSafetyStop = Callable[[int, RobotRecord, float, float], Published]


def goto_target(
    x_m: float, y_m: float, yaw_rad: float, target: Point2D, lv_max_mps: float, av_max_radps: float
) -> tuple[float, float]:
    """`--policy none`: a deterministic go-to-target controller (no learning, no obstacle logic).

    Turn toward the target with av = 1.5 x heading error (clipped to av_max); drive at
    lv_max x cos(heading error) when facing within 90 degrees, slowing inside 0.5 m. It exists so
    the service can be tested and benchmarked without a trained policy; the safety stop still
    applies on top of it.
    """
    dist_m, err_rad = target_error(x_m, y_m, yaw_rad, target.x_m, target.y_m)
    av = float(np.clip(1.5 * err_rad, -av_max_radps, av_max_radps))
    lv = lv_max_mps * max(0.0, math.cos(err_rad)) * min(1.0, dist_m / 0.5)
    return float(lv), av


def check_policy(settings: EdgeSettings, policy: Policy | None) -> None:
    """The policy fits the scenario's APs, else `EdgeConfigError` (`EdgeSettings` checks the rest)."""
    sc = settings.scenario
    n_aps = len(sc.aps)
    if policy is not None:
        want = state_size(n_aps, policy.state_assoc)
        if policy.obs_dim != want or policy.n_aps != n_aps:
            raise EdgeConfigError(
                f"policy {settings.policy_path}: state size {policy.obs_dim} for {policy.n_aps} APs, "
                f"but scenario {sc.name} has {n_aps} APs (state size {want})"
            )


class Module3:
    """Decides and commands the passing frames of a tick (see module doc)."""

    def __init__(
        self,
        settings: EdgeSettings,
        robots: dict[str, RobotRecord],
        events: EdgeEvents,
        stamper: Stamper,
        times: StageTimes,
        policy: Policy | None,
        *,
        on_safety_stop: OnSafetyStop,
    ) -> None:
        sc = settings.scenario
        self.settings = settings
        self.scenario = sc
        self.robots = robots
        self.events = events
        self.stamper = stamper
        self.times = times
        self.policy = policy
        self.on_safety_stop = on_safety_stop
        self.run = settings.run
        self.n_aps = len(sc.aps)
        self.ap_ids = tuple(a.id for a in sc.aps)
        self.ap_xy_m = np.array([[a.x_m, a.y_m] for a in sc.aps], dtype=np.float64)
        rm = sc.robot_model
        self.lv_max_mps, self.av_max_radps = rm.lv_max_mps, rm.av_max_radps
        if policy is not None:  # the policy normalises and decodes with what it was trained with
            self.lv_max_mps, self.av_max_radps = policy.lv_max_mps, policy.av_max_radps
        self.dt_s = sc.dt_s
        self.map_diagonal_m = math.hypot(sc.map.x_max_m - sc.map.x_min_m, sc.map.y_max_m - sc.map.y_min_m)

    def warm_up(self) -> None:
        """oneDNN builds its matmul primitives per batch shape on the first actor pass of that
        shape (every batch size 1..K occurs with `batch_inference`): pay it before "ready"."""
        if self.policy is None:
            return
        sizes = range(1, len(self.robots) + 1) if self.settings.batch_inference else (1,)
        for n in sizes:
            self.policy.raw(np.zeros((n, self.policy.obs_dim), dtype=np.float32))

    def frames(self, tick: int, results: list[GateResult]) -> tuple[Published, Passing]:
        """The gate's passing frames with their arrays decoded; each robot's odometry pose noted.
        A frame whose laser has the wrong size is an error and passes no further."""
        pub: Published = []
        passing: Passing = []
        for res in results:
            up = res.frame
            if up is None:
                continue
            laser = np.frombuffer(up.laser, dtype="<f4").astype(np.float64)
            camera = np.frombuffer(up.camera, dtype="<f4").astype(np.float64)
            if laser.shape != (LASER_RAYS,):
                pub.append(
                    self.events.error(
                        tick,
                        f"uplink {up.robot_id} tick {up.h.tick}: laser has {laser.size} rays, the edge needs {LASER_RAYS}",
                        up.robot_id,
                        "bad_laser",
                    )
                )
                continue
            self.robots[up.robot_id].pose = Pose2D(up.odom_x_m, up.odom_y_m, up.odom_yaw_rad)
            self.robots[up.robot_id].pose_tick = tick
            passing.append((res, laser, camera))
        return pub, passing

    def _snr_vector(self, res: GateResult) -> np.ndarray:
        # an AP with no report reads 0 dB: no usable signal (edge.reward.snr_unit clips it to 0)
        return np.array([res.snr_db.get(ap, 0.0) for ap in self.ap_ids], dtype=np.float64)

    def _states(self, passing: Passing) -> tuple[list[np.ndarray], list]:
        states, rows = [], []
        for res, laser, camera in passing:
            up = res.frame
            r = self.robots[up.robot_id]
            cam = camera if camera.size >= CAMERA_BINS else np.full(CAMERA_BINS, CAMERA_MAX_M)
            snr = self._snr_vector(res)
            states.append(
                build_state(
                    laser_m=laser,
                    camera_m=cam,
                    x_m=up.odom_x_m,
                    y_m=up.odom_y_m,
                    yaw_rad=up.odom_yaw_rad,
                    target_x_m=r.target.x_m,
                    target_y_m=r.target.y_m,
                    prev_lv_mps=r.prev_cmd.lv_mps,
                    prev_av_radps=r.prev_cmd.av_radps,
                    snr_db=snr,
                    lv_max_mps=self.lv_max_mps,
                    av_max_radps=self.av_max_radps,
                    map_diagonal_m=self.map_diagonal_m,
                    # a policy trained with the serving AP in its state: the gate's view of it
                    with_assoc=self.policy is not None and self.policy.state_assoc,
                    serving_ap=self.ap_ids.index(res.ap_id) if res.ap_id in self.ap_ids else None,
                )
            )
            rows.append((res, laser, snr, r))
        return states, rows

    def _actor(self, states: list[np.ndarray]) -> np.ndarray | None:
        if self.policy is None:
            return None
        if self.settings.batch_inference and len(states) > 1:
            raw = np.atleast_2d(self.policy.raw(np.stack(states)))
        else:
            # one (1, N) pass per robot: bit-identical to a single robot's `Policy.raw(obs)`,
            # whatever other robots' frames pass this tick (a batched matmul differs by ~1e-9)
            raw = np.concatenate([self.policy.raw(x[None, :]) for x in states])
        self.times.inferences += len(states)
        return raw

    def decide(self, tick: int, passing: Passing, served: list[str], *, hold: bool) -> tuple[Published, bool]:
        """Commands for the passing frames of `tick` (robots commanded are appended to `served`).
        `hold`: every robot not safety-stopped gets (0, 0) (a retraining is awaited). Returns the
        messages and whether a robot was held."""
        pub: Published = []
        held = False
        states, rows = self._states(passing)
        raw = self._actor(states)
        for i, (res, laser, snr, r) in enumerate(rows):
            up = res.frame
            dist_ap = ap_distances_m(up.odom_x_m, up.odom_y_m, self.ap_xy_m)
            if raw is not None:
                action = raw[i]
            else:
                lv, av = goto_target(
                    up.odom_x_m, up.odom_y_m, up.odom_yaw_rad, r.target, self.lv_max_mps, self.av_max_radps
                )
                action = encode_action(lv, av, 0, self.n_aps, self.lv_max_mps, self.av_max_radps)
            # the one decision path shared with the training env (edge.policy.command_from_action):
            # decode (Sec. 4.3.2), AP by the strategy, then the 25 cm safety stop (Sec. 4.3.5)
            d = command_from_action(
                action,
                strategy=self.settings.strategy,
                snr_db=snr,
                ap_dist_m=dist_ap,
                laser_m=laser,
                lv_max_mps=self.lv_max_mps,
                av_max_radps=self.av_max_radps,
                dt_s=self.dt_s,
                # learned: the handover rule the policy was trained with, from the AP the robot is
                # on (the gate's view of its association), never onto an AP below lambda (Eq. 12)
                ap_rule=self.policy.ap_rule if self.policy is not None else None,
                serving_ap=self.ap_ids.index(res.ap_id) if res.ap_id in self.ap_ids else None,
                outage_db=self.scenario.rf.outage_db,
            )
            ap = self.ap_ids[d.ap_index]
            cmd, stopped = DriveCommand(d.lv_mps, d.av_radps), d.safety_stop
            if hold and not stopped:
                cmd = DriveCommand(0.0, 0.0)  # hold_while_retraining: wait for the new policy
                held = True
            lv, av = d.proposed_lv_mps, d.proposed_av_radps
            if not res.downlink_usable:
                continue  # the gate passed the frame (released) but the downlink is not usable
            r.prev_cmd = cmd
            # f (Eq. 6) of the step this frame ended, as the edge sees it: the recording plots it
            reward, r.scored = step_reward(
                r.scored,
                up,
                laser,
                ap_id=res.ap_id,
                snr_db=res.snr_db,
                target=r.target,
                scenario=self.scenario,
            )
            pub.append(self._command(tick, r, cmd, ap, stopped, reward))
            served.append(r.rid)
            if stopped:
                pub.extend(self.on_safety_stop(tick, r, lv, av))
        return pub, held

    def _command(
        self, tick: int, r: RobotRecord, cmd: DriveCommand, ap: str, stopped: bool, reward: StepReward | None
    ) -> tuple[str, Command]:
        return (
            keys.cmd(self.run, r.rid),
            Command(
                reward=reward,
                h=self.stamper.header(tick, f"cmd/{r.rid}"),
                robot_id=r.rid,
                lv_mps=cmd.lv_mps,
                av_radps=cmd.av_radps,
                ap_id=ap,
                for_tick=tick + 1,
                stop=stopped,
            ),
        )
