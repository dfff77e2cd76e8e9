"""Wheel odometry and IMU of one robot: the pose estimate the uplink carries.

The edge never sees the true pose (that travels only on the truth channel, to the APs); it sees
what a TurtleBot3 reports: a pose integrated from wheel encoders and the gyro, which drifts.

Model, per tick of dt_s (the true motion comes from the world's poses, so a robot stopped at a
wall also stops its wheels):
- true increments: travelled arc length ds (signed, from the chord and the yaw change) and dyaw;
- wheel encoders: ds_meas = ds * (1 + odom_lin_noise * e1), a relative error as from wheel-radius
  and slip errors, so the error grows with distance driven;
- gyro: dyaw_meas = dyaw * (1 + odom_ang_noise * e2) + odom_yaw_drift_radps * dt_s, a scale error
  plus a constant bias, so the heading drifts by `odom_yaw_drift_radps` per second even at rest;
- integration along the exact arc: x += chord cos(yaw_est + dyaw_meas / 2), likewise y, with
  chord = ds_meas sin(dyaw_meas / 2) / (dyaw_meas / 2), so noiseless odometry equals the truth.
e1, e2 are standard normals drawn in that order from the given Generator, and only when their
sigma is > 0 (a noiseless model never advances the stream). The IMU reports the gyro rate
(imu_wz_radps = dyaw_meas / dt_s) and the forward acceleration from successive measured speeds
(imu_ax_mps2). Over n equal steps of length ds the along-track error has sigma
odom_lin_noise * ds * sqrt(n) and the yaw error mean odom_yaw_drift_radps * n * dt_s
(tests/test_odometry.py checks both).

Pure and seeded: no clock, no globals; pass `twin.seeds.stream(seed, "odom", rid)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.scenario import Pose2D, RobotModel


@dataclass(frozen=True)
class OdomReading:
    """One tick of odometry and IMU: the estimate the uplink carries."""

    pose: Pose2D  # integrated estimate, yaw in [-pi, pi)
    lv_mps: float  # measured forward speed over the tick
    av_radps: float  # measured yaw rate over the tick (gyro, with bias)
    imu_wz_radps: float  # gyro z rate
    imu_ax_mps2: float  # forward acceleration


_new, _set = object.__new__, object.__setattr__


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def true_increment(prev: Pose2D, new: Pose2D) -> tuple[float, float]:
    """(ds, dyaw) of the unicycle arc from prev to new: signed arc length and wrapped yaw change."""
    dx, dy = new.x_m - prev.x_m, new.y_m - prev.y_m
    dyaw = _wrap(new.yaw_rad - prev.yaw_rad)
    chord = math.hypot(dx, dy)
    half = 0.5 * dyaw
    # An arc of angle dyaw with chord c has length c * (dyaw/2) / sin(dyaw/2).
    ds = chord if abs(half) < 1e-9 else chord * half / math.sin(half)
    heading = prev.yaw_rad + half
    if dx * math.cos(heading) + dy * math.sin(heading) < 0.0:
        ds = -ds
    return ds, dyaw


class Odometry:
    """Integrated odometry of one robot, starting from a known pose (the scenario's start)."""

    def __init__(self, model: RobotModel, start: Pose2D):
        for name in ("odom_lin_noise", "odom_ang_noise", "odom_yaw_drift_radps"):
            v = getattr(model, name)
            if not math.isfinite(v):
                raise ValueError(f"robot model {name} must be finite, got {v}")
        if model.odom_lin_noise < 0.0 or model.odom_ang_noise < 0.0:
            raise ValueError(
                f"odometry noise must be >= 0, got odom_lin_noise={model.odom_lin_noise}, "
                f"odom_ang_noise={model.odom_ang_noise}"
            )
        self.lin_noise = float(model.odom_lin_noise)
        self.ang_noise = float(model.odom_ang_noise)
        self.yaw_drift_radps = float(model.odom_yaw_drift_radps)
        self.reset(start)

    def reset(self, start: Pose2D) -> None:
        """Restart at a known pose (a new trial): estimate = truth, speeds zero."""
        for v in (start.x_m, start.y_m, start.yaw_rad):
            if not math.isfinite(v):
                raise ValueError(f"odometry start pose must be finite, got {start}")
        self._true = start
        self._x, self._y, self._yaw = float(start.x_m), float(start.y_m), _wrap(float(start.yaw_rad))
        self._lv_mps = 0.0

    def carried(self, true_pose: Pose2D) -> None:
        """The robot was moved without its wheels turning (picked up, a kidnap in a test): the
        truth jumps, the estimate does not (a TurtleBot's odometry cannot see it)."""
        for v in (true_pose.x_m, true_pose.y_m, true_pose.yaw_rad):
            if not math.isfinite(v):
                raise ValueError(f"carried-to pose must be finite, got {true_pose}")
        self._true = true_pose

    @property
    def estimate(self) -> Pose2D:
        return Pose2D(self._x, self._y, self._yaw)

    def update(self, true_pose: Pose2D, dt_s: float, rng: np.random.Generator | None) -> OdomReading:
        """Advance by one tick in which the robot moved to `true_pose`; returns the new reading."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        isfinite = math.isfinite
        if not (isfinite(true_pose.x_m) and isfinite(true_pose.y_m) and isfinite(true_pose.yaw_rad)):
            raise ValueError(f"true pose must be finite, got {true_pose}")
        ds, dyaw = true_increment(self._true, true_pose)
        self._true = true_pose
        lin, ang = self.lin_noise > 0.0, self.ang_noise > 0.0
        if (lin or ang) and rng is None:
            raise ValueError("odometry noise > 0 needs a numpy.random.Generator (rng=...)")
        e_lin = float(rng.standard_normal()) if lin else 0.0
        e_ang = float(rng.standard_normal()) if ang else 0.0
        ds_m = ds * (1.0 + self.lin_noise * e_lin)
        dyaw_m = dyaw * (1.0 + self.ang_noise * e_ang) + self.yaw_drift_radps * dt_s
        half = 0.5 * dyaw_m
        # Exact arc: the chord of an arc of length s and angle 2h is s sin(h) / h, at mid heading.
        chord_m = ds_m if abs(half) < 1e-9 else ds_m * math.sin(half) / half
        heading = self._yaw + half
        self._x += chord_m * math.cos(heading)
        self._y += chord_m * math.sin(heading)
        self._yaw = _wrap(self._yaw + dyaw_m)
        lv = ds_m / dt_s
        av = dyaw_m / dt_s
        ax = (lv - self._lv_mps) / dt_s
        self._lv_mps = lv
        # OdomReading(self.estimate, lv, av, av, ax), built as its frozen __init__ would (the same
        # fields in order: equal, same pickle) without one object.__setattr__ per field (per tick)
        pose = _new(Pose2D)
        _set(pose, "__dict__", {"x_m": self._x, "y_m": self._y, "yaw_rad": self._yaw})
        reading = _new(OdomReading)
        _set(
            reading,
            "__dict__",
            {"pose": pose, "lv_mps": lv, "av_radps": av, "imu_wz_radps": av, "imu_ax_mps2": ax},
        )
        return reading
