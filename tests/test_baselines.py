"""`darwin experiment baselines`: the detour targets, the greedy controller, and a shipped policy
set beside greedy and the A* oracle on the same trials."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from edge.training import detour_trials, make_env, needs_detour
from scenarios.experiments import baselines
from scenarios.experiments.common import ArgError
from twin.scenario import Point2D, Pose2D, load_scenario


@pytest.fixture(scope="module")
def s2_core():
    return make_env(load_scenario("s2")).core


def test_a_detour_is_a_straight_line_within_the_planners_clearance_of_a_shelf(s2_core):
    # S2's shelf A stands at (-1.5, 1.0), 0.56 x 0.77 m
    origin = Pose2D(0.0, 0.0, 0.0)
    assert needs_detour(s2_core, origin, Point2D(-2.2, 1.1))  # through A
    assert not needs_detour(s2_core, origin, Point2D(2.0, 0.0))  # free floor
    # passing 0.2 m beside A's lower edge (y 0.615) is inside the 0.26 m clearance; 0.3 m is not
    assert needs_detour(s2_core, Pose2D(-2.0, 0.415, 0.0), Point2D(-1.0, 0.415))
    assert not needs_detour(s2_core, Pose2D(-2.0, 0.315, 0.0), Point2D(-1.0, 0.315))


def test_detour_trials_all_need_a_detour_and_are_drawn_by_seed(s2_core):
    trials = detour_trials(s2_core, 6, seed=3)
    assert len(trials) == 6
    for t in trials:
        (s,), (g,) = t["starts"].values(), t["targets"].values()
        assert needs_detour(s2_core, s, g)
        assert math.hypot(g.x_m - s.x_m, g.y_m - s.y_m) > 0.5
    again = detour_trials(s2_core, 6, seed=3)
    assert [t["targets"] for t in again] == [t["targets"] for t in trials]
    assert [t["targets"] for t in detour_trials(s2_core, 6, seed=4)] != [t["targets"] for t in trials]


def test_greedy_turns_towards_the_target_and_drives_only_when_facing_it():
    tgt = Point2D(1.0, 0.0)
    lv, av = baselines.greedy_command(0.0, 0.0, 0.0, tgt, 0.22, 2.84)
    assert lv == pytest.approx(0.22) and av == pytest.approx(0.0)
    lv, av = baselines.greedy_command(0.0, 0.0, math.pi / 2, tgt, 0.22, 2.84)  # target on the right
    assert lv == 0.0 and av == pytest.approx(-2.84)


def test_the_policy_plans_around_shelves_where_greedy_parks_at_the_safety_stop(tmp_path):
    out = tmp_path / "b.json"
    png = tmp_path / "b.png"
    assert baselines.main(["--quick", "--json", str(out), "--plot", str(png)]) == 0
    (res,) = json.loads(out.read_text())["results"]
    assert res["scenario"] == "S2" and png.stat().st_size > 1000
    assert (tmp_path / "b.txt").read_text().count("S2") == 6
    det, spread = res["detour"]["summary"], res["spread"]["summary"]
    assert det["trials"] == spread["trials"] == 3
    # greedy drives straight at the shelf: every detour trial ends in safety stops and a timeout
    assert det["greedy"]["success_rate"] == 0.0 and det["greedy"]["timeouts"] == 3
    assert det["greedy"]["safety_stops_per_trial"] > 100
    # A* plans around the shelf and arrives within 20 % of its own bound
    assert det["oracle"]["success_rate"] == 1.0 and det["oracle"]["steps_vs_bound"] < 1.2
    # the shipped S2 policy (TD3, RL from scratch) finds the detours too
    assert det["policy"]["success_rate"] == 1.0 and det["policy"]["collisions"] == 0
    # the spread targets are darwin eval's, trial for trial
    first = res["spread"]["trials"][0]["target"]
    from edge.training import eval_targets

    core = make_env(load_scenario("s2")).core
    want = eval_targets(core, 1, 1000)[0]["targets"]["r0"]
    assert np.allclose(first, [want.x_m, want.y_m])


def test_bad_requests_name_their_cause(tmp_path):
    with pytest.raises(ArgError, match="one scenario"):
        baselines.main(["--scenarios", "s1", "s2", "--policy", "x.pt"])
    with pytest.raises(ArgError, match="no policy file"):
        baselines.main(["--scenarios", "s2", "--policy", str(tmp_path / "missing.pt")])
    with pytest.raises(ArgError, match="--trials"):
        baselines.main(["--trials", "0"])


def test_a_floor_without_shelves_reports_no_detour_set():
    row = {
        "scenario": "S1",
        "spread": {"summary": {"trials": 0}},
        "detour": {"summary": baselines.summarise([])},
    }
    assert row["detour"]["summary"] == {"trials": 0}
    assert "no pair needs one" in baselines.table([row])


def test_darwin_eval_takes_the_detour_set_and_refuses_it_on_a_floor_without_shelves(tmp_path, capsys):
    from scenarios import cmd_eval
    from twin.scenario import SHIPPED_DIR

    out = tmp_path / "e.json"
    pol = str(SHIPPED_DIR / "policies" / "s2.pt")
    argv = ["--scenario", "s2", "--policy", pol, "--trials", "2", "--targets", "detour", "--json", str(out)]
    assert cmd_eval.main(argv) == 0
    res = json.loads(out.read_text())
    assert res["config"]["targets"] == "detour" and res["summary"]["trials"] == 2
    assert cmd_eval.main(["--scenario", "s1", "--policy", pol, "--trials", "2", "--targets", "detour"]) == 2
    assert "no start / target pair needs a detour on S1" in capsys.readouterr().err
