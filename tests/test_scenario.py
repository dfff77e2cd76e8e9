"""Scenario files: every shipped file passes `darwin scenario check`; broken files give clear lines."""

from __future__ import annotations

import pytest

from scenarios.cmd_scenario import main as scenario_main
from twin.scenario import ScenarioError, load_scenario, parse_scenario, shipped_scenarios

MINIMAL = """
[scenario]
name = "t"
[map]
x_min_m = -2.5
x_max_m = 2.5
y_min_m = -1.5
y_max_m = 1.5
[[aps]]
id = "ap1"
x_m = -2.5
y_m = 0.0
height_m = 2.2
[[robots]]
id = "r0"
start = { x_m = 0.0, y_m = 0.0 }
target = { x_m = 2.0, y_m = 0.0 }
"""


def test_shipped_scenarios_pass_check(capsys):
    names = shipped_scenarios()
    assert {"s1", "s2", "s3", "s4", "warehouse"} <= set(names)
    assert scenario_main(["check", *names]) == 0
    out = capsys.readouterr().out
    assert out.count(": OK") == len(names)


def test_paper_testbed_geometry():
    """Sec. 5.1 facts the scenarios must keep: floor, APs, obstacle sizes and the one-face view of D."""
    s2 = load_scenario("s2")
    assert (s2.map.x_min_m, s2.map.x_max_m, s2.map.y_min_m, s2.map.y_max_m) == (-2.5, 2.5, -1.5, 1.5)
    assert [a.height_m for a in s2.aps] == [2.2, 2.5]
    assert [a.freq_ghz for a in s2.aps] == [5.0, 5.01]
    assert all(a.bandwidth_mhz == 10 for a in s2.aps)
    assert s2.robots[0].start.x_m == 0 and s2.robots[0].start.y_m == 0
    by_id = {b.id: b for b in s2.obstacles}
    a, d = by_id["A"], by_id["D"]
    assert a.cx_m < 0 < a.cy_m and d.cy_m < 0 < d.cx_m  # quadrants 2 and 4
    assert (a.cx_m, a.cy_m) == (-d.cx_m, -d.cy_m)  # symmetric
    assert (d.w_m, d.h_m, d.height_m) == (0.56, 0.77, 0.88)
    # A robot at (0.75, -1.25) is within D's y-extent and west of it: only the west face is visible.
    assert d.y_min_m < -1.25 < d.y_max_m and 0.75 < d.x_min_m
    assert {b.id for b in load_scenario("s1").obstacles} == set()
    assert {b.id for b in load_scenario("s3").obstacles} == {"A", "B"}
    assert {b.id for b in load_scenario("s4").obstacles} == {"C", "D"}
    # S3 blocks AP1 (west): both shelves in the west half; S4 blocks AP2 (east).
    assert all(b.cx_m < 0 for b in load_scenario("s3").obstacles)
    assert all(b.cx_m > 0 for b in load_scenario("s4").obstacles)


def test_minimal_file_gets_paper_defaults():
    s = parse_scenario(MINIMAL)
    assert s.dt_s == 0.1 and s.max_steps == 2000
    assert s.robot_model.radius_m == 0.105 and s.robot_model.lv_max_mps == 0.22
    assert s.rf.outage_db == 10.0 and s.reward.omega == 1.0 and s.ap_strategy == "best"
    assert s.rf.roam_after_s == 1.0  # client-side roaming after 10 ticks of outage (twin.link.RoamRule)


def test_roam_after_s_parses_and_zero_turns_roaming_off():
    s = parse_scenario(MINIMAL.replace("[scenario]", "[rf]\nroam_after_s = 0\n[scenario]", 1))
    assert s.rf.roam_after_s == 0.0
    s = parse_scenario(MINIMAL.replace("[scenario]", "[rf]\nroam_after_s = 2.5\n[scenario]", 1))
    assert s.rf.roam_after_s == 2.5


