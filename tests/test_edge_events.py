"""The edge's events and counters: messages built right, errors apart from the other counts."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from edge.events import EdgeEvents, obstacles
from edge.gate import FrameEvent
from proto import keys
from proto.codec import decode_any, encode
from proto.stamp import Stamper


def make_events() -> EdgeEvents:
    return EdgeEvents("ev", Stamper("ev", "edge", boot=1))


def test_an_error_is_published_and_counted_by_cause_and_counts_stay_apart():
    ev = make_events()
    key, msg = ev.error(4, "bad laser", "r0", cause="bad_laser")
    ev.error(5, "bad laser again", "r0", cause="bad_laser")
    ev.counts["ticks_skipped"] += 3
    assert key == keys.edge_event("ev") and msg.kind == "error" and msg.robot_id == "r0"
    assert ev.errors == {"bad_laser": 2} and ev.counts == {"ticks_skipped": 3}
    assert ev.errors["never_seen"] == 0  # a Counter: no KeyError for a cause not met


def test_event_values_become_floats_and_the_text_is_bounded_so_it_encodes():
    _, msg = make_events().event(
        7, "info", text="x" * 5000, values={"tick": np.int64(7), "s": np.float32(0.5)}
    )
    assert len(msg.text) == 4096 and msg.values == {"tick": 7.0, "s": 0.5}
    assert all(type(v) is float for v in msg.values.values())
    assert decode_any(encode(msg)).values == msg.values


def test_frame_events_name_the_direction_and_carry_the_ticks():
    ev = make_events()
    _, up = ev.frame_event(FrameEvent("dropped", "r1", 3, "outage"))
    _, down = ev.frame_event(FrameEvent("delayed", "r1", 3, "handover", "downlink", until_tick=6))
    assert (up.kind, up.text, up.values) == ("frame_dropped", "outage", {"tick": 3.0})
    assert (down.kind, down.text) == ("frame_delayed", "downlink:handover")
    assert down.values == {"tick": 3.0, "until_tick": 6.0}
    _, early = ev.frame_event(FrameEvent("dropped", "r1", -1, "late"))
    assert early.h.tick == 0  # a frame of tick -1 is stamped at 0: headers carry no negative tick


def test_the_ack_names_what_the_tick_closed_without():
    key, ack = make_events().ack(9, ["r1"], ["ap2"])
    assert key == keys.ack("ev", "edge", "edge") and ack.h.tick == 9
    assert (ack.role, ack.ident, ack.without_robots, ack.without_aps) == ("edge", "edge", ["r1"], ["ap2"])


def test_obstacles_are_clipped_plain_floats_with_defaults_for_bare_boxes():
    box = SimpleNamespace(id=3, cx_m=np.float64(2e5), cy_m=1.0, w_m=0.0, h_m=np.float32(0.5))
    (o,) = obstacles([box])
    assert (o.id, o.cx_m, o.w_m, o.h_m, o.confidence, o.last_seen_tick) == ("3", 1e4, 0.01, 0.5, 1.0, 0)
    assert type(o.cx_m) is float and type(o.h_m) is float


def test_the_edge_summary_keeps_errors_apart_from_other_counts():
    from edge.service import EdgeCore, EdgeSettings
    from proto.samples import sample_uplink
    from twin.scenario import load_scenario

    core = EdgeCore(
        EdgeSettings(run="ev", scenario=load_scenario("s2"), strategy="best"), policy=None, boot=1
    )
    st = Stamper("ev", "r0", boot=1)
    core.on_uplink(sample_uplink(st, 0, "r9"))  # not in the scenario: an error
    core.mark_alive("r0", False, 0)  # dead: an error
    core.on_uplink(sample_uplink(st, 1, "r0"))  # in flight from a dead robot: a count
    s = core.summary()
    assert s["errors"] == {"unknown_robot": 1, "robot_dead": 1}
    assert s["counts"] == {"uplink_after_death": 1}
    assert s["triggers"] == s["safety_stops"] == s["swaps"] == s["held_ticks"] == 0 and s["dead"] == ["r0"]
