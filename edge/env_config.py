"""What `edge.env` is built with and keeps per robot: `EnvConfig`, the scenario it configures
(`_configured`), the per-robot state of the step core (`_Robot`), the float32 wire rounding the
state is built from (`_wire`) and the odometry's block-drawn normals (`_NormalsAhead`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from edge.policy import Decision, HandoverRule
from edge.state import (
    LASER_NORM_M,
)
from edge.strategies import STRATEGIES
from twin.link import LinkStatus, LinkTracker, RoamRule, roam_ticks
from twin.odometry import Odometry
from twin.scenario import Box, Point2D, Pose2D, RfSpec, Scenario

# Random starts and targets keep this far from walls and obstacles (robot radius + safety distance),
# so that a trial never begins inside the safety stop's zone.
SPAWN_CLEARANCE_M = 0.40
MIN_START_TARGET_M = 0.8


@dataclass(frozen=True)
class EnvConfig:
    """What the environment is built with, besides the scenario and the layout."""

    strategy: str | None = None  # None -> scenario.ap_strategy
    omega: float | None = None  # None -> scenario.reward.omega (Eq. 6)
    kappa: float | None = None  # None -> scenario.reward.kappa (Eq. 10)
    outage_db: float | None = None  # None -> scenario.rf.outage_db (lambda, Eq. 12)
    random_starts: bool = True  # reset() without options: random start pose on free floor
    random_targets: bool = True  # reset() without options: random target on free floor
    noiseless_sensors: bool = False
    max_steps: int | None = None  # None -> scenario.max_steps
    # The radio's association at the start: "closest" is what the live robot does
    # (docs/architecture.md); "best" (strongest SNR) is the paper's "the robot starts connected"
    # where the closest AP is in outage at the start (S1, S3, S4 at the origin: AP1 < 10 dB).
    initial_ap: str = "best"  # twin.link.boot_ap_index, as the live radio
    # Who switches the AP. "robot": the robot's radio takes the ap_id of the last command it
    # applied (docs/architecture.md), so a robot in outage cannot be moved to another AP (nothing
    # reaches it) unless its radio roams by itself (roam_after_s below). "edge": the AP allocation is network-side (the edge tells the APs, as
    # darwin/<run>/edge/assoc/<rid> suggests), so with closest/best the edge reassigns every tick
    # from the APs' link reports even when the robot is unreachable; that is how best-SNR
    # allocation gets a robot out of an outage (Sec. 4.3.2, Fig. 11a).
    assoc_control: str = "robot"
    # Client-side roaming after this long in outage (twin.link.RoamRule); None -> the scenario's
    # [rf] roam_after_s (default 1 s); 0 = off (the paper's literal Sec. 4.3.5).
    roam_after_s: float | None = None
    # How the learned strategy reads the actor's AP outputs (edge.policy.HandoverRule: learned
    # per-AP SNR offsets with a handover hysteresis, from the AP the robot is on); None: the plain
    # argmax of the outputs, what policies trained before the rule used. closest / best ignore it.
    ap_rule: HandoverRule | None = HandoverRule()
    # The serving AP, one-hot, at the end of the state (edge.state.build_state with_assoc); None ->
    # with the learned strategy only, whose handover rule moves from the serving AP. A policy trained
    # so is evaluated so whatever the strategy (policy meta "state_assoc").
    state_assoc: bool | None = None
    # A training curriculum: this share of the random targets (reset without targets, respawn) is
    # drawn from the dead zones, the free cells where no AP's mean SNR reaches outage_db. They
    # are 3-4 % of S2-S4's floor, so a run of ~150 trials meets a handful; a target there needs
    # the robot to enter the zone already facing it, as its last command carries it on (Sec.
    # 4.3.5). 0 = uniform targets (and the env's random draws exactly as without this field).
    dead_zone_targets: float = 0.0
    # A training curriculum for policies that steer around a shelf wherever it stands (a live
    # shelf move: the twin's layout changes under the serving policy): each training trial with a
    # random start (respawn, reset without starts) moves every box of the env's layout by up to
    # this per axis, uniformly, kept on the map; trials with given starts (evaluation, the guard's
    # rollouts) keep the layout. 0 = a fixed layout (and the env's draws exactly as without it).
    # One robot only: moving a box under other robots would drop it on them.
    layout_jitter_m: float = 0.0


@dataclass
class _Robot:
    rid: str
    target: Point2D
    tracker: LinkTracker
    sensors_rng: np.random.Generator
    rf_rng: np.random.Generator
    odom: Odometry
    odom_rng: _NormalsAhead  # stream(seed, "odom", rid), served in blocks (only the odometry draws it)
    prev: Decision = Decision(0.0, 0.0, 0, False, 0.0, 0.0)
    dist_m: float = 0.0
    laser_m: np.ndarray = field(default_factory=lambda: np.full(360, LASER_NORM_M))  # as the wire has it
    laser_nearest_m: float = LASER_NORM_M  # min(laser_m): the reward's nearest return, the stop's fast path
    # the camera row as World.sense gives it, and the state's CAMERA_BINS maxima of its wire (float32)
    # values: the maxima of the raw row rounded to float32, as rounding is monotonic (the same values,
    # without casting all W columns)
    camera_raw_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    camera_bins_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    snr_db: np.ndarray = field(default_factory=lambda: np.zeros(0))
    snr_list_db: list[float] = field(default_factory=list)  # snr_db.tolist()
    link: LinkStatus | None = None
    roam: RoamRule | None = None  # the radio's roaming rule (None: roaming off)
    roam_to: int | None = None  # the AP the radio switches to on the next tick (RoamRule.observe)
    pose: Pose2D = Pose2D(0.0, 0.0, 0.0)  # true pose (reward, arrival, RF)
    odom_pose: Pose2D = Pose2D(0.0, 0.0, 0.0)  # what the robot reports (state)
    steps: int = 0
    done: bool = False
    last_cmd_tick: int = 0  # tick at which the last command reached the robot (start: tick 0)
    stopped_by_watchdog: bool = False

    @property
    def camera_m(self) -> np.ndarray:
        """The camera row as the edge receives it (float32 values)."""
        return _wire(self.camera_raw_m)


def _configured(scenario: Scenario, layout: tuple[Box, ...] | None, cfg: EnvConfig) -> Scenario:
    sc = scenario if layout is None else scenario.with_obstacles(tuple(layout))
    rf = sc.rf if cfg.outage_db is None else replace(sc.rf, outage_db=float(cfg.outage_db))
    if cfg.roam_after_s is not None:
        rf = replace(rf, roam_after_s=float(cfg.roam_after_s))
    roam_ticks(rf.roam_after_s, sc.dt_s)  # a bad value fails here, naming roam_after_s
    reward = replace(
        sc.reward,
        omega=sc.reward.omega if cfg.omega is None else float(cfg.omega),
        kappa=sc.reward.kappa if cfg.kappa is None else float(cfg.kappa),
    )
    strategy = cfg.strategy or sc.ap_strategy
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown AP strategy {strategy!r}; allowed: {list(STRATEGIES)}")
    if cfg.assoc_control not in ("robot", "edge"):
        raise ValueError(f"unknown assoc_control {cfg.assoc_control!r}; allowed: ['robot', 'edge']")
    if cfg.ap_rule is not None and not isinstance(cfg.ap_rule, HandoverRule):
        raise ValueError(f"ap_rule must be an edge.policy.HandoverRule or None, got {cfg.ap_rule!r}")
    if cfg.state_assoc is not None and not isinstance(cfg.state_assoc, bool):
        raise ValueError(f"state_assoc must be true, false or None, got {cfg.state_assoc!r}")
    if cfg.initial_ap not in ("closest", "best"):
        raise ValueError(f"unknown initial_ap {cfg.initial_ap!r}; allowed: ['closest', 'best']")
    max_steps = sc.max_steps if cfg.max_steps is None else int(cfg.max_steps)
    if max_steps < 1:
        raise ValueError(f"max_steps must be at least 1, got {max_steps}")
    return replace(
        sc,
        rf=RfSpec(rf.data, rf.grid_spacing_m, rf.outage_db, rf.roam_after_s),
        reward=reward,
        ap_strategy=strategy,
        max_steps=max_steps,
    )


def _wire(a: np.ndarray) -> np.ndarray:
    """Sensor arrays travel as float32 (proto.messages.Uplink); the env builds its state from the
    same rounded values the edge receives."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


class _NormalsAhead:
    """The standard normals of a Generator, drawn in blocks: `standard_normal()` returns exactly what
    the Generator's own scalar calls would, in the same order (Generator.standard_normal(n) fills
    with n scalar draws), for a stream that nothing else draws from. The odometry draws two normals
    per robot-tick (twin.odometry.Odometry.update); a scalar Generator call costs ~1 us in the step
    loop, a list item a tenth of that."""

    __slots__ = ("_rng", "_block", "_next")
    BLOCK = 512

    def __init__(self, rng: np.random.Generator):
        self._rng = rng
        self._block: list[float] = []
        self._next = 0

    def standard_normal(self) -> float:
        i = self._next
        if i == len(self._block):
            self._block = self._rng.standard_normal(self.BLOCK).tolist()
            i = 0
        self._next = i + 1
        return self._block[i]


def pose_dict(p: Pose2D) -> dict[str, float]:
    return {"x_m": p.x_m, "y_m": p.y_m, "yaw_rad": p.yaw_rad}