BROKEN = [
    ("map.x_max_m", "x_max_m = 2.5", "x_max_m = -3.0", "must be greater than map.x_min_m"),
    (
        "scenario.dt_s",
        '[scenario]\nname = "t"',
        '[scenario]\nname = "t"\ndt_s = 0.0',
        "allowed range [0.001, 1.0]",
    ),
    ("scenario.dt_s", '[scenario]\nname = "t"', '[scenario]\nname = "t"\ndt_s = true', "expected a number"),
    ("scenario.seed", '[scenario]\nname = "t"', '[scenario]\nname = "t"\nseed = -1', "expected an integer"),
    ("aps[0].height_m", "height_m = 2.2", "height_m = nan", "allowed range"),
    (
        "aps[0].x_m",
        "x_m = -2.5\ny_m = 0.0\nheight_m",
        "x_m = -9.0\ny_m = 0.0\nheight_m",
        "allowed range [-2.5, 2.5]",
    ),
    ("aps[0].colour", 'id = "ap1"', 'id = "ap1"\ncolour = "red"', "unknown key"),
    ("tyop", '[scenario]\nname = "t"', 'tyop = 1\n[scenario]\nname = "t"', "unknown key"),
    ("robots[0].target", "target = { x_m = 2.0", "target = { x_m = 2.45", "closer than the robot radius"),
    (
        "network.ap_strategy",
        "[scenario]",
        '[network]\nap_strategy = "nearest"\n[scenario]',
        "allowed ['closest', 'best', 'learned']",
    ),
    ("rf.outage_db", "[scenario]", "[rf]\noutage_db = 1000\n[scenario]", "allowed range [-50.0, 100.0]"),
    (
        "reward.handover_weight",
        "[scenario]",
        "[reward]\nhandover_weight = -2\n[scenario]",
        "allowed range [0.0, 100.0]",
    ),
    ("rf.roam_after_s", "[scenario]", "[rf]\nroam_after_s = -1\n[scenario]", "allowed range [0.0, 3600.0]"),
    ("rf.roam_after_s", "[scenario]", '[rf]\nroam_after_s = "1s"\n[scenario]', "expected a number"),
    ("robot.lv_max_mps", "[scenario]", "[robot]\nlv_max_mps = -1\n[scenario]", "allowed range"),
    (
        "obstacles[0]",
        "[scenario]",
        '[[obstacles]]\nid = "A"\ncx_m = 2.4\ncy_m = 0.0\nw_m = 0.56\nh_m = 0.77\n[scenario]',
        "reaches outside the map",
    ),
    (
        "robots[0].start",
        "[scenario]",
        '[[obstacles]]\nid = "A"\ncx_m = 0.1\ncy_m = 0.0\nw_m = 0.56\nh_m = 0.77\n[scenario]',
        "overlaps obstacle 'A'",
    ),
    (
        "aps",
        "[[robots]]",
        '[[aps]]\nid = "ap1"\nx_m = 0.0\ny_m = 0.0\nheight_m = 1.0\n[[robots]]',
        "duplicate id 'ap1'",
    ),
    ("<toml>", "[scenario]", "[scenario", "not valid toml"),
]


@pytest.mark.parametrize("key,old,new,expected", BROKEN, ids=[f"{b[0]}:{b[3]}" for b in BROKEN])
def test_broken_files_name_file_key_and_range(tmp_path, capsys, key, old, new, expected):
    assert old in MINIMAL
    path = tmp_path / "broken.toml"
    path.write_text(MINIMAL.replace(old, new, 1))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    line = next((p for p in info.value.problems if expected.lower() in p.lower()), None)
    assert line is not None, info.value.problems
    assert line.startswith(f"{path}: ")
    if key != "<toml>":
        assert f": {key}: " in line or f": {key}." in line or f": {key}" in line
    # The CLI prints one line per problem on stderr and exits 2.
    assert scenario_main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == info.value.problems


def test_every_problem_is_reported_not_just_the_first(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text(
        MINIMAL.replace("height_m = 2.2", "height_m = -1").replace('name = "t"', 'name = "t"\ndt_s = 5')
    )
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert len(info.value.problems) == 2


def test_missing_file_and_unknown_name(capsys):
    assert scenario_main(["check", "no_such_scenario"]) == 2
    assert "no such scenario file" in capsys.readouterr().err


def test_with_robot_count_places_extra_robots_on_free_floor_deterministically():
    from twin.scenario import with_robot_count

    sc = load_scenario("s1")
    four = with_robot_count(sc, 4)
    assert [r.id for r in four.robots] == ["r0", "r1", "r2", "r3"]
    assert four.robots[0] == sc.robots[0]
    assert with_robot_count(sc, 4) == four  # same seed, same robots in every process
    for r in four.robots[1:]:
        for p in (r.start, r.target):
            assert sc.map.contains(p.x_m, p.y_m, margin_m=0.3)
            for b in sc.obstacles:
                dx = max(b.x_min_m - p.x_m, 0.0, p.x_m - b.x_max_m)
                dy = max(b.y_min_m - p.y_m, 0.0, p.y_m - b.y_max_m)
                assert (dx * dx + dy * dy) ** 0.5 >= 0.35
    assert with_robot_count(sc, 1).robots == sc.robots[:1]
    with pytest.raises(ValueError, match="at least 1"):
        with_robot_count(sc, 0)
