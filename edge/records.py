"""The edge's settings and the records its jobs share (edge.core ties the jobs together).

`EdgeSettings` is what `python -m edge` builds from its flags; `RobotRecord` is the edge's view of
one robot, read and written by the tick book (liveness), Module 3 serving (pose, last command, AP),
the twin pipeline (localization) and retrain control (the safety-stop cooldown).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from edge.reward_report import ScoredFrame
from edge.safety import STOP
from edge.safety import Command as DriveCommand
from edge.strategies import STRATEGIES
from proto import keys
from proto.messages import _Msg
from twin.detect.params import METHODS as DETECT_METHODS
from twin.localize import LocalizeParams, Localizer, LocalizeResult
from twin.scenario import Point2D, Pose2D, Scenario
from twin.similarity import DEFAULT_TOLERANCE

# Sec. 4.2 updates the policy "for one trial" after a trigger and "for a few trials" after a safety
# stop; here budgets are env steps of RL in the twin (a trial of the paper's S2 route is ~90 steps).
TRIGGER_BUDGET_STEPS = 2_000
SAFETY_BUDGET_STEPS = 3_000
DEFAULT_TICK_TIMEOUT_S = 1.0  # below the clock's 2 s ack timeout, so the edge acks before it gives up

Published = list[tuple[str, _Msg]]  # (key expression, message) pairs for the shell to put


class EdgeConfigError(ValueError):
    """The edge cannot start as asked (policy, strategy or scenario do not fit)."""


@dataclass(frozen=True)
class EdgeSettings:
    run: str
    scenario: Scenario
    strategy: str  # closest | best | learned (edge.strategies)
    policy_path: Path | None = None  # None: the deterministic go-to-target controller (tests)
    seed: int = 0
    retrain: bool = True
    tick_timeout_s: float = DEFAULT_TICK_TIMEOUT_S
    detect_method: str = "improved"  # twin.detect: "paper" or "improved"
    trigger_tolerance: float = DEFAULT_TOLERANCE  # Module 2 tolerance (twin.similarity)
    trigger_cooldown_ticks: int = 10  # one change spread over a few ticks raises one trigger
    # ... and the reference follows the twin during the cooldown, so the rest of that change,
    # folded in by the tracker after the firing, does not fire again (twin.similarity.Trigger)
    trigger_follow_in_cooldown: bool = True
    # The first ticks the edge serves build the twin from nothing: every shelf "appears". Firings
    # then rebase the trigger's reference without retraining (the policy was trained on this floor).
    trigger_warmup_ticks: int = 5
    # RL fine-tuning budgets in env steps (edge.retrain): Sec. 4.2's "one trial" after a trigger
    # and "a few trials" after a safety stop
    trigger_budget_steps: int = TRIGGER_BUDGET_STEPS
    safety_budget_steps: int = SAFETY_BUDGET_STEPS
    safety_retrain_cooldown_ticks: int = 50
    # A robot that has come no closer than STALL_PROGRESS_M to its target over this many ticks,
    # while neither held, nor arrived, nor waiting for a retraining, asks for one ("stall", the
    # safety budget) from where it stands: a policy can park where no safety stop fires (a demo
    # run swapped in a candidate that stood in front of a moved shelf for 5,600 ticks, no trigger
    # or stop since). 300 ticks = 30 s at dt 0.1 s; 0: off. Our addition, not the paper's.
    stall_retrain_ticks: int = 300
    retrain_max_steps: int | None = None  # per retraining trial; None: the scenario's max_steps
    twin_event_every: int = 1  # publish the twin instance every N ticks (similarity: every tick)
    # Either way each robot is served as soon as its frame and link states are in, and every robot
    # that is ready at that moment is served in the same call, before any twin work. False
    # (default): one (1, N) actor pass per robot, bit-identical to single-robot inference (lockstep
    # reproduces the env). True: one batched pass for the robots ready together (16 robots of the
    # 3 x 500 actor: ~0.3 ms instead of ~3 ms; bits differ ~1e-9 with the batch's size). `darwin up
    # --rtf` turns it on: in real time the robots' frames come in a burst and nothing is replayed.
    batch_inference: bool = False
    # None (default): retraining runs in wall-clock time beside the run and swaps when it is done.
    # N: it is modelled as taking N ticks: a job started between ticks t and t + 1 swaps in right
    # before tick t + 1 + N, which waits for it (lockstep runs with retraining stay reproducible;
    # give the clock an ack timeout above the retraining time).
    retrain_hold_ticks: int | None = None
    # True: from the moment a retraining job is asked for until it is swapped in (or fails), every
    # robot is held (lv = av = 0) and resumes on the retrained policy. `darwin demo` turns it on so
    # that its story (move, detection, retraining, swap, the route finished on the new policy) does
    # not depend on how fast the machine trains; default off (Sec. 4.2: the old policy keeps serving).
    hold_while_retraining: bool = False
    # ...but not again within this many ticks of a release: a held robot's twin keeps changing a
    # little (odometry heading drift at rest moves the boxes it registers) and re-triggers, and each
    # new hold would stop it again (measured in the demo: a trigger every 40-70 s while held)
    hold_cooldown_ticks: int = 600
    # Localization before Module 1 (twin.localize): each robot's pose from its odometry and laser
    # against the walls and the twin's static obstacles. Module 1, the masks of the other robots
    # and the retraining start use the corrected pose; Module 3's state keeps the odometry pose
    # the policy was trained on (docs/detection.md, "Localization"). False: the odometry pose, as
    # before.
    localize: bool = True
    localize_params: LocalizeParams = LocalizeParams()
    # The twin's static obstacles in the localization map (confirmed at full confidence, seen
    # `localize_min_hits` times, refreshed every `localize_map_every_ticks`). Off by default,
    # measured: on the warehouse (4 robots, 300 ticks) the corrected pose's p99 error was 7.6 cm
    # with them and 0.8 cm with the walls alone (a rack's box comes from the poses that built it
    # and its ends from the size prior, so it drifts with them and pulls along the aisle); on S2
    # the walls are always in view.
    localize_twin_boxes: bool = False
    localize_min_hits: int = 10
    localize_map_every_ticks: int = 10
    # Module 1 masks a robot whose newest frame is n ticks old with its radius grown by
    # n * dt * lv_max (capped at 0.5 m): it may have driven that far (an outage drops its frames,
    # not its motion). False: the radius alone, as before.
    mask_grow_stale: bool = True

    def __post_init__(self) -> None:
        """Every field in its range, else `EdgeConfigError` (a ValueError) naming the field: the one
        place the edge's settings are checked (`python -m edge` only parses its flags)."""
        try:
            keys.check_id("run id", self.run)
        except keys.KeyExprError as exc:
            raise EdgeConfigError(f"run: {exc}") from None
        if self.strategy not in STRATEGIES:
            raise EdgeConfigError(
                f"strategy: unknown AP strategy {self.strategy!r}; allowed: {list(STRATEGIES)}"
            )
        if self.strategy == "learned" and self.policy_path is None:
            raise EdgeConfigError(
                "strategy: learned needs a trained policy (its AP outputs); got policy_path None (--policy none)"
            )
        if self.policy_path is not None and not Path(self.policy_path).is_file():
            raise EdgeConfigError(f"policy_path {self.policy_path}: no such checkpoint file (--policy)")
        if self.detect_method not in DETECT_METHODS:
            raise EdgeConfigError(f"detect_method {self.detect_method!r}: allowed {list(DETECT_METHODS)}")
        if not (math.isfinite(self.tick_timeout_s) and self.tick_timeout_s > 0):
            raise EdgeConfigError(f"tick_timeout_s must be > 0 s (--tick-timeout), got {self.tick_timeout_s}")
        if not 0.0 <= self.trigger_tolerance <= 1.0:
            raise EdgeConfigError(
                f"trigger_tolerance must be in [0, 1] (Eq. 5), got {self.trigger_tolerance}"
            )
        at_least = {
            "trigger_budget_steps": 1,  # --retrain-steps
            "safety_budget_steps": 1,
            "twin_event_every": 1,
            "localize_min_hits": 1,
            "localize_map_every_ticks": 1,
            "trigger_cooldown_ticks": 0,
            "trigger_warmup_ticks": 0,
            "safety_retrain_cooldown_ticks": 0,
            "stall_retrain_ticks": 0,
            "hold_cooldown_ticks": 0,
        }
        optional = {"retrain_max_steps": 1, "retrain_hold_ticks": 0}  # None: not set
        for name, low in [*at_least.items(), *optional.items()]:
            value = getattr(self, name)
            if value is None and name in optional:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                flag = "--" + name.replace("_", "-")
                raise EdgeConfigError(f"{name} must be an integer >= {low} ({flag}), got {value!r}")


