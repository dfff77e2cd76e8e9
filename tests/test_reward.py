"""Each reward term (Table 3, Eq. 6-10) against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from edge.reward import navigation_terms, reward_terms, snr_unit

FAR = np.ones(16)  # every pooled laser value at 3.5 m -> laser term 0


@pytest.mark.parametrize(
    ("prev_d", "d", "expected"),
    [(1.0, 0.9, 42.0), (1.0, 1.0, 0.0), (0.5, 0.6, -42.0), (2.0, 1.978, 9.24)],
)
def test_progress_is_420_times_distance_gain(prev_d: float, d: float, expected: float) -> None:
    t = navigation_terms(prev_d, d, False, 3.5, FAR, 0.22, 0.0)
    assert t["progress"] == pytest.approx(expected)


@pytest.mark.parametrize(
    ("min_laser_m", "expected"),
    [(0.1, -200.0), (0.1999, -200.0), (0.2, -80.0), (0.39, -80.0), (0.4, 0.0), (3.5, 0.0)],
)
def test_obstacle_term(min_laser_m: float, expected: float) -> None:
    assert navigation_terms(1, 1, False, min_laser_m, FAR, 0.22, 0.0)["obstacle"] == expected


@pytest.mark.parametrize(
    ("laser_unit", "expected"),
    [
        (np.ones(16), 0.0),
        (np.zeros(16), -16.0),
        (np.full(16, 0.5), -8.0),
        (np.r_[np.zeros(4), np.ones(12)], -4.0),
    ],
)
def test_laser_term_is_sum_minus_count(laser_unit: np.ndarray, expected: float) -> None:
    assert navigation_terms(1, 1, False, 3.5, laser_unit, 0.22, 0.0)["laser"] == pytest.approx(expected)


@pytest.mark.parametrize(
    ("lv", "av", "lin", "ang"),
    [
        (0.22, 0.0, 0.0, 0.0),
        (0.2, 0.0, -2.0, 0.0),
        (0.0, 0.0, -2.0, 0.0),
        (0.21, 0.8, 0.0, -1.0),
        (0.21, -0.8, 0.0, -1.0),
        (0.21, 0.79, 0.0, 0.0),
        (0.1, -2.84, -2.0, -1.0),
    ],
)
def test_speed_terms(lv: float, av: float, lin: float, ang: float) -> None:
    t = navigation_terms(1, 1, False, 3.5, FAR, lv, av)
    assert (t["linear"], t["angular"]) == (lin, ang)


def test_arrival() -> None:
    assert navigation_terms(1, 1, True, 3.5, FAR, 0.22, 0.0)["arrival"] == 100.0
    assert navigation_terms(1, 1, False, 3.5, FAR, 0.22, 0.0)["arrival"] == 0.0


# SNR 12.5 dB allocated, 18.75 dB max, omega 2, kappa 1
NETWORK_CASE = dict(
    prev_dist_m=1.0,
    dist_m=0.9,
    arrived=False,
    min_laser_m=0.3,
    laser_unit=np.full(16, 0.5),
    lv_mps=0.1,
    av_radps=1.0,
    assoc_snr_db=12.5,
    max_snr_db=18.75,
    omega=2.0,
    kappa=1.0,
)


def test_network_terms_and_total() -> None:
    # with a handover: Omega = 12.5/25 = 0.5, Phi = -1/2 * 18.75/25 = -0.375, network = 2 * 0.125 = 0.25
    kw = NETWORK_CASE
    t = reward_terms(**kw, handover=True)
    assert t.omega == pytest.approx(0.5)
    assert t.phi == pytest.approx(-0.375)
    assert t.network == pytest.approx(0.25)
    assert t.nav == pytest.approx(42.0 - 80.0 - 8.0 - 2.0 - 1.0)
    assert t.total == pytest.approx(t.nav + 0.25)
    assert t.phi_db == pytest.approx(-9.375)
    assert t.total_db == pytest.approx(t.nav + 2.0 * (12.5 - 9.375))
    no_ho = reward_terms(**kw, handover=False)
    assert no_ho.phi == 0.0 and no_ho.total == pytest.approx(t.nav + 2.0 * 0.5)


def test_snr_unit_clips() -> None:
    assert snr_unit(-5.0) == 0.0
    assert snr_unit(25.0) == pytest.approx(1.0)
    assert snr_unit(100.0) == pytest.approx(1.5)


@pytest.mark.parametrize("handover", [False, True])
@pytest.mark.parametrize("assoc_snr_db", [12.5, 18.75])
def test_the_choice_weight_scales_only_what_the_ap_choice_decides(
    handover: bool, assoc_snr_db: float
) -> None:
    """The learned strategy's weight (edge.policy.HandoverRule.choice_weight) on the SNR lost
    against the strongest AP (Phi keeps Eq. 10's weight); weight 1 is Eq. 6 as written."""
    kw = {**NETWORK_CASE, "assoc_snr_db": assoc_snr_db, "handover": handover}
    plain = reward_terms(**kw)
    assert reward_terms(**kw, choice_weight=1.0) == plain
    heavy = reward_terms(**kw, choice_weight=10.0)
    lost = (assoc_snr_db - 18.75) / 25.0
    assert heavy.network == pytest.approx(plain.network + 2.0 * 9.0 * lost)
    assert heavy.nav == plain.nav and heavy.phi == plain.phi and heavy.total_db == plain.total_db
    if assoc_snr_db == 18.75:  # on the strongest AP the weight changes nothing, switch or not
        assert heavy.total == plain.total


def test_the_outage_weight_is_a_penalty_per_step_in_outage_only() -> None:
    """The learned strategy's outage penalty (edge.policy.HandoverRule.outage_weight): outage_weight
    off the network term on a step whose allocated AP is in outage (Eq. 12), nothing otherwise; the
    paper-scale dB figure is Eq. 6's either way."""
    kw = {**NETWORK_CASE, "handover": False}
    plain = reward_terms(**kw)
    assert reward_terms(**kw, outage=True) == plain  # weight 0: Eq. 6
    assert reward_terms(**kw, outage=False, outage_weight=2.0) == plain
    hit = reward_terms(**kw, outage=True, outage_weight=2.0)
    assert hit.network == pytest.approx(plain.network - 2.0)
    assert hit.total == pytest.approx(plain.total - 2.0)
    assert hit.nav == plain.nav and hit.total_db == plain.total_db


def test_the_handover_weight_is_a_cost_per_handover_only() -> None:
    """The learned strategy's handover cost (edge.policy.HandoverRule.handover_weight): off the
    network term on a step whose AP differs from the previous step's, on top of Eq. 10's Phi;
    the paper-scale dB figure is Eq. 6's either way."""
    stay = {**NETWORK_CASE, "handover": False}
    switch = {**NETWORK_CASE, "handover": True}
    assert reward_terms(**stay, handover_weight=5.0) == reward_terms(**stay)
    plain = reward_terms(**switch)
    hit = reward_terms(**switch, handover_weight=5.0)
    assert plain.phi < 0.0 and hit.phi == plain.phi  # Phi stays Eq. 10's
    assert hit.network == pytest.approx(plain.network - 5.0)
    assert hit.nav == plain.nav and hit.total_db == plain.total_db
