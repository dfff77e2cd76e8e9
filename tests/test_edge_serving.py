"""Module 3 serving: frames decoded, commands decided, held, withheld, and policies checked."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from edge.events import EdgeEvents
from edge.gate import GateResult
from edge.records import EdgeConfigError, EdgeSettings, RobotRecord, StageTimes
from edge.serving import Module3, check_policy, goto_target
from proto.messages import Command, float32_bin
from proto.samples import sample_uplink
from proto.stamp import Stamper
from twin.scenario import Point2D, load_scenario

RUN = "sv"


def make_module3(strategy: str = "best", **kw) -> tuple[Module3, dict[str, RobotRecord], list]:
    sc = load_scenario("s2")
    settings = EdgeSettings(run=RUN, scenario=sc, strategy=strategy, **kw)
    robots = {r.id: RobotRecord(r.id, r.target) for r in sc.robots}
    stops: list = []

    def on_stop(tick, r, lv, av):
        stops.append((tick, r.rid))
        return []

    st = Stamper(RUN, "edge", boot=1)
    m3 = Module3(settings, robots, EdgeEvents(RUN, st), st, StageTimes(), None, on_safety_stop=on_stop)
    return m3, robots, stops


def open_field(
    tick: int, rid: str = "r0", *, usable: bool = True, laser_n: int = 360, range_m: float = 3.5
) -> GateResult:
    """A passing frame; by default nothing within laser range (no safety stop)."""
    up = sample_uplink(Stamper(RUN, rid, boot=1), tick, rid)
    up = msgspec.structs.replace(
        up, laser=float32_bin(np.full(laser_n, range_m)), camera=float32_bin(np.full(1920, 100.0))
    )
    return GateResult(rid, tick, up, usable, "ap1", None, {"ap1": 30.0, "ap2": 10.0})


def test_goto_target_turns_toward_the_target_and_drives_only_when_facing_it():
    lv, av = goto_target(0.0, 0.0, 0.0, Point2D(2.0, 0.0), 0.22, 2.84)
    assert lv == pytest.approx(0.22) and av == pytest.approx(0.0)
    lv, av = goto_target(0.0, 0.0, 0.0, Point2D(-2.0, 0.0), 0.22, 2.84)
    assert lv == 0.0 and abs(av) == pytest.approx(min(1.5 * math.pi, 2.84))
    lv, _ = goto_target(0.0, 0.0, 0.0, Point2D(0.25, 0.0), 0.22, 2.84)
    assert lv == pytest.approx(0.11)  # slower inside 0.5 m


def test_a_strategy_or_policy_that_does_not_fit_is_refused_with_its_cause():
    sc = load_scenario("s2")
    with pytest.raises(EdgeConfigError, match="unknown AP strategy 'nearest'"):
        check_policy(EdgeSettings(run=RUN, scenario=sc, strategy="nearest"), None)
    with pytest.raises(EdgeConfigError, match="learned needs a trained policy"):
        check_policy(EdgeSettings(run=RUN, scenario=sc, strategy="learned"), None)
    check_policy(EdgeSettings(run=RUN, scenario=sc, strategy="closest"), None)


def test_frames_pass_with_their_arrays_and_pose_and_a_short_laser_is_an_error():
    m3, robots, _ = make_module3()
    pub, passing = m3.frames(5, [open_field(5, "r0"), open_field(5, "r0", laser_n=90)])
    assert len(passing) == 1 and passing[0][1].shape == (360,) and passing[0][1].dtype == np.float64
    assert robots["r0"].pose is not None and robots["r0"].pose_tick == 5
    assert [m.text for _, m in pub] == ["uplink r0 tick 5: laser has 90 rays, the edge needs 360"]
    assert m3.events.errors == {"bad_laser": 1}


def test_a_usable_downlink_gets_one_command_for_the_next_tick_carrying_the_chosen_ap():
    m3, robots, stops = make_module3()
    served: list[str] = []
    _, passing = m3.frames(0, [open_field(0)])
    pub, held = m3.decide(0, passing, served, hold=False)
    (cmd,) = [m for _, m in pub]  # the command is all: the chosen AP travels in it, nowhere else
    assert isinstance(cmd, Command)
    assert cmd.for_tick == 1 and cmd.ap_id == "ap1" and not cmd.stop and cmd.lv_mps > 0
    assert served == ["r0"] and not held and not stops and robots["r0"].prev_cmd.lv_mps == cmd.lv_mps


def test_holding_gives_zero_velocity_and_an_unusable_downlink_withholds_the_command():
    m3, robots, _ = make_module3()
    _, passing = m3.frames(0, [open_field(0)])
    pub, held = m3.decide(0, passing, [], hold=True)
    (cmd,) = [m for _, m in pub if isinstance(m, Command)]
    assert held and (cmd.lv_mps, cmd.av_radps) == (0.0, 0.0)
    before = robots["r0"].prev_cmd
    _, passing = m3.frames(1, [open_field(1, usable=False)])
    pub, held = m3.decide(1, passing, [], hold=True)
    assert pub == [] and held and robots["r0"].prev_cmd == before  # held, but nothing was sent


def test_an_obstacle_within_the_safety_distance_stops_the_robot_and_is_reported():
    m3, _, stops = make_module3()
    _, passing = m3.frames(3, [open_field(3, range_m=0.15)])  # a wall all around at 15 cm
    pub, _ = m3.decide(3, passing, [], hold=False)
    (cmd,) = [m for _, m in pub if isinstance(m, Command)]
    assert cmd.stop and cmd.lv_mps == 0.0 and stops == [(3, "r0")]


class _FixedLearnedPolicy:
    """A learned-strategy policy whose actor always says: full speed, AP1 -10 dB, AP2 +10 dB."""

    def __init__(self, ap_rule) -> None:
        self.ap_rule = ap_rule
        self.strategy = "learned"
        self.state_assoc = True  # trained with the serving AP in its state
        self.states: list[np.ndarray] = []

    def raw(self, x: np.ndarray) -> np.ndarray:
        self.states.extend(np.atleast_2d(x))
        return np.tile(np.array([1.0, 0.0, -1.0, 1.0]), (len(x), 1))


@pytest.mark.parametrize("with_rule, expected_ap", [(True, "ap1"), (False, "ap2")])
def test_the_live_edge_picks_the_ap_by_the_policy_s_handover_rule(with_rule, expected_ap):
    # Serving AP1 at 30 dB, AP2 at 10 dB (lambda 10 dB): the rule scores AP1 30 - 10 + 2 dB margin
    # = 22 against AP2 10 + 10 = 20 and stays; a file without a rule keeps the plain argmax (AP2).
    from edge.policy import HandoverRule

    m3, _, _ = make_module3(strategy="learned", policy_path=Path(__file__))  # the policy: a stand-in
    m3.policy = _FixedLearnedPolicy(HandoverRule() if with_rule else None)
    _, passing = m3.frames(0, [open_field(0)])
    pub, _ = m3.decide(0, passing, [], hold=False)
    (cmd,) = [m for _, m in pub if isinstance(m, Command)]
    assert cmd.ap_id == expected_ap
    # the state ends with the serving AP (the gate's ap1) one-hot, after the two SNR entries
    from edge.state import assoc_slice, state_size

    (state,) = m3.policy.states
    assert state.shape == (state_size(2, with_assoc=True),)
    assert state[assoc_slice(2)].tolist() == [1.0, 0.0]
