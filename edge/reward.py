"""Module 3 reward: navigation terms (Table 3, Eq. 7) plus the network terms (Eq. 8-10), total Eq. 6.

Pure functions. Every term is returned separately (`RewardTerms`) so that the environment can put
each one in `info` and the experiments can report them.

Navigation reward f_NV (Table 3), verbatim:

- progress    (d' - d) x 420, d' the previous and d the current distance to the target
- arrival     +100 once the robot is within the arrival radius
- obstacle    -200 if the minimum laser range is below 0.2 m, else -80 if below 0.4 m
- laser       sum of the normalised laser values (range / 3.5 m, in [0, 1]) minus their count,
              i.e. sum(l_i - 1) in [-n, 0]; we use the n = 16 pooled values of the state (Sec. 4.3.1)
- linear      -2 if lv <= 0.2 m/s
- angular     -1 if |av| >= 0.8 rad/s

Network reward (Eq. 8-10):

- Omega       the SNR of the allocated AP (Eq. 9), normalised as the state does (`snr_unit`):
              snr_db / 25 dB clipped to [0, 1.5], so the network term is of the order of one
              navigation step's progress and cannot outweigh reaching the target (see
              docs/module3.md: with Omega in raw dB a robot earns more by idling in good coverage
              than by arriving, which breaks navigation)
- Phi         -kappa / 2 x max_j SNR_j on a step where the AP changes (Eq. 10), same normalisation
- total       f = f_NV + omega (Omega + Phi) (Eq. 6)

The paper's Table 5 "reward" (~30-40) is the mean per-step reward with Omega in dB; we report that
figure as well, from the dB versions of the network terms (`omega_db`, `phi_db`), so that our tables
can be set beside the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Table 3 constants.
PROGRESS_GAIN = 420.0
ARRIVAL_REWARD = 100.0
COLLISION_RANGE_M = 0.2
COLLISION_PENALTY = -200.0
NEAR_RANGE_M = 0.4
NEAR_PENALTY = -80.0
SLOW_LV_MPS = 0.2
SLOW_PENALTY = -2.0
TURN_AV_RADPS = 0.8
TURN_PENALTY = -1.0

# SNR normalisation shared by the state (Sec. 4.3.1) and Omega / Phi (Eq. 9-10). 25 dB is just above
# the best SNR on the paper's floor (Table 4 maxima are 18-23 dB), so the unit value stays below 1
# there and a better network (a larger floor's near-AP spots) still fits under the 1.5 cap.
SNR_SCALE_DB = 25.0
SNR_UNIT_MAX = 1.5


def snr_unit(snr_db: np.ndarray | float) -> np.ndarray:
    """SNR in dB -> the unit-less value used in the state and in Omega / Phi: clip(snr/25, 0, 1.5)."""
    return np.clip(np.asarray(snr_db, dtype=np.float64) / SNR_SCALE_DB, 0.0, SNR_UNIT_MAX)


@dataclass(frozen=True)
class RewardTerms:
    progress: float
    arrival: float
    obstacle: float
    laser: float
    linear: float
    angular: float
    omega: float  # Omega, Eq. 9 (normalised)
    phi: float  # Phi, Eq. 10 (normalised; 0 unless the AP changed)
    nav: float  # f_NV, Eq. 7
    network: float  # omega_w * (Omega + Phi), Eq. 6
    total: float  # f, Eq. 6
    omega_db: float  # Omega in dB (for the paper-scale figure)
    phi_db: float  # Phi in dB
    total_db: float  # f_NV + omega_w * (Omega_dB + Phi_dB): the paper's Table 5 scale

    def as_dict(self) -> dict[str, float]:
        # not dataclasses.asdict: it deep-copies, and the env calls this on every step. A frozen
        # instance holds exactly its fields, in field order (both __init__ and reward_terms set them
        # so), so a copy of __dict__ is {k: getattr(self, k) for k in the fields}.
        return self.__dict__.copy()


_TERM_NAMES = tuple(RewardTerms.__dataclass_fields__)


_add_reduce = np.add.reduce


def _snr_unit_scalar(snr_db: float) -> float:
    return min(max(snr_db / SNR_SCALE_DB, 0.0), SNR_UNIT_MAX)


def navigation_terms(
    prev_dist_m: float,
    dist_m: float,
    arrived: bool,
    min_laser_m: float,
    laser_unit: np.ndarray,
    lv_mps: float,
    av_radps: float,
) -> dict[str, float]:
    """Table 3 terms. `laser_unit` are the pooled laser values already divided by 3.5 m."""
    if min_laser_m < COLLISION_RANGE_M:
        obstacle = COLLISION_PENALTY
    elif min_laser_m < NEAR_RANGE_M:
        obstacle = NEAR_PENALTY
    else:
        obstacle = 0.0
    lu = np.asarray(laser_unit, dtype=np.float64)
    return {
        "progress": (prev_dist_m - dist_m) * PROGRESS_GAIN,
        "arrival": ARRIVAL_REWARD if arrived else 0.0,
        "obstacle": obstacle,
        "laser": float(_add_reduce(lu, axis=None) - lu.size),  # lu.sum() without its wrapper
        "linear": SLOW_PENALTY if lv_mps <= SLOW_LV_MPS else 0.0,
        "angular": TURN_PENALTY if abs(av_radps) >= TURN_AV_RADPS else 0.0,
    }


def reward_terms(
    *,
    prev_dist_m: float,
    dist_m: float,
    arrived: bool,
    min_laser_m: float,
    laser_unit: np.ndarray,
    lv_mps: float,
    av_radps: float,
    assoc_snr_db: float,
    max_snr_db: float,
    handover: bool,
    omega: float,
    kappa: float,
    choice_weight: float = 1.0,
    outage: bool = False,
    outage_weight: float = 0.0,
    handover_weight: float = 0.0,
) -> RewardTerms:
    """All of Eq. 6-10 for one robot and one step.

    `lv_mps` / `av_radps` are the velocities the robot actually executed this step (after the link
    rule and the safety stop), `assoc_snr_db` the SNR of the AP allocated for this step, `handover`
    whether that allocation differs from the previous step's.

    `choice_weight` (the learned strategy's, edge.policy.HandoverRule; 1 = Eq. 6 as written)
    weighs the SNR the AP choice gives up. Omega splits into where the robot is, Omega_max = the
    SNR of the strongest AP, and what its AP choice costs there, Omega - Omega_max <= 0. With
    weight w the network term is

        omega (Omega + Phi) + omega (w - 1) (Omega - Omega_max),

    so the velocities see Eq. 9-10 as before on the strongest AP, while a step on a 5 dB weaker AP
    costs w x 0.2 instead of 0.2 against ~9 of progress per step (Table 3): at w = 1 the AP outputs
    got no signal the critic could resolve (docs/results/learned_ap.txt). Phi keeps its weight: a
    handover costs what Eq. 10 says, and weighing it by w too taught the actor (which does not see
    its AP) to hold one AP everywhere. `network` and `total` include the term; the dB figures
    (`total_db`, the paper's scale) do not.

    `outage_weight` (the learned strategy's too; 0 = Eq. 6) is a penalty per step on which the
    allocated AP is in outage (`outage`, Eq. 12), in `network` and `total`, not in the dB figures.
    """
    nav = navigation_terms(prev_dist_m, dist_m, arrived, min_laser_m, laser_unit, lv_mps, av_radps)
    f_nv = float(sum(nav.values()))
    big_omega = _snr_unit_scalar(float(assoc_snr_db))
    phi = -kappa / 2.0 * _snr_unit_scalar(float(max_snr_db)) if handover else 0.0
    omega_db = float(assoc_snr_db)
    phi_db = -kappa / 2.0 * float(max_snr_db) if handover else 0.0
    network = omega * (big_omega + phi)
    if choice_weight != 1.0:
        network += omega * (choice_weight - 1.0) * (big_omega - _snr_unit_scalar(float(max_snr_db)))
    if outage and outage_weight:
        network -= outage_weight
    if handover and handover_weight:
        network -= handover_weight
    # what RewardTerms(**nav, omega=..., ...) builds, without the frozen dataclass's per-field
    # object.__setattr__ (the env builds one per robot-step)
    nav["omega"] = big_omega
    nav["phi"] = phi
    nav["nav"] = f_nv
    nav["network"] = network
    nav["total"] = f_nv + network
    nav["omega_db"] = omega_db
    nav["phi_db"] = phi_db
    nav["total_db"] = f_nv + omega * (omega_db + phi_db)
    terms = object.__new__(RewardTerms)
    object.__setattr__(terms, "__dict__", nav)  # nav is this function's own dict: no copy needed
    return terms
