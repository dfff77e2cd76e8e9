"""The lockstep tick book: who is ready, when a tick is complete, what is missing, the ack's gaps."""

from __future__ import annotations

from edge.gate import Gate
from edge.records import RobotRecord
from edge.tickbook import MISSED_DEADLINES_BEFORE_ABSENT, TickBook
from proto.samples import sample_uplink
from proto.stamp import Stamper
from tests.test_gate import RUN, Radio
from twin.scenario import Point2D

APS = ("ap1", "ap2")


def make_book(robots=("r0", "r1")) -> tuple[TickBook, Gate, dict[str, RobotRecord]]:
    _RADIOS.clear()  # a fresh gate: the senders' sequence numbers start again
    _ROBOTS.clear()
    recs = {r: RobotRecord(r, Point2D(1.0, 1.0)) for r in robots}
    gate = Gate(RUN, list(robots), list(APS), initial_assoc={r: "ap1" for r in robots})
    return TickBook(recs, gate, APS), gate, recs


_RADIOS: dict[str, Radio] = {}
_ROBOTS: dict[str, Stamper] = {}


def links_in(book: TickBook, gate: Gate, rid: str, tick: int, aps=APS) -> None:
    for batch in _RADIOS.setdefault(rid, Radio(rid)).links(tick):
        if batch.ap_id in aps:
            assert gate.offer_links(batch) == [None]
            book.heard_link(tick, batch.ap_id)


def uplink_in(gate: Gate, rid: str, tick: int) -> None:
    st = _ROBOTS.setdefault(rid, Stamper(RUN, rid, boot=1))
    assert gate.offer_uplink(sample_uplink(st, tick, rid)) is None


def test_a_robot_is_ready_once_its_uplink_and_every_live_aps_link_state_are_in():
    book, gate, _ = make_book()
    uplink_in(gate, "r0", 0)
    assert book.ready(0, APS) == [] and book.awaits_links(0, APS)
    links_in(book, gate, "r0", 0, aps=("ap1",))
    assert book.ready(0, APS) == [] and book.ready(0, ("ap1",)) == ["r0"]  # ap2 is dead: not waited for
    links_in(book, gate, "r0", 0)
    assert book.ready(0, APS) == ["r0"] and not book.awaits_links(0, APS)
    assert not book.complete(0, APS)
    assert book.missing(0, APS) == ["uplink r1", "link ap1->r1", "link ap2->r1"]


def test_a_robot_is_served_once_per_tick_and_a_new_tick_resets_the_book():
    book, gate, _ = make_book()
    uplink_in(gate, "r0", 0)
    assert book.take(0, ["r0", "r9"]) == ["r0"]  # unknown robots are skipped
    assert book.take(0, ["r0", "r1"]) == ["r1"]
    assert book.unserved(0) == [] and book.complete(0, APS) and book.first_tick == 0
    assert book.take(1, ["r0"]) == ["r0"] and book.unserved(1) == ["r1"] and book.first_tick == 0


def test_the_close_names_the_robots_and_aps_whose_input_had_not_come():
    book, gate, _ = make_book()
    uplink_in(gate, "r0", 3)
    links_in(book, gate, "r0", 3, aps=("ap1",))
    book.take(3, ["r0", "r1"])
    without_robots, without_aps = book.close(3)
    assert without_robots == ["r1"] and without_aps == ["ap2"] and book.last_tick == 3
    links_in(book, gate, "r0", 4, aps=("ap1",))
    book.take(4, ["r0", "r1"])
    assert book.close(4, live_aps=("ap1",)) == (["r0", "r1"], [])  # a dead AP is not named


def test_a_robot_that_misses_two_deadlines_is_no_longer_waited_for():
    book, gate, recs = make_book()
    for tick in range(MISSED_DEADLINES_BEFORE_ABSENT):
        assert book.waited_robots() == ["r0", "r1"]
        uplink_in(gate, "r0", tick)
        book.count_missed(tick)
        book.take(tick, ["r0", "r1"])
    assert recs["r1"].missed == MISSED_DEADLINES_BEFORE_ABSENT and recs["r0"].missed == 0
    assert book.waited_robots() == ["r0"]
    recs["r0"].dead = True  # a dead robot is neither waited for nor served
    assert book.waited_robots() == [] and book.take(5, ["r0"]) == []
