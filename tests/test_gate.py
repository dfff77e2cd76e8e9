"""The edge's link gate: outage drops, handover holds, stale and out-of-order frames, counters."""

from __future__ import annotations

import pytest

from edge.gate import Gate
from proto.messages import LinkBatch, LinkEntry
from proto.samples import sample_uplink
from proto.stamp import Stamper

RUN = "gt"


class Radio:
    """Plays the two APs for one robot: each AP's `LinkBatch` as the AP processes publish them."""

    def __init__(self, robot_id: str = "r0"):
        self.robot_id = robot_id
        self.st = {ap: Stamper(RUN, ap, boot=1) for ap in ("ap1", "ap2")}

    def links(
        self, tick: int, assoc: str = "ap1", *, outage: bool = False, handover_until: int | None = None
    ) -> list[LinkBatch]:
        out = []
        for ap in ("ap1", "ap2"):
            mine = ap == assoc
            in_ho = mine and handover_until is not None and tick < handover_until
            entry = LinkEntry(
                robot_id=self.robot_id,
                snr_db=5.0 if (mine and outage) else (20.0 if ap == "ap1" else 15.0),
                associated=mine,
                outage=mine and outage,
                in_handover=in_ho,
                until_tick=handover_until if in_ho else tick,
            )
            out.append(LinkBatch(h=self.st[ap].header(tick, "links"), ap_id=ap, links=[entry]))
        return out


def make_gate(robots=("r0",)) -> Gate:
    return Gate(RUN, list(robots), ["ap1", "ap2"], initial_assoc={r: "ap1" for r in robots})


def run_ticks(gate: Gate, radio: Radio, robot: Stamper, ticks, link_kw, skip_uplink=()):
    results = []
    for t in ticks:
        for batch in radio.links(t, **link_kw(t)):
            assert gate.offer_links(batch) == [None]
        if t not in skip_uplink:
            assert gate.offer_uplink(sample_uplink(robot, t)) is None
        results.append(gate.step("r0", t))
    return results


def test_outage_drops_exactly_the_outage_ticks_in_both_directions():
    gate, radio, robot = make_gate(), Radio(), Stamper(RUN, "r0", boot=1)
    outage_ticks = {3, 4, 7}
    res = run_ticks(gate, radio, robot, range(10), lambda t: {"outage": t in outage_ticks})
    passed = [r.tick for r in res if r.frame is not None]
    assert passed == [t for t in range(10) if t not in outage_ticks]
    assert all(r.frame.h.tick == r.tick for r in res if r.frame is not None)
    assert [r.tick for r in res if not r.downlink_usable] == sorted(outage_ticks)
    dropped = [(e.tick, e.direction, e.reason) for r in res for e in r.events]
    assert dropped == [(t, d, "outage") for t in sorted(outage_ticks) for d in ("uplink", "downlink")]
    assert gate.counts("r0") == {"uplink:outage": 3, "downlink:outage": 3}


def test_handover_delays_frames_through_until_tick_then_the_newest_passes():
    gate, radio, robot = make_gate(), Radio(), Stamper(RUN, "r0", boot=1)

    # the robot switches to ap2 at tick 4; ap2 is unusable for ticks 4, 5, 6 (until_tick = 7)
    def kw(t):
        return {"assoc": "ap2", "handover_until": 7} if t >= 4 else {}

    res = run_ticks(gate, radio, robot, range(9), kw)
    assert [r.ap_id for r in res] == ["ap1"] * 4 + ["ap2"] * 5
    assert [r.tick for r in res if r.frame is not None] == [0, 1, 2, 3, 7, 8]
    assert res[7].frame.h.tick == 7 and not res[7].released
    delayed = [(e.tick, e.until_tick) for r in res for e in r.events if e.kind == "delayed"]
    assert delayed == [(4, 7), (5, 7), (6, 7)]
    superseded = [e.tick for r in res for e in r.events if e.reason == "superseded"]
    assert superseded == [4, 5, 6]  # each held frame lost to a newer one
    assert gate.counts("r0") == {
        "uplink:handover": 3,
        "uplink:superseded": 3,
        "downlink:handover": 3,
    }
    assert [r.downlink_usable for r in res] == [True] * 4 + [False] * 3 + [True] * 2


def test_held_frame_is_released_when_it_is_still_the_newest():
    gate, radio, robot = make_gate(), Radio(), Stamper(RUN, "r0", boot=1)
    # handover for ticks 2, 3 (until 4); the robot's frames of ticks 3 and 4 never arrive
    res = run_ticks(
        gate,
        radio,
        robot,
        range(6),
        lambda t: {"assoc": "ap2", "handover_until": 4} if t >= 2 else {},
        skip_uplink=(3, 4),
    )
    assert res[2].frame is None and res[3].frame is None
    assert res[4].released and res[4].frame.h.tick == 2  # delayed by two ticks, then served
    assert res[5].frame.h.tick == 5 and not res[5].released
    assert gate.counts("r0")["uplink:handover"] == 1
    assert "uplink:superseded" not in gate.counts("r0")


