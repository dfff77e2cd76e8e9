"""Link rules (twin/link.py): outage (Eq. 12) and handover delay, tick by tick."""

from __future__ import annotations

import numpy as np
import pytest

from twin.link import LinkTracker, RoamRule, handover_ticks, in_outage, roam_ticks
from twin.scenario import ApSpec

LAMBDA_DB = 10.0


def _aps(delay1_s: float = 0.2, delay2_s: float = 0.2, delay3_s: float = 0.2) -> tuple[ApSpec, ...]:
    return (
        ApSpec("ap1", -2.5, 0.0, 2.2, handover_delay_s=delay1_s),
        ApSpec("ap2", 2.5, 0.0, 2.5, handover_delay_s=delay2_s),
        ApSpec("ap3", 0.0, 1.5, 2.5, handover_delay_s=delay3_s),
    )


@pytest.mark.parametrize(
    ("delay_s", "dt_s", "ticks"),
    [
        (0.2, 0.1, 2),
        (0.25, 0.1, 3),
        (0.3, 0.1, 3),
        (0.0, 0.1, 0),
        (0.05, 0.1, 1),
        (0.1, 0.1, 1),
        (0.42, 0.05, 9),
    ],
)
def test_handover_ticks_is_ceil_robust_to_float_noise(delay_s: float, dt_s: float, ticks: int) -> None:
    assert handover_ticks(delay_s, dt_s) == ticks


def test_outage_is_strictly_below_lambda() -> None:
    assert in_outage(9.99, LAMBDA_DB)
    assert not in_outage(10.0, LAMBDA_DB)
    assert not in_outage(25.0, LAMBDA_DB)


# Each row: tick, SNR of (ap1, ap2, ap3), association passed on that tick ->
#           expected (outage, in_handover, until_tick, handover, usable).
# Delays: ap1 0.2 s (2 ticks), ap2 0.3 s (3 ticks), ap3 0 s; dt = 0.1 s.
TABLE = [
    # start on ap1: no handover on the first tick
    (0, (20, 5, 5), 0, (False, False, 0, False, True)),
    (1, (20, 5, 5), 0, (False, False, 1, False, True)),
    # ap1 fades below lambda: outage, still associated
    (2, (9, 5, 5), 0, (True, False, 2, False, False)),
    (3, (10, 15, 5), 0, (False, False, 3, False, True)),
    # switch to ap2 (3 ticks): unusable on 4, 5, 6; usable again at 7
    (4, (10, 15, 5), 1, (False, True, 7, True, False)),
    (5, (10, 15, 5), 1, (False, True, 7, False, False)),
    (6, (10, 15, 5), 1, (False, True, 7, False, False)),
    (7, (10, 15, 5), 1, (False, False, 7, False, True)),
    # outage of the new AP is reported during a handover too
    (8, (10, 15, 5), 0, (False, True, 10, True, False)),  # back to ap1 (2 ticks): 8, 9 blocked
    (9, (5, 15, 5), 0, (True, True, 10, False, False)),
    (10, (5, 15, 5), 0, (True, False, 10, False, False)),  # handover over, still in outage
    (11, (12, 15, 5), 0, (False, False, 11, False, True)),
    # a switch during a handover restarts the block with the new AP's delay
    (12, (12, 15, 5), 1, (False, True, 15, True, False)),
    (13, (12, 15, 5), 0, (False, True, 15, True, False)),  # ap1 again: 13 + 2 = 15
    (14, (12, 15, 5), 0, (False, True, 15, False, False)),
    (15, (12, 15, 5), 0, (False, False, 15, False, True)),
    # a zero-delay AP: the switch is counted but costs nothing
    (16, (12, 15, 30), 2, (False, False, 16, True, True)),
    # skipped ticks: the block is counted in ticks, not in calls
    (17, (12, 15, 30), 1, (False, True, 20, True, False)),
    (21, (12, 15, 30), 1, (False, False, 21, False, True)),
]


def test_link_state_machine_tick_by_tick() -> None:
    aps = _aps(delay1_s=0.2, delay2_s=0.3, delay3_s=0.0)
    tracker = LinkTracker(aps, dt_s=0.1, outage_db=LAMBDA_DB)
    for tick, snr, assoc, expected in TABLE:
        status = tracker.step(tick, np.array(snr, dtype=float), assoc)
        got = (status.outage, status.in_handover, status.until_tick, status.handover, status.usable)
        assert got == expected, f"tick {tick}: got {got}, expected {expected}"
        assert status.tick == tick and status.assoc == assoc
        assert status.assoc_snr_db == snr[assoc]
        np.testing.assert_array_equal(status.snr_db, snr)


