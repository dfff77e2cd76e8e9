"""The learned strategy's handover rule (edge.policy.HandoverRule): learned per-AP SNR offsets with
a hysteresis from the serving AP, in the pure rule, in the env's step and in the policy file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from edge.ddpg import CheckpointError
from edge.env import DarwinEnv, DarwinParallelEnv, EnvConfig
from edge.policy import HandoverRule, Policy, command_from_action
from edge.strategies import best_ap
from twin.scenario import Point2D, Pose2D, load_scenario

RULE = HandoverRule(offset_db=10.0, hysteresis_db=2.0, handover_weight=0.0)  # as a policy file records it


@pytest.fixture(scope="module")
def s2():
    return load_scenario("s2")


def test_the_rule_stays_below_the_margin_and_switches_above_it() -> None:
    snr = [15.0, 15.0]
    # AP 1's offset beats AP 0's by 10 x 0.19 = 1.9 dB < 2 dB: the robot stays on AP 0
    assert RULE.choose([0.0, 0.19], snr, 0, 10.0) == 0
    assert RULE.choose([-0.1, 0.09], snr, 0, 10.0) == 0
    # 2.1 dB > 2 dB: it moves, and from AP 1 the same outputs keep it there
    assert RULE.choose([0.0, 0.21], snr, 0, 10.0) == 1
    assert RULE.choose([0.0, 0.21], snr, 1, 10.0) == 1
    # the plain argmax of the same outputs flips on a 0.01 difference: the failure the rule removes
    assert int(np.argmax([0.0, 0.01])) == 1 and RULE.choose([0.0, 0.01], snr, 0, 10.0) == 0
    # the SNR counts: 3 dB stronger wins with equal outputs; an offset of -0.2 (-2 dB) holds it back
    assert RULE.choose([0.0, 0.0], [12.0, 15.0], 0, 10.0) == 1
    assert RULE.choose([0.0, -0.2], [12.0, 15.0], 0, 10.0) == 0


def test_an_ap_below_lambda_is_never_chosen_and_the_serving_one_is_kept() -> None:
    # AP 1 is preferred by 20 dB of offset but is below lambda = 10 dB: it cannot be associated
    assert RULE.choose([-1.0, 1.0], [12.0, 9.9], 0, 10.0) == 0
    assert RULE.choose([-1.0, 1.0], [12.0, 10.0], 0, 10.0) == 1
    # three APs: the best offset SNR among the audible ones
    assert RULE.choose([0.0, 1.0, 0.5], [11.0, 5.0, 14.0], 0, 10.0) == 2


def test_zero_outputs_without_hysteresis_are_best_snr() -> None:
    rng = np.random.default_rng(3)
    rule = HandoverRule(offset_db=10.0, hysteresis_db=0.0)
    for _ in range(500):
        snr = rng.uniform(0.0, 25.0, size=3).round(1)
        serving = int(rng.integers(3))
        if snr[serving] < 10.0:
            continue  # the edge decides only on a usable link: the serving AP is above lambda
        want = best_ap(snr)
        if np.sum(snr == snr[want]) > 1:
            continue  # a tie: the rule keeps the serving AP, argmax takes the first
        assert rule.choose([0.0, 0.0, 0.0], snr.tolist(), serving, 10.0) == want


def test_bad_rules_are_refused_in_one_line() -> None:
    with pytest.raises(ValueError, match="hysteresis_db must be a number in"):
        HandoverRule(hysteresis_db=-1.0)
    with pytest.raises(ValueError, match="offset_db"):
        HandoverRule(offset_db=float("nan"))
    with pytest.raises(ValueError, match="ap_rule"):
        DarwinEnv(load_scenario("s1"), config=EnvConfig(ap_rule={"offset_db": 10.0}))  # type: ignore[arg-type]


def test_command_from_action_reads_the_rule_only_for_learned_with_a_serving_ap() -> None:
    kw = dict(
        snr_db=np.array([15.0, 15.0]),
        ap_dist_m=np.array([1.0, 2.0]),
        laser_m=np.full(360, 3.5),
        lv_max_mps=0.22,
        av_max_radps=2.84,
        dt_s=0.1,
        outage_db=10.0,
    )
    a = np.array([0.0, 0.0, 0.0, 0.05])  # AP 1 ahead by 0.5 dB of offset
    assert command_from_action(a, strategy="learned", ap_rule=RULE, serving_ap=0, **kw).ap_index == 0
    assert command_from_action(a, strategy="learned", ap_rule=None, serving_ap=0, **kw).ap_index == 1
    assert command_from_action(a, strategy="learned", ap_rule=RULE, **kw).ap_index == 1  # no serving AP
    assert command_from_action(a, strategy="closest", ap_rule=RULE, serving_ap=1, **kw).ap_index == 0


def _expected_ap(env: DarwinParallelEnv, rid: str, action: np.ndarray) -> int | None:
    """What the rule gives from the robot's current link (None if the edge does not decide)."""
    r = env.robot(rid)
    if not r.link.usable:
        return None
    out = np.clip(action[2:], -1.0, 1.0).tolist()
    return env.ap_rule.choose(out, r.snr_list_db, r.link.assoc, env.outage_db)