def test_stale_and_out_of_order_frames_are_dropped_with_their_reason():
    gate, radio = make_gate(), Radio()
    robot = Stamper(RUN, "r0", boot=5)
    for batch in radio.links(0):
        gate.offer_links(batch)
    first = sample_uplink(robot, 0)
    assert gate.offer_uplink(first) is None
    assert gate.offer_uplink(first).reason == "stale_seq"  # a replay
    old_boot = sample_uplink(Stamper(RUN, "r0", boot=4), 1)
    assert gate.offer_uplink(old_boot).reason == "stale_boot"  # a frame from before a restart
    assert gate.step("r0", 0).frame == first
    late = sample_uplink(robot, 0)  # fresh seq but for a tick the gate already closed
    assert gate.offer_uplink(late).reason == "late"
    restarted = sample_uplink(Stamper(RUN, "r0", boot=6), 1)  # restart: new boot, seq 1 again
    assert gate.offer_uplink(restarted) is None
    foreign = sample_uplink(Stamper("other-run", "r0", boot=7), 2)
    assert gate.offer_uplink(foreign).reason == "foreign_run"
    assert gate.counts("r0") == {
        "uplink:stale_seq": 1,
        "uplink:stale_boot": 1,
        "uplink:late": 1,
        "uplink:foreign_run": 1,
    }


def test_frames_of_a_skipped_tick_are_dropped_late_when_a_later_tick_is_gated():
    gate, radio, robot = make_gate(), Radio(), Stamper(RUN, "r0", boot=1)
    gate.offer_uplink(sample_uplink(robot, 0))
    for batch in radio.links(1):
        gate.offer_links(batch)
    gate.offer_uplink(sample_uplink(robot, 1))
    res = gate.step("r0", 1)
    assert res.frame.h.tick == 1
    assert [(e.tick, e.reason) for e in res.events] == [(0, "late")]


def test_no_link_state_for_the_associated_ap_drops_the_frame():
    gate, robot = make_gate(), Stamper(RUN, "r0", boot=1)
    gate.offer_uplink(sample_uplink(robot, 0))
    res = gate.step("r0", 0)
    assert res.frame is None and not res.downlink_usable
    assert gate.counts("r0") == {"uplink:no_link": 1, "downlink:no_link": 1}


def test_link_entries_set_association_snr_and_reject_stale_or_unknown():
    gate, radio = make_gate(), Radio()
    links = radio.links(0, assoc="ap2")
    for batch in links:
        assert gate.offer_links(batch) == [None]
    assert gate.offer_links(links[0]) == ["stale_seq"]
    assert gate.has_links("r0", 0) and not gate.has_links("r0", 1)
    res = gate.step("r0", 0)
    assert res.ap_id == "ap2" and res.link == links[1].links[0] and res.link.snr_db == 15.0
    assert res.snr_db == {"ap1": 20.0, "ap2": 15.0}
    assert gate.offer_links(Radio("r9").links(0)[0]) == ["unknown_robot"]
    ap9 = Radio().links(1)[0]
    assert gate.offer_link("ap9", ap9.h, ap9.links[0]) == "unknown_ap"
    assert gate.rejected.get("link:stale_seq") == 1 and gate.rejected.get("link:unknown_robot") == 1


def test_counters_are_kept_per_robot():
    gate = make_gate(("r0", "r1"))
    r0, r1 = Stamper(RUN, "r0", boot=1), Stamper(RUN, "r1", boot=1)
    radio0, radio1 = Radio("r0"), Radio("r1")
    for batch in radio0.links(0, outage=True) + radio1.links(0):
        gate.offer_links(batch)
    gate.offer_uplink(sample_uplink(r0, 0, robot_id="r0"))
    gate.offer_uplink(sample_uplink(r1, 0, robot_id="r1"))
    assert gate.step("r0", 0).frame is None
    assert gate.step("r1", 0).frame is not None
    assert gate.counts("r0") == {"uplink:outage": 1, "downlink:outage": 1}
    assert gate.counts("r1") == {}


def test_a_gate_needs_aps():
    with pytest.raises(ValueError, match="at least one AP"):
        Gate(RUN, ["r0"], [])


def test_frames_waiting_beyond_the_memory_bound_drop_the_oldest():
    gate = Gate(RUN, ["r0"], ["ap1"], keep_ticks=4)
    robot = Stamper(RUN, "r0", boot=1)
    events = [gate.offer_uplink(sample_uplink(robot, t)) for t in range(10, 16)]
    assert events[:4] == [None] * 4
    assert [(e.tick, e.reason) for e in events[4:]] == [(10, "overflow"), (11, "overflow")]
    assert gate.has_uplink("r0", 15) and not gate.has_uplink("r0", 11)
