"""IoU (Eq. 13), similarity S (Eq. 5) and the Module 2 trigger."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from twin.scenario import Box
from twin.similarity import (
    Trigger,
    box_array,
    compare,
    intersection_area_m2,
    iou,
    iou_matrix,
    similarity,
)


def B(oid: str, cx: float, cy: float, w: float = 0.56, h: float = 0.77) -> Box:
    return Box(oid, cx, cy, w, h)


def test_iou_by_hand():
    a = Box("a", 0.0, 0.0, 2.0, 2.0)
    assert iou(a, a) == 1.0
    assert iou(a, Box("b", 1.0, 0.0, 2.0, 2.0)) == pytest.approx(2.0 / 6.0)  # half overlap
    assert iou(a, Box("c", 0.0, 0.0, 1.0, 1.0)) == pytest.approx(0.25)  # contained
    assert iou(a, Box("d", 2.0, 0.0, 2.0, 2.0)) == 0.0  # touching edges
    assert iou(a, Box("e", 5.0, 5.0, 1.0, 1.0)) == 0.0
    assert iou(a, Box("f", 1.0, 1.0, 2.0, 2.0)) == pytest.approx(1.0 / 7.0)  # corner overlap


def test_iou_degenerate_boxes_are_defined():
    slim = Box("s", 1.22, -1.0, 0.0, 0.77)  # the paper's one-face box
    assert iou(slim, B("D", 1.5, -1.0)) == 0.0
    assert iou(slim, slim) == 1.0


boxes = st.builds(
    lambda cx, cy, w, h: Box("x", cx, cy, w, h),
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(0.01, 2),
    st.floats(0.01, 2),
)


@given(boxes, boxes)
def test_iou_properties(a: Box, b: Box):
    v = iou(a, b)
    assert 0.0 <= v <= 1.0 + 1e-12
    assert v == pytest.approx(iou(b, a))
    assert iou_matrix(box_array([a]), box_array([b]))[0, 0] == pytest.approx(v, abs=1e-12)
    assert intersection_area_m2(a, b) <= min(a.w_m * a.h_m, b.w_m * b.h_m) + 1e-12


def test_iou_matrix_matches_scalar():
    rng = np.random.default_rng(3)
    a = [Box(str(i), *rng.uniform(-1, 1, 2), *rng.uniform(0.1, 1, 2)) for i in range(7)]
    b = [Box(str(i), *rng.uniform(-1, 1, 2), *rng.uniform(0.1, 1, 2)) for i in range(5)]
    m = iou_matrix(box_array(a), box_array(b))
    assert m.shape == (7, 5)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            assert m[i, j] == pytest.approx(iou(x, y))


def test_similarity_identical_and_empty():
    d = [B("A", -1.5, 1.0), B("D", 1.5, -1.0)]
    for form in ("mean", "pooled"):
        assert similarity(d, d, form) == 1.0
        assert similarity([], [], form) == 1.0
    assert similarity(d, d, "literal") == pytest.approx(0.5)  # the typographic reading: 1/O


def test_similarity_vanished_and_appeared():
    a, d = B("A", -1.5, 1.0), B("D", 1.5, -1.0, 1.0, 1.0)
    # D vanished: zero intersection, its area in the union; O = 2.
    assert similarity([a, d], [a]) == pytest.approx(0.5)
    area_a, area_d = a.w_m * a.h_m, d.w_m * d.h_m
    assert similarity([a, d], [a], "pooled") == pytest.approx(area_a / (area_a + area_d))
    # D appeared: the same, seen the other way round.
    assert similarity([a], [a, d]) == pytest.approx(0.5)
    kinds = {c.id: c.kind for c in compare([a], [a, d])}
    assert kinds == {"A": "kept", "D": "appeared"}
    assert similarity([], [a]) == 0.0
    assert similarity([a], []) == 0.0


def test_similarity_moved():
    a0, a1 = B("A", -1.5, 1.0), B("A", -1.5 + 0.2, 1.0)
    inter = (0.56 - 0.2) * 0.77
    expect = inter / (2 * 0.56 * 0.77 - inter)
    assert similarity([a0], [a1]) == pytest.approx(expect)
    assert similarity([a0, B("D", 1.5, -1.0)], [a1, B("D", 1.5, -1.0)]) == pytest.approx((expect + 1) / 2)


def test_similarity_rejects_duplicate_ids_and_unknown_form():
    with pytest.raises(ValueError, match="unique"):
        similarity([B("A", 0, 0), B("A", 1, 1)], [])
    with pytest.raises(ValueError, match="form"):
        similarity([B("A", 0, 0)], [B("A", 0, 0)], "typo")  # type: ignore[arg-type]


def test_trigger_static_scene_never_fires():
    tr = Trigger(0.9)
    d = [B("A", -1.5, 1.0), B("D", 1.5, -1.0)]
    assert all(tr.step(t, d) is None for t in range(100))


def test_trigger_catches_move_and_reports_it():
    tr = Trigger(0.9)
    d = [B("A", -1.5, 1.0), B("D", 1.5, -1.0)]
    tr.step(0, d)
    ev = tr.step(1, [B("A", -1.5, 1.0), B("D", 1.5, -1.0 + 0.3)])
    assert ev is not None
    assert ev.tick == 1 and ev.moved == ("D",) and ev.appeared == () and ev.vanished == ()
    assert ev.similarity < 0.9
    assert ev.similarity == pytest.approx(min(ev.s_previous, ev.s_reference))


def test_trigger_appear_and_vanish():
    tr = Trigger(0.9)
    a, d = B("A", -1.5, 1.0), B("D", 1.5, -1.0)
    tr.step(0, [a])
    ev = tr.step(1, [a, d])
    assert ev is not None and ev.appeared == ("D",)
    ev = tr.step(2, [a])
    assert ev is not None and ev.vanished == ("D",)


def test_trigger_slow_drift_cannot_escape():
    """1 cm per tick: consecutive S stays near 1, but the reference comparison fires."""
    tol = 0.9
    tr = Trigger(tol)
    fired = []
    for t in range(60):
        ev = tr.step(t, [B("A", -1.5, 1.0), B("D", 1.5 - 0.01 * t, -1.0)])
        if ev is not None:
            fired.append(ev)
    assert fired, "a 60 cm drift went unnoticed"
    first = fired[0]
    assert first.against == "reference" and first.moved == ("D",)
    assert first.s_previous > tol  # the paper's consecutive comparison alone would have missed it
    # After firing, the reference is D_t: the drift restarts from there.
    assert all(b.tick - a.tick > 5 for a, b in zip(fired, fired[1:], strict=False))
    # The consecutive-only trigger (reference rebased every tick) misses the whole drift.
    tr2 = Trigger(tol)
    misses = 0
    for t in range(60):
        inst = [B("A", -1.5, 1.0), B("D", 1.5 - 0.01 * t, -1.0)]
        misses += tr2.step(t, inst) is None
        tr2.rebase(inst)
    assert misses == 60


def test_trigger_rebase_and_cooldown():
    a0, a1 = [B("A", 0.0, 0.0)], [B("A", 0.4, 0.0)]
    tr = Trigger(0.9, reference=a0)
    assert tr.step(0, a1) is not None
    assert tr.step(1, a1) is None  # the update trained on a1
    tr.rebase(a0)
    assert tr.step(2, a1) is not None
    tr = Trigger(0.9, cooldown_ticks=3)
    tr.step(0, a0)
    assert tr.step(1, a1) is not None
    assert [tr.step(t, a0 if t % 2 else a1) for t in range(2, 5)] == [None, None, None]
    assert tr.step(5, a0 if 5 % 2 else a1) is not None


def test_a_move_folded_in_over_several_ticks_fires_once_with_follow_in_cooldown():
    # the tracker moves a track half the remaining way each tick (gain 0.5): a 0.4 m move shows
    # as 0.2, 0.3, 0.35, ... m; the first step fires, the rest must not fire again
    steps = [0.0] * 3 + [0.4 * (1 - 0.5**k) for k in range(1, 20)]

    def firings(follow: bool) -> list[int]:
        tr = Trigger(cooldown_ticks=10, follow_in_cooldown=follow)
        return [t for t, x in enumerate(steps) if tr.step(t, [B("A", x, 0.0)]) is not None]

    assert firings(True) == [3]
    assert firings(False) == [3, 14]  # the rest of the move, after the cooldown (as before)
    # a move whose new box is a new track: it appears, the old track vanishes two ticks later
    tr = Trigger(cooldown_ticks=10, follow_in_cooldown=True)
    far = [B("C", 3.0, 0.0)]
    seq = [[B("A", 0.0, 0.0)]] * 3 + [[B("A", 0.0, 0.0), B("N", 0.7, 0.0)]] * 2 + [[B("N", 0.7, 0.0)]] * 3
    assert [t for t, inst in enumerate(seq) if tr.step(t, inst + far) is not None] == [3]
    # ... while a change elsewhere during that cooldown still fires at once
    assert tr.step(8, [B("N", 0.7, 0.0), B("C", 3.4, 0.0)]) is not None
    tr.end_cooldown()
    assert tr.quiet_until_tick is None


def test_trigger_validates_tolerance():
    for bad in (-0.1, 1.1, math.nan):
        with pytest.raises(ValueError):
            Trigger(bad)


def test_per_obstacle_guard_catches_one_move_among_many():
    """S is a mean over O: with 40 shelves one 20 cm move barely moves it; the guard still fires."""
    shelves = [B(f"S{i}", -2.0 + 0.7 * (i % 8), -1.2 + 0.6 * (i // 8)) for i in range(40)]
    moved = [B(s.id, s.cx_m + 0.2, s.cy_m) if s.id == "S7" else s for s in shelves]
    s = similarity(shelves, moved)
    assert s > 0.98  # (39 + IoU 0.47) / 40
    plain = Trigger(0.86, reference=shelves, per_obstacle_iou=None)
    assert plain.step(1, moved) is None
    guarded = Trigger(0.86, reference=shelves, per_obstacle_iou=0.75)
    ev = guarded.step(1, moved)
    assert ev is not None and ev.moved == ("S7",) and ev.against == "reference"
    assert guarded.last_worst_iou == pytest.approx((0.56 - 0.2) / (0.56 + 0.2))
    with pytest.raises(ValueError, match="per_obstacle_iou"):
        Trigger(per_obstacle_iou=1.5)


def test_trigger_update_takes_a_twin_instance():
    from twin.detect import Detection
    from twin.twin_instance import TwinInstance, update

    d = Detection(1.5, -1.0, 0.56, 0.77, "laser", "improved", 1.0, 10)
    inst = update(update(TwinInstance(), [d], 0), [d], 1)
    tr = Trigger()
    assert tr.update(inst) is None and tr.reference == inst.confirmed()
    far = Detection(1.5, -0.6, 0.56, 0.77, "laser", "improved", 1.0, 10)
    inst = update(inst, [far], 2)
    ev = tr.update(inst)
    assert ev is not None and ev.tick == 2 and ev.moved == (inst.confirmed()[0].id,)


def test_settle_ticks_absorb_the_twin_being_built():
    a, d = B("T1", -1.5, 1.0), B("T2", 1.5, -1.0)
    tr = Trigger(0.86, settle_ticks=3)
    assert [tr.step(t, inst) for t, inst in enumerate([[], [a], [a, d]])] == [None, None, None]
    assert tr.reference == (a, d) and tr.step(3, [a, d]) is None
    ev = tr.step(4, [a])
    assert ev is not None and ev.vanished == ("T2",)
    with pytest.raises(ValueError, match="settle_ticks"):
        Trigger(settle_ticks=-1)


def test_floor_leaves_tracks_centred_off_the_map_out_of_module_2():
    floor = (-2.5, 2.5, -1.5, 1.5)
    trig = Trigger(cooldown_ticks=0, floor=floor)
    assert trig.step(0, [B("T1", -1.5, 1.0)]) is None
    ghost = B("T4", -2.1, -1.9)  # a piece of the south-west corner registered beyond the walls
    assert trig.step(1, [B("T1", -1.5, 1.0), ghost]) is None and trig.off_floor_ignored == 1
    assert trig.step(2, [B("T1", -1.5, 1.0), B("T4", -2.0, -1.8, 0.67, 0.67)]) is None
    ev = trig.step(3, [B("T1", -1.5, 1.0), B("T5", 1.0, 0.0)])  # on the floor: a real appearance
    assert ev is not None and ev.appeared == ("T5",)
    trig.rebase([B("T1", -1.5, 1.0), B("T5", 1.0, 0.0), ghost])
    assert [o.id for o in trig.reference] == ["T1", "T5"]
    # without a floor the ghost is an obstacle like any other
    plain = Trigger(cooldown_ticks=0)
    plain.step(0, [B("T1", -1.5, 1.0)])
    assert plain.step(1, [B("T1", -1.5, 1.0), ghost]).appeared == ("T4",)


@pytest.mark.parametrize(
    "floor", [(0.0, 1.0, 0.0), (1.0, 0.0, 0.0, 1.0), (0.0, math.nan, 0.0, 1.0), "abcd", 3.0]
)
def test_floor_rejects_a_malformed_rectangle_by_name(floor):
    with pytest.raises(ValueError, match="floor"):
        Trigger(floor=floor)


def _turn_in_front_of_moved_d(ticks: int, *, floor: bool, second_move_at: int | None = None) -> list:
    """The case where Module 2 fired 6 times for one move before the floor rule: S2, shelf D moved across
    r0's path at tick 5 (the e2e (c) CLI move), r0 then stands at (0.5, 0) in front of it turning
    slowly (as the untrained actor parks it), sensed by the world with noise. The twin gets the pose
    as odometry reports it: heading off the truth by the gyro bias (`odom_yaw_drift_radps` per
    second, the scenario's 0.0005 rad/s), which turns the far walls off the map. With
    `second_move_at`, shelf A is moved too at that tick. Returns the trigger events (the first two
    ticks only build the twin)."""
    from twin.detect import StaticMap, params_for, walls_array
    from twin.scenario import Pose2D, load_scenario
    from twin.twin_instance import RobotFrame, TwinInstance, observe
    from twin.world import World

    sc = load_scenario("s2")
    world = World(sc)
    world.add_robot("r0", Pose2D(0.0, 0.0, 0.0), kinematic=True)
    static_map = StaticMap(walls_array(sc.map.all_walls()))
    m = sc.map
    trig = Trigger(
        cooldown_ticks=10,
        settle_ticks=2,
        floor=(m.x_min_m, m.x_max_m, m.y_min_m, m.y_max_m) if floor else None,
    )
    rng = np.random.default_rng(0)
    instance, events, yaw_rad = TwinInstance(), [], 0.0
    for tick in range(ticks):
        if tick == 5:
            world.move_obstacle("D", 1.0, 0.0)
        if tick == second_move_at:
            world.move_obstacle("A", -1.0, 0.6)
        x_m = 0.0 if tick < 5 else 0.5
        world.set_robot_pose("r0", Pose2D(x_m, 0.0, yaw_rad))
        laser, camera = world.sense("r0", rng)
        odom_yaw_rad = yaw_rad + sc.robot_model.odom_yaw_drift_radps * sc.dt_s * tick
        frame = RobotFrame("r0", x_m, 0.0, odom_yaw_rad, laser, camera)
        instance, _ = observe(instance, [frame], tick, static_map, detect_params=params_for(sc))
        ev = trig.step(tick, instance.confirmed())
        if ev is not None:
            events.append(ev)
        yaw_rad = (yaw_rad + 0.001) % (2.0 * math.pi)  # 0.01 rad/s, turning in place
    return events


def test_one_move_fires_once_while_the_robot_turns_in_front_of_the_shelf():
    # 80 s: without the floor rule, wall pieces registered beyond the south and north walls
    # (tracks centred near (-2.1, -1.9) and (-1.05, 1.83), first at ~35 s) appear and change
    # shape, and each fired again (6 triggers for the one move, measured).
    before = _turn_in_front_of_moved_d(800, floor=False)
    assert len(before) > 1 and all(e.tick > 300 for e in before[1:]), [(e.tick, e.appeared) for e in before]
    (ev,) = _turn_in_front_of_moved_d(800, floor=True)
    assert 5 < ev.tick < 20 and len(ev.appeared) == 1, ev


def test_a_second_real_move_later_still_fires():
    first, second = _turn_in_front_of_moved_d(400, floor=True, second_move_at=200)
    assert first.tick < 20 and 200 < second.tick < 215, (first, second)
    assert second.appeared or second.moved, second