def test_an_env_step_follows_the_rule_and_does_not_flip_on_small_margins(s2) -> None:
    env = DarwinParallelEnv(s2, robot_ids=["r0"], config=EnvConfig(strategy="learned", max_steps=400))
    assert env.ap_rule == HandoverRule().resolved(0.0)  # the default for learned, S2's weight
    rng = np.random.default_rng(7)
    env.reset(seed=7)
    decided = held_by_margin = 0
    for _ in range(300):
        if not env.agents:
            env.reset(seed=int(rng.integers(1000)))
        r = env.robot("r0")
        a = rng.uniform(-1.0, 1.0, size=4)
        # AP outputs within 0.15 of each other (1.5 dB < 2 dB): a plain argmax would follow them
        a[3] = a[2] + rng.uniform(-0.15, 0.15)
        want = _expected_ap(env, "r0", a)
        serving = r.link.assoc
        _, _, _, _, info = env.step({"r0": a})
        i = info["r0"]
        if i["decided"]:
            decided += 1
            assert i["assoc"] == want
            snr = i["snr_db"]
            if want == serving and int(np.argmax(a[2:])) != serving and abs(snr[0] - snr[1]) < 0.5:
                held_by_margin += 1
    assert decided > 100 and held_by_margin > 0


def test_the_legacy_argmax_flips_where_the_rule_holds(s1) -> None:
    start, target = Pose2D(-1.0, 0.0, 0.0), Point2D(1.5, 0.0)
    handovers = {}
    for name, rule in (("rule", HandoverRule()), ("argmax", None)):
        env = DarwinEnv(s1, config=EnvConfig(outage_db=-50.0, strategy="learned", ap_rule=rule))
        _, info = env.reset(seed=0, options={"start": start, "target": target})
        serving = info["assoc"]
        n = 0
        for k in range(20):
            a = np.array([0.0, 0.0, 0.0, 0.0])
            a[2 + (1 - serving)] = 0.02 * (1 + k % 2)  # the other AP ahead by a hair, every step
            _, _, _, _, info = env.step(a)
            n += int(info["handover"])
            serving = info["assoc"]
        handovers[name] = n
    # with equal-ish SNR the 0.2-0.4 dB offset never beats 2 dB; the argmax hands over on each
    # usable tick (the link blocks for 2 ticks after each switch)
    assert handovers["rule"] <= 1 and handovers["argmax"] >= 5


@pytest.fixture(scope="module")
def s1():
    return load_scenario("s1")


META = {"n_aps": 2, "lv_max_mps": 0.22, "av_max_radps": 2.84, "strategy": "learned"}


