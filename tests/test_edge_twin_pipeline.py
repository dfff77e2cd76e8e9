"""Modules 1-2 as a pipeline: slices in order, a tick folded once, the backlog bounded."""

from __future__ import annotations

from edge.service import EdgeCore, EdgeSettings
from edge.twin_pipeline import MAX_TWIN_BACKLOG_TICKS, Folded
from proto.messages import EdgeEvent
from scenarios.experiments.fig12 import world_frames
from twin.scenario import load_scenario, with_robot_count


def served_core(ticks: int, **kw) -> EdgeCore:
    """Two robots on S2 (go-to-target controller), `ticks` ticks served, no twin work done yet."""
    sc = with_robot_count(load_scenario("s2"), 2)
    core = EdgeCore(EdgeSettings(run="tp", scenario=sc, strategy="best", **kw), policy=None, boot=1)
    for t, (ups, links) in enumerate(world_frames(sc, "tp", ticks)):
        for batch in links:
            core.on_links(batch)
        for u in ups:
            core.on_uplink(u)
        core.serve_tick(t)
    return core


def test_a_tick_is_localized_then_detected_frame_by_frame_then_folded_once():
    core = served_core(1)
    pipe = core.twin
    assert pipe.pending() and not pipe.waits_before(0) and pipe.waits_before(1)
    folded, events = [], []
    while pipe.pending():
        pub, f = pipe.step()
        events += [m for _, m in pub if isinstance(m, EdgeEvent)]
        folded.append(f)
    # 2 frames localized, 2 detected, then D_0 and Module 2: only the last slice folds the tick
    assert len(folded) == 5 and folded[:4] == [None] * 4 and isinstance(folded[4], Folded)
    tick, fired, poses = folded[4]
    assert tick == 0 and set(poses) == {"r0", "r1"}
    assert [e.kind for e in events] == ["twin_instance"] and {"obstacles", "s_previous"} <= set(
        events[0].values
    )
    assert pipe.step() == ([], None) and core.times.loc_frames == 2


def test_without_localization_a_tick_takes_one_slice_per_frame_and_one_to_fold():
    core = served_core(1, localize=False)
    slices = 0
    while core.twin.pending():
        core.twin.step()
        slices += 1
    assert slices == 3 and core.times.loc_frames == 0


def test_an_overloaded_twin_sheds_the_oldest_ticks_and_counts_what_it_shed():
    core = served_core(MAX_TWIN_BACKLOG_TICKS + 2)
    pipe = core.twin
    assert len(pipe.buckets) == MAX_TWIN_BACKLOG_TICKS and pipe.buckets[0].tick == 2
    assert core.errors["twin_backlog"] == 2 and core.counts["twin_frames_shed"] == 4
    assert core.summary()["twin_frames_shed"] == 4


def test_the_facade_hands_a_folded_tick_to_retrain_control_in_order():
    core = served_core(3)
    pub = core.update_twin()
    kinds = [m.kind for _, m in pub if isinstance(m, EdgeEvent)]
    # the first ticks build the twin from nothing: a firing only rebases (info), never a trigger
    assert kinds.count("twin_instance") == 3 and "trigger" not in kinds and core.triggers == 0
    assert [m.h.tick for _, m in pub if isinstance(m, EdgeEvent) and m.kind == "twin_instance"] == [0, 1, 2]