@dataclass
class RobotRecord:
    """One robot as the edge knows it (from its frames and its liveliness token)."""

    rid: str
    target: Point2D
    prev_cmd: DriveCommand = STOP
    pose: Pose2D | None = None  # newest odometry pose
    pose_tick: int = -1  # the tick of the frame that brought it
    dead: bool = False
    alive_seen: bool = False
    missed: int = 0  # consecutive lockstep deadlines missed
    last_safety_retrain_tick: int = -(10**9)
    progress_m: float = math.inf  # distance left to the target at the last progress (stall watch)
    progress_tick: int = -1  # the tick of that progress; -1: the watch starts at the next frame
    localizer: Localizer | None = None  # created at the robot's first frame in Module 1
    located: LocalizeResult | None = None  # the newest localization result
    located_tick: int = -1  # the tick of that result
    loc_counts: Counter = field(default_factory=Counter)  # localization statuses seen, counted
    scored: ScoredFrame | None = None  # the last frame whose step reward went out (edge.reward_report)


@dataclass
class StageTimes:
    """Wall seconds spent per stage over the run (benchmarks/bench_edge.py, fig12)."""

    gate_s: float = 0.0
    m1_s: float = 0.0
    m2_s: float = 0.0
    m3_s: float = 0.0
    loc_s: float = 0.0  # localization (before Module 1), also counted in m1_s
    loc_frames: int = 0
    ticks: int = 0
    frames: int = 0
    inferences: int = 0


@dataclass
class TickOutput:
    tick: int
    publish: list[tuple[str, _Msg]] = field(default_factory=list)
    served: list[str] = field(default_factory=list)  # robots a command was sent to


def default_policy_path(scenario: Scenario, repo: Path | None = None) -> Path | None:
    """The shipped policy: scenarios/policies/<scenario>.pt or <scenario>_best.pt, else S2's."""
    base = (repo or Path(__file__).resolve().parent.parent) / "scenarios" / "policies"
    for name in dict.fromkeys((scenario.name.lower(), "s2")):
        for p in (base / f"{name}.pt", base / f"{name}_best.pt"):
            if p.is_file():
                return p
    return None