def test_the_policy_file_records_the_rule_and_old_files_use_the_argmax(tmp_path: Path) -> None:
    new = Policy.untrained({**META, "ap_rule": RULE.to_json()}, obs_dim=82, hidden=(8,), seed=1)
    new.save(tmp_path / "new.pt")
    assert Policy.load(tmp_path / "new.pt").ap_rule == RULE
    old = Policy.untrained(META, obs_dim=82, hidden=(8,), seed=1)  # meta from before the rule
    old.save(tmp_path / "old.pt")
    assert Policy.load(tmp_path / "old.pt").ap_rule is None
    bad = Policy.untrained(META, obs_dim=82, hidden=(8,), seed=1)
    bad.meta["ap_rule"] = {"offset_db": "x", "hysteresis_db": 2.0}
    bad.save(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=r"bad\.pt: checkpoint meta: .*offset_db"):
        Policy.load(tmp_path / "bad.pt")


def test_only_the_learned_strategy_trains_with_the_choice_weight(s1) -> None:
    assert (
        DarwinEnv(s1, config=EnvConfig(strategy="learned")).core.choice_weight == HandoverRule().choice_weight
    )
    assert DarwinEnv(s1, config=EnvConfig(strategy="learned", ap_rule=None)).core.choice_weight == 1.0
    assert DarwinEnv(s1, config=EnvConfig(strategy="best")).core.choice_weight == 1.0
    # a rule recorded before the weight existed trained at weight 1
    assert HandoverRule.from_meta({"ap_rule": {"offset_db": 10.0, "hysteresis_db": 2.0}}).choice_weight == 1.0


def test_only_the_learned_strategy_trains_with_the_outage_weight(s1) -> None:
    learned = DarwinEnv(s1, config=EnvConfig(strategy="learned")).core
    assert learned.outage_weight == HandoverRule().outage_weight > 0.0
    assert DarwinEnv(s1, config=EnvConfig(strategy="best")).core.outage_weight == 0.0
    assert DarwinEnv(s1, config=EnvConfig(strategy="learned", ap_rule=None)).core.outage_weight == 0.0
    # a rule recorded before the outage weight existed trained without one; a bad one is named
    rec = {"offset_db": 10.0, "hysteresis_db": 2.0, "choice_weight": 10.0}
    assert HandoverRule.from_meta({"ap_rule": rec}).outage_weight == 0.0
    resolved = HandoverRule().resolved(0.0)  # what an env records in a policy file
    assert HandoverRule.from_meta({"ap_rule": resolved.to_json()}) == resolved
    with pytest.raises(ValueError, match="outage_weight must be a number"):
        HandoverRule.from_meta({"ap_rule": {**rec, "outage_weight": -1.0}})


def test_only_the_learned_strategy_trains_with_the_handover_weight(s1) -> None:
    # none of its own by default: the floor's [reward] handover_weight (S1 0, S4 2)
    assert HandoverRule().handover_weight is None
    assert DarwinEnv(s1, config=EnvConfig(strategy="learned")).core.handover_weight == 0.0
    s4 = load_scenario("s4")
    assert s4.reward.handover_weight == 2.0
    core = DarwinEnv(s4, config=EnvConfig(strategy="learned")).core
    assert core.handover_weight == 2.0 and core.ap_rule.handover_weight == 2.0  # what a policy records
    off = HandoverRule(handover_weight=0.0)
    assert DarwinEnv(s4, config=EnvConfig(strategy="learned", ap_rule=off)).core.handover_weight == 0.0
    rule = HandoverRule(handover_weight=5.0)
    learned = DarwinEnv(s1, config=EnvConfig(strategy="learned", ap_rule=rule)).core
    assert learned.handover_weight == 5.0
    assert DarwinEnv(s1, config=EnvConfig(strategy="best", ap_rule=rule)).core.handover_weight == 0.0
    # a rule recorded before the handover weight existed trained without one; a bad one is named
    rec = {"offset_db": 10.0, "hysteresis_db": 2.0, "choice_weight": 10.0, "outage_weight": 2.0}
    assert HandoverRule.from_meta({"ap_rule": rec}).handover_weight == 0.0
    with pytest.raises(ValueError, match="handover_weight must be a number"):
        HandoverRule.from_meta({"ap_rule": {**rec, "handover_weight": float("nan")}})