def test_initial_assoc_makes_the_first_different_choice_a_handover() -> None:
    tracker = LinkTracker(_aps(), dt_s=0.1, outage_db=LAMBDA_DB, initial_assoc=0)
    status = tracker.step(0, np.array([20.0, 20.0, 20.0]), 1)
    assert status.handover and status.in_handover and status.until_tick == 2
    tracker.reset()
    status = tracker.step(0, np.array([20.0, 20.0, 20.0]), 1)
    assert not status.handover and status.usable


def test_status_does_not_alias_the_callers_array() -> None:
    tracker = LinkTracker(_aps(), dt_s=0.1, outage_db=LAMBDA_DB)
    snr = np.array([20.0, 5.0, 5.0])
    status = tracker.step(0, snr, 0)
    snr[0] = 0.0
    assert status.snr_db[0] == 20.0 and not status.outage
    with pytest.raises(ValueError):
        status.snr_db[0] = 1.0


@pytest.mark.parametrize(
    ("tick", "snr", "assoc"),
    [
        (0, (1.0, 2.0, 3.0), 0),
        (1, (1.0, 2.0), 0),
        (1, (1.0, 2.0, 3.0), 3),
        (1, (1.0, 2.0, 3.0), -1),
        (1, (1.0, 2.0, 3.0), True),
    ],
)
def test_bad_steps_are_rejected(tick: int, snr: tuple[float, ...], assoc: int) -> None:
    tracker = LinkTracker(_aps(), dt_s=0.1, outage_db=LAMBDA_DB)
    tracker.step(0, np.array([20.0, 20.0, 20.0]), 0)
    with pytest.raises(ValueError):
        tracker.step(tick, np.array(snr), assoc)


def test_default_delay_gives_two_ticks_at_the_default_period() -> None:
    # ApSpec default 0.2 s (Mishra et al. 2003) at dt = 0.1 s (TurtleBot3 DDPG period)
    tracker = LinkTracker((ApSpec("a", 0, 0, 2), ApSpec("b", 1, 0, 2)), dt_s=0.1, outage_db=LAMBDA_DB)
    assert tracker.handover_ticks(1) == 2
    snr = np.array([20.0, 20.0])
    tracker.step(0, snr, 0)
    usable = [tracker.step(t, snr, 1).usable for t in range(1, 5)]
    assert usable == [False, False, True, True]


# -- client-side roaming (RoamRule) -----------------------------------------------------------


@pytest.mark.parametrize(
    ("roam_after_s", "dt_s", "ticks"), [(1.0, 0.1, 10), (0.0, 0.1, 0), (0.05, 0.1, 1), (0.3, 0.1, 3)]
)
def test_roam_ticks_is_ceil_and_zero_is_off(roam_after_s: float, dt_s: float, ticks: int) -> None:
    assert roam_ticks(roam_after_s, dt_s) == ticks


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_roam_ticks_rejects_bad_delays(bad: float) -> None:
    with pytest.raises(ValueError, match="roam_after_s"):
        roam_ticks(bad, 0.1)


def test_roam_rule_tick_by_tick() -> None:
    """Three outage ticks on AP0 with roam_after_ticks = 3 -> roam to the strongest AP (AP2)."""
    rule = RoamRule(3, LAMBDA_DB)
    assert rule.observe(0, [9.0, 12.0, 15.0]) is None  # outage 1
    assert rule.observe(0, [12.0, 12.0, 15.0]) is None  # a good tick restarts the count
    assert rule.observe(0, [9.0, 12.0, 15.0]) is None  # 1
    assert rule.observe(0, [9.0, 12.0, 15.0]) is None  # 2
    assert rule.observe(0, [9.0, 14.0, 11.0]) == 1  # 3: the strongest of *this* tick
    # the radio is on AP1 now: the count starts again there
    assert rule.observe(1, [9.0, 9.5, 9.9]) is None and rule.outage_ticks == 1


def test_roam_rule_stays_while_every_ap_is_in_outage_and_keeps_counting() -> None:
    rule = RoamRule(2, LAMBDA_DB)
    assert rule.observe(0, [5.0, 9.0]) is None
    assert rule.observe(0, [5.0, 9.9]) is None  # count 2, but AP1 is in outage too: stay
    assert rule.observe(0, [5.0, 9.0]) is None and rule.outage_ticks == 3
    assert rule.observe(0, [5.0, 10.0]) == 1  # lambda itself is not outage (Eq. 12: SNR < lambda)


def test_roam_rule_off_never_roams() -> None:
    rule = RoamRule(0, LAMBDA_DB)
    assert not rule.enabled
    assert all(rule.observe(0, [-50.0, 40.0]) is None for _ in range(100))


def test_roam_rule_from_scenario_and_bad_arguments() -> None:
    from twin.scenario import load_scenario

    rule = RoamRule.for_scenario(load_scenario("s2"))
    assert rule.roam_after_ticks == 10 and rule.outage_db == 10.0
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="roam_after_ticks"):
            RoamRule(bad, LAMBDA_DB)
