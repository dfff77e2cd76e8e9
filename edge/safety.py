"""The step semantics shared by the live edge and the training environment (Sec. 4.3.5, Sec. 5.2).

One place decides what a robot executes in a tick, so the live system and `edge.env` cannot
diverge:

1. `safety_stop(...)`: the edge's 25 cm safety stop. If driving the proposed command for one
   control period would bring the robot centre within 0.25 m of any laser return and closer than it
   is now, the linear velocity becomes 0 and the angular velocity is kept. Turning on the spot never
   trips it (a round robot's centre does not move), so a stopped robot can always turn away; zeroing
   the turn too froze a deterministic policy that kept proposing the same action at a wall.
2. `apply_link_rule(prev, new, link_usable)`: a command only reaches the robot over a usable link.
   In an outage (SNR of the associated AP < lambda, Eq. 12) or during a handover (the new link is
   unusable for the AP's handover delay) the robot repeats its previous action (Sec. 4.3.5).

`executed_command` runs both in that order: the edge checks safety on what it sends; what the robot
then executes depends on whether the message gets through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SAFETY_DISTANCE_M = 0.25  # Sec. 4.3.5: safety stop at 25 cm
_RAY_ANGLES_RAD = np.deg2rad(np.arange(360, dtype=np.float64))
_COS = np.cos(_RAY_ANGLES_RAD)
_SIN = np.sin(_RAY_ANGLES_RAD)
_COS_SIN = np.stack([_COS, _SIN])
_COS_LIST, _SIN_LIST = _COS.tolist(), _SIN.tolist()
_FEW_RETURNS = 56  # up to this many returns in reach, Python floats beat numpy (measured)


@dataclass(frozen=True)
class Command:
    lv_mps: float
    av_radps: float


STOP = Command(0.0, 0.0)


def predict_displacement(lv_mps: float, av_radps: float, dt_s: float) -> tuple[float, float, float]:
    """Unicycle motion over dt in the robot frame: (dx forward, dy left, dyaw)."""
    dyaw = av_radps * dt_s
    if abs(dyaw) < 1e-9:
        return lv_mps * dt_s, 0.0, dyaw
    r = lv_mps / av_radps
    return r * math.sin(dyaw), r * (1.0 - math.cos(dyaw)), dyaw


def laser_clearance_m(
    laser_m: np.ndarray, dx_m: float = 0.0, dy_m: float = 0.0, max_range_m: float = 3.5
) -> float:
    """Distance from the point (dx, dy) in the robot frame to the nearest laser return."""
    scan = np.asarray(laser_m, dtype=np.float64)
    hit = scan < max_range_m - 1e-9
    if not hit.any():
        return math.inf
    px = scan[hit] * _COS[hit] - dx_m
    py = scan[hit] * _SIN[hit] - dy_m
    return float(np.sqrt(np.min(px * px + py * py)))


def safety_stop(
    laser_m: np.ndarray,
    cmd: Command,
    dt_s: float,
    distance_m: float = SAFETY_DISTANCE_M,
    max_range_m: float = 3.5,
) -> bool:
    """True if `cmd` would bring the robot within `distance_m` of an obstacle (and closer than now)."""
    return stop_needed(laser_m, cmd.lv_mps, cmd.av_radps, dt_s, distance_m, max_range_m)


def stop_needed(
    laser_m: np.ndarray,
    lv_mps: float,
    av_radps: float,
    dt_s: float,
    distance_m: float = SAFETY_DISTANCE_M,
    max_range_m: float = 3.5,
    nearest_m: float | None = None,
) -> bool:
    """`safety_stop` on plain floats. `nearest_m`, if given, must be min(laser_m) (a caller that
    has it already saves the pass over the scan)."""
    dx, dy, _ = predict_displacement(lv_mps, av_radps, dt_s)
    if dx == 0.0 and dy == 0.0:
        return False
    scan = np.asarray(laser_m, dtype=np.float64)
    # the centre moves at most |lv| dt: with every return farther than that plus the distance, the
    # stop cannot fire (the common case, so the ray geometry below is skipped)
    reach_m = distance_m + abs(lv_mps) * dt_s
    if nearest_m is None:
        nearest_m = float(np.minimum.reduce(scan, axis=None))  # scan.min() without its wrapper
    if nearest_m >= reach_m + 1e-9:
        return False
    limit_m = min(max_range_m - 1e-9, reach_m + 1e-6)  # the returns the geometry below looks at
    if _stop_certain(scan, dx, dy, distance_m, nearest_m, limit_m):
        return True
    # laser_clearance_m after the move and now, over the returns nearer than reach_m (+ 1e-6 for
    # rounding) only: a farther return is at least distance_m from the centre after the move, so it
    # can neither bring `after` below distance_m nor be the nearest return now; the minima (and so
    # the answer) are the same as over every return
    hit = (scan < limit_m).ravel().nonzero()[0]  # np.flatnonzero
    if not hit.size:
        return False  # inf >= distance_m
    if hit.size <= _FEW_RETURNS:
        # a few dozen returns (the usual case near one obstacle, ~35-45 at a wall): the same IEEE
        # products and sums in Python floats, cheaper than numpy's per-call cost on small arrays
        # (measured: 50 returns 6.6 us in floats, 7.2 us in numpy)
        after2 = math.inf
        cos, sin = _COS_LIST, _SIN_LIST
        rays, ranges = hit.tolist(), scan[hit].tolist()
        for k, r in zip(rays, ranges, strict=True):
            px = r * cos[k] - dx
            py = r * sin[k] - dy
            d2 = px * px + py * py
            if d2 < after2:
                after2 = d2
        after = math.sqrt(after2)
        if after >= distance_m:
            return False
        decided = _clearly_nearer(after, nearest_m)
        if decided is not None:
            return decided
        now2 = math.inf
        for k, r in zip(rays, ranges, strict=True):
            hx = r * cos[k]
            hy = r * sin[k]
            d2 = hx * hx + hy * hy
            if d2 < now2:
                now2 = d2
        return after < math.sqrt(now2)
    # rows x, y of the returns (the same products as scan * cos, scan * sin), then the same
    # px * px + py * py per return; math.sqrt and np.sqrt both round correctly
    hxy = _COS_SIN[:, hit] * scan[hit]
    p = hxy - np.array(((dx,), (dy,)))
    p *= p
    after = math.sqrt((p[0] + p[1]).min())
    if after >= distance_m:
        return False
    decided = _clearly_nearer(after, nearest_m)
    if decided is not None:
        return decided
    hxy *= hxy
    return after < math.sqrt((hxy[0] + hxy[1]).min())


def _stop_certain(
    scan: np.ndarray, dx: float, dy: float, distance_m: float, nearest_m: float, limit_m: float
) -> bool:
    """True if the nearest return already proves the stop:
    its clearance after the move, computed as the full check computes every return's, bounds the
    minimum over the returns (`after`) from above, so if it is below both distance_m and
    nearest_m (1 - 1e-9) (which `now` exceeds, see _clearly_nearer), after < distance_m and
    after < now hold. The usual stop (driving at a wall) ends here without the loop over the
    returns; False means "not proven", and the full check decides."""
    if not nearest_m >= 0.0 or scan.shape != (360,):
        return False
    bound_m = min(distance_m, nearest_m * (1.0 - 1e-9))
    k = int(scan.argmin())  # the nearest return: the one a move towards the obstacle closes on
    r = float(scan[k])
    if r < limit_m:
        px = r * _COS_LIST[k] - dx
        py = r * _SIN_LIST[k] - dy
        if math.sqrt(px * px + py * py) < bound_m:
            return True
    return False


def _clearly_nearer(after_m: float, nearest_m: float) -> bool | None:
    """`after < now` without computing now, where now = sqrt(min over the returns of hx^2 + hy^2),
    hx, hy = r cos, r sin: the computed hx^2 + hy^2 of a return at range r is r^2 within ~1e-15
    (a few roundings, cos^2 + sin^2 = 1 within a few ulp), so now lies within 1e-15 of the
    nearest range. Outside a 1e-9 band around it the answer is certain (and the same as computing
    now); None: inside the band, or a negative or NaN range (|r| is not r), compute now."""
    if not nearest_m >= 0.0:
        return None
    if after_m < nearest_m * (1.0 - 1e-9):
        return True
    if after_m > nearest_m * (1.0 + 1e-9):
        return False
    return None


def apply_link_rule(prev: Command, new: Command, link_usable: bool) -> Command:
    """Sec. 4.3.5: over an unusable link (outage or handover) the robot repeats its previous action."""
    return new if link_usable else prev


def executed_command(
    prev: Command,
    proposed: Command,
    *,
    link_usable: bool,
    laser_m: np.ndarray,
    dt_s: float,
    distance_m: float = SAFETY_DISTANCE_M,
) -> tuple[Command, bool]:
    """What the robot executes this tick, and whether the edge's safety stop replaced the proposal."""
    stopped = safety_stop(laser_m, proposed, dt_s, distance_m)
    sent = Command(0.0, proposed.av_radps) if stopped else proposed
    return apply_link_rule(prev, sent, link_usable), stopped
