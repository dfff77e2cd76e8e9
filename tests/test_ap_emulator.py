"""The AP emulator: its rules (ApCore) and two AP processes over zenoh with a router."""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ap_emulator.__main__ import main as ap_main
from ap_emulator.core import ApConfigError, ApCore
from proto import keys, runtime
from proto.codec import decode, encode
from proto.messages import Ack, Clock, LinkBatch, LinkEntry, RobotTruth, WorldLayout
from proto.stamp import Stamper
from tests.helpers import REPO, free_port, port_is_free
from twin.layout import to_wire
from twin.link import LinkTracker, boot_ap_index, handover_ticks
from twin.replay import RadioTwin
from twin.scenario import load_scenario, with_robot_count
from twin.seeds import stream

RUN = "apt"


def _truth(stamper: Stamper, rid: str, tick: int, x_m: float, y_m: float, ap_id: str = "") -> RobotTruth:
    return RobotTruth(
        h=stamper.header(tick, "truth"),
        robot_id=rid,
        x_m=x_m,
        y_m=y_m,
        yaw_rad=0.0,
        lv_mps=0.0,
        av_radps=0.0,
        collided=False,
        reached=False,
        ap_id=ap_id,
    )


class Expected:
    """The twin's pure computation of what every AP must publish for one robot."""

    def __init__(self, scenario, seed: int, rid: str, radio: RadioTwin | None = None):
        self.sc = scenario
        self.radio = radio or RadioTwin(scenario, stream(scenario.seed, "rf", "map"))
        self.rng = stream(seed, "rf", rid)
        self.tracker = LinkTracker(scenario.aps, scenario.dt_s, scenario.rf.outage_db)
        self.ids = [a.id for a in scenario.aps]

    def step(self, tick: int, x_m: float, y_m: float, ap_id: str) -> dict[str, tuple]:
        snr = self.radio.snr_db(x_m, y_m, self.rng)
        if ap_id:
            assoc = self.ids.index(ap_id)
        elif self.tracker.assoc is not None:
            assoc = self.tracker.assoc
        else:
            assoc = boot_ap_index(self.radio.mean_snr_db(x_m, y_m))  # where a radio starts
        st = self.tracker.step(tick, snr, assoc)
        out = {}
        for i, aid in enumerate(self.ids):
            mine = i == assoc
            out[aid] = (
                float(snr[i]),
                mine,
                mine and st.outage,
                mine and st.in_handover,
                st.until_tick if mine else tick,
            )
        return out


def _fields(link: LinkEntry) -> tuple:
    return (link.snr_db, link.associated, link.outage, link.in_handover, link.until_tick)


# -- the rules, without zenoh ---------------------------------------------------------------------


def _core(scenario_name: str = "s2", robots: int = 2, timeout_s: float = 1.0, ap: str = "ap1") -> ApCore:
    sc = with_robot_count(load_scenario(scenario_name), robots)
    return ApCore(sc, ap, RUN, Stamper(RUN, ap, 1), ack_timeout_s=timeout_s)


def test_core_matches_the_twin_and_drops_duplicates_and_stale_ticks() -> None:
    core = _core(robots=1)
    sc = core.scenario
    exp = Expected(sc, sc.seed, "r0")
    robot = Stamper(RUN, "r0", 10)
    path = [(0.0, 0.0, ""), (0.5, -0.5, ""), (1.0, -1.0, "ap2"), (1.5, 0.0, "ap2"), (-2.0, 1.2, "ap1")]
    for tick, (x, y, ap) in enumerate(path):
        truth = _truth(robot, "r0", tick, x, y, ap)
        link = core.handle_truth(truth, 0.0)
        assert link is not None and _fields(link) == exp.step(tick, x, y, ap)["ap1"]
        assert core.handle_truth(truth, 0.0) is None  # the same frame again: stale (boot, seq)
    # a new boot epoch repeating an old tick must not advance the stream either
    rebooted = Stamper(RUN, "r0", 11)
    assert core.handle_truth(_truth(rebooted, "r0", 2, 0.0, 0.0), 0.0) is None
    assert core.counters.get("truth_stale_seq") == len(path)
    assert core.counters.get("truth_stale_tick") == 1
    # ... and the old boot epoch is stale from now on
    assert core.handle_truth(_truth(robot, "r0", 8, 0.3, 0.3, "ap1"), 0.0) is None
    assert core.counters.get("truth_stale_boot") == 1
    link = core.handle_truth(_truth(rebooted, "r0", 9, 0.3, 0.3, "ap1"), 0.0)
    assert link is not None and _fields(link) == exp.step(9, 0.3, 0.3, "ap1")["ap1"]


def test_core_unknown_ap_keeps_the_previous_association() -> None:
    core = _core(robots=1, ap="ap2")
    robot = Stamper(RUN, "r0", 1)
    first = core.handle_truth(_truth(robot, "r0", 0, 1.0, 0.0, "ap2"), 0.0)
    odd = core.handle_truth(_truth(robot, "r0", 1, 1.0, 0.0, "ap9"), 0.0)
    assert first.associated and odd.associated and not odd.in_handover
    assert core.counters.get("truth_unknown_ap") == 1


def test_core_acks_complete_ticks_in_order_and_partial_ticks_after_the_timeout() -> None:
    core = _core(robots=2, timeout_s=0.5)
    r0, r1 = Stamper(RUN, "r0", 1), Stamper(RUN, "r1", 1)
    core.handle_truth(_truth(r0, "r0", 0, 0.0, 0.0), 10.0)
    assert core.due_acks(10.1) == []  # r1 still missing
    core.handle_truth(_truth(r1, "r1", 0, 0.5, 0.0), 10.2)
    acks = core.due_acks(10.2)
    assert [(a.h.tick, a.role, a.ident) for a in acks] == [(0, "ap", "ap1")]
    core.handle_truth(_truth(r0, "r0", 1, 0.0, 0.0), 11.0)  # r1's truth of tick 1 is lost
    assert core.due_acks(11.4) == []
    assert [a.h.tick for a in core.due_acks(11.5)] == [1]
    assert core.counters.get("partial_ack") == 1
    # the late truth still advances r1's stream and gets its link state, but no second ack
    assert core.handle_truth(_truth(r1, "r1", 1, 0.5, 0.0), 11.6) is not None
    assert core.due_acks(20.0) == []
    # a robot whose liveliness token went away is not waited for; when it is back, it is again
    core.handle_truth(_truth(r0, "r0", 2, 0.0, 0.0), 13.0)
    core.robot_gone("r1")
    assert [a.h.tick for a in core.due_acks(13.0)] == [2]
    core.robot_back("r1")
    core.handle_truth(_truth(r0, "r0", 3, 0.0, 0.0), 14.0)
    assert core.due_acks(14.0) == []
    core.handle_truth(_truth(r1, "r1", 3, 0.5, 0.0), 14.1)
    assert [a.h.tick for a in core.due_acks(14.1)] == [3]
    # a tick the clock has left behind is abandoned, not acked
    core.handle_truth(_truth(r0, "r0", 4, 0.0, 0.0), 15.0)
    core.handle_clock(Clock(h=Stamper(RUN, "clock", 1).header(5, "clock"), dt_s=0.1))
    assert core.due_acks(99.0) == [] and core.counters.get("ack_abandoned") == 1


def test_core_publishes_one_batch_per_tick_late_links_alone_and_no_ack_under_edge_acks() -> None:
    core = _core(robots=2)
    r0, r1 = Stamper(RUN, "r0", 1), Stamper(RUN, "r1", 1)
    assert core.truths_awaited() == 2
    core.handle_truth(_truth(r0, "r0", 0, 0.0, 0.0), 10.0)
    assert core.truths_awaited() == 1 and core.due(10.0) == []
    core.handle_truth(_truth(r1, "r1", 0, 0.5, 0.0), 10.0)
    batch, ack = core.due(10.0)
    assert isinstance(batch, LinkBatch) and isinstance(ack, Ack)
    assert batch.h.tick == 0 and [e.robot_id for e in batch.links] == ["r0", "r1"]
    core.handle_clock(Clock(h=Stamper(RUN, "clock", 1).header(1, "clock"), dt_s=0.1, acks="edge"))
    core.handle_truth(_truth(r0, "r0", 1, 0.0, 0.0), 11.0)
    assert core.due(11.5) == []
    (partial,) = core.due(12.0)  # the ack timeout: r0's link alone, and no ack under acks="edge"
    assert [e.robot_id for e in partial.links] == ["r0"] and partial.h.seq > batch.h.seq
    core.handle_truth(_truth(r1, "r1", 1, 0.5, 0.0), 12.1)  # late: out at once, in its own batch
    (late,) = core.due(12.1)
    assert late.h.tick == 1 and [e.robot_id for e in late.links] == ["r1"]
    core.handle_truth(_truth(r0, "r0", 2, 0.0, 0.0), 13.0)
    core.handle_clock(Clock(h=Stamper(RUN, "clock", 1).header(3, "clock"), dt_s=0.1, acks="edge"))
    (left,) = core.due(13.0)  # the clock left tick 2 behind: its links still go out
    assert left.h.tick == 2 and core.counters.get("ack_abandoned") == 1


def test_core_world_revision_moves_the_shadow_and_stale_revisions_are_ignored() -> None:
    core = _core(robots=1)
    sc = core.scenario
    a, d = sc.obstacles
    moved = dataclasses.replace(d, cx_m=0.5, cy_m=0.9)
    world = Stamper(RUN, "world", 1)

    def layout(rev: int, boxes) -> WorldLayout:
        return WorldLayout(h=world.header(0, "world"), revision=rev, obstacles=[to_wire(b) for b in boxes])

    assert core.handle_world(layout(1, sc.obstacles)) is False  # the scenario layout: nothing to do
    assert core.handle_world(layout(2, (a, moved))) is True
    assert core.radio.recomputed_boxes == 1
    assert core.handle_world(layout(2, sc.obstacles)) is False  # same revision again: stale
    assert core.counters.get("world_stale") == 1
    ref = RadioTwin(sc)
    ref.set_obstacles((a, moved))
    np.testing.assert_array_equal(core.radio.mean_map_db, ref.mean_map_db)


def test_bad_arguments_name_the_cause(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ApConfigError, match=r"'ap9'.*\['ap1', 'ap2'\]"):
        _core(ap="ap9")
    assert ap_main(["--scenario", "s2", "--ap", "ap9", "--run", RUN]) == 2
    assert "scenario S2 has APs ['ap1', 'ap2']" in capsys.readouterr().err
    assert ap_main(["--scenario", "nope", "--ap", "ap1"]) == 2
    assert "nope" in capsys.readouterr().err
    assert ap_main(["--scenario", "s2", "--ap", "ap1", "--robots", "0"]) == 2
    assert "robot count must be at least 1" in capsys.readouterr().err


def test_ap_emulator_never_imports_torch() -> None:
    code = (
        "import sys, ap_emulator, ap_emulator.core, ap_emulator.service, ap_emulator.__main__\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


# -- two AP processes over zenoh ------------------------------------------------------------------


class Listener:
    def __init__(self, session):
        self.links = runtime.fifo_subscriber(session, keys.all_links(RUN))
        self.acks = runtime.fifo_subscriber(session, keys.all_acks(RUN))
        self.got: dict[tuple[str, str, int], LinkEntry] = {}  # (AP, robot, tick) -> entry
        self.batches = 0  # LinkBatch messages: one per AP per tick
        self.acked: dict[tuple[str, int], int] = {}

    def poll(self) -> None:
        for s in runtime.drain(self.links):
            batch = decode(LinkBatch, s.payload.to_bytes(), ap_id=keys.parse(str(s.key_expr)).ap_id)
            self.batches += 1
            for e in batch.links:
                key = (batch.ap_id, e.robot_id, batch.h.tick)
                assert key not in self.got, "a link entry was published twice"
                self.got[key] = e
        for s in runtime.drain(self.acks):
            ack = decode(Ack, s.payload.to_bytes())
            self.acked[(ack.ident, ack.h.tick)] = self.acked.get((ack.ident, ack.h.tick), 0) + 1

    def complete(self, tick: int, robots: tuple[str, ...], aps: tuple[str, ...] = ("ap1", "ap2")) -> bool:
        """Every AP's link state for every robot and every AP's ack, for `tick`."""
        links = all((a, r, tick) in self.got for a in aps for r in robots)
        return links and all((a, tick) in self.acked for a in aps)

    def wait(self, pred, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.poll()
            if pred():
                return
            time.sleep(0.002)
        raise AssertionError("timed out waiting for the AP processes")

    def close(self) -> None:
        self.links.undeclare()
        self.acks.undeclare()


def test_two_ap_processes_publish_link_states_outage_and_handover(children) -> None:
    sc = with_robot_count(load_scenario("s2"), 2)
    seed = 123
    lam = sc.rf.outage_db
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = children.python("-m", "scenarios.cli", "router", "--listen", endpoint)
    children.wait_for_line(router, "router ready")
    assert not port_is_free(port)
    aps = {}
    for ap in ("ap1", "ap2"):
        aps[ap] = children.python(
            "-m", "ap_emulator", "--scenario", "s2", "--ap", ap, "--run", RUN, "--robots", "2",
            "--seed", str(seed), "--connect", endpoint, "--ack-timeout-s", "30",
        )  # fmt: skip
    for ap, proc in aps.items():
        children.wait_for_line(proc, f"ap {ap} ready", timeout_s=30)

    # r0 drives through ap1's dead zones (mean SNR below lambda) and open floor; r1 stands still.
    radio = RadioTwin(sc, stream(sc.seed, "rf", "map"))
    mean = radio.mean_map_db
    low = [
        (float(radio.xs_m[i]), float(radio.ys_m[j]))
        for i, j in zip(*np.nonzero(mean[0] < lam - 1.0), strict=True)
    ]
    high = [
        (float(radio.xs_m[i]), float(radio.ys_m[j]))
        for i, j in zip(*np.nonzero(mean[0] > lam + 1.0), strict=True)
    ]
    assert len(low) >= 3 and len(high) >= 3
    # ticks 0-3: no command yet (ap_id empty: the strongest AP at r0's first pose, `first`);
    # ticks 4-5 `first` explicitly (no handover), switch to `other` at tick 6, back at tick 12
    first = sc.aps[boot_ap_index(radio.mean_snr_db(*low[0]))].id
    other = "ap2" if first == "ap1" else "ap1"
    plan = []
    for t in range(18):
        x, y = (low if t % 3 == 0 else high)[t % 3]
        ap = "" if t < 4 else (first if t < 6 else (other if t < 12 else first))
        plan.append((t, x, y, ap))

    opts = runtime.ZenohOptions(mode="client", connect=(endpoint,))
    with runtime.open_session(opts) as session:
        listen = Listener(session)
        try:
            r0, r1 = Stamper(RUN, "r0", 5), Stamper(RUN, "r1", 5)
            exp0 = Expected(sc, seed, "r0", radio=RadioTwin(sc, stream(sc.seed, "rf", "map")))
            exp1 = Expected(sc, seed, "r1", radio=RadioTwin(sc, stream(sc.seed, "rf", "map")))
            r1_xy = (sc.robots[1].start.x_m, sc.robots[1].start.y_m)
            time.sleep(0.3)  # let the APs' subscriptions reach the router
            outages = handovers = 0
            for t, x, y, ap in plan:
                truth0 = _truth(r0, "r0", t, x, y, ap)
                session.put(keys.truth(RUN, "r0"), encode(truth0))
                if t == 2:
                    session.put(keys.truth(RUN, "r0"), b"\x93garbage")  # malformed
                    session.put(keys.truth(RUN, "r0"), encode(truth0))  # duplicate frame
                    session.put(keys.truth(RUN, "r1"), encode(truth0))  # r0's payload on r1's key
                # no AP publishes tick t (its one batch, its ack) before r1's truth of t is in (K = 2)
                if t < 3:
                    time.sleep(0.05)
                listen.poll()
                assert not any(k[2] == t for k in listen.got), t
                assert ("ap1", t) not in listen.acked and ("ap2", t) not in listen.acked
                session.put(keys.truth(RUN, "r1"), encode(_truth(r1, "r1", t, *r1_xy)))
                # acks and link states come on different subscriptions: wait for both
                listen.wait(lambda t=t: listen.complete(t, ("r0", "r1")))
                assert listen.batches == 2 * (t + 1)  # one per AP per tick, both robots in it
                for rid, exp, (px, py, pap) in (("r0", exp0, (x, y, ap)), ("r1", exp1, (*r1_xy, ""))):
                    want = exp.step(t, px, py, pap)
                    for a in ("ap1", "ap2"):
                        got = listen.got[(a, rid, t)]
                        assert _fields(got) == want[a], (t, rid, a)
                        assert got.outage == (got.associated and got.snr_db < lam)  # Eq. 12
                        outages += got.outage
                        handovers += got.in_handover
            assert outages >= 3  # the scripted dead zones were reported
            block = handover_ticks(sc.ap("ap2").handover_delay_s, sc.dt_s)
            for t0, new in ((6, other), (12, first)):
                n = handover_ticks(sc.ap(new).handover_delay_s, sc.dt_s)
                held = [t for t in range(t0, t0 + n + 2) if listen.got[(new, "r0", t)].in_handover]
                assert held == list(range(t0, t0 + n)), (new, held)
                assert all(listen.got[(new, "r0", t)].until_tick == t0 + n for t in held)
                old = "ap1" if new == "ap2" else "ap2"
                assert not listen.got[(old, "r0", t0)].associated
            assert handovers == 2 * block and block >= 1
            assert all(n == 1 for n in listen.acked.values())

            # a moved shelf moves the shadow in both APs: the world keeper's update, then a truth
            a, d = sc.obstacles
            moved = dataclasses.replace(d, cx_m=0.5, cy_m=0.9)
            world = Stamper(RUN, "world", 5)
            layout = WorldLayout(
                h=world.header(18, "world"),
                revision=2,
                obstacles=[to_wire(a), to_wire(moved)],
                cause="move D",
            )
            session.put(keys.world(RUN), encode(layout))
            time.sleep(0.5)
            exp0.radio.set_obstacles((a, moved))
            exp1.radio.set_obstacles((a, moved))
            t = 18
            session.put(keys.truth(RUN, "r0"), encode(_truth(r0, "r0", t, -0.5, 0.9, "ap2")))
            session.put(keys.truth(RUN, "r1"), encode(_truth(r1, "r1", t, *r1_xy)))
            listen.wait(lambda: listen.complete(t, ("r0", "r1")))
            want = exp0.step(t, -0.5, 0.9, "ap2")
            assert _fields(listen.got[("ap2", "r0", t)]) == want["ap2"]
            assert want["ap2"][0] < float(RadioTwin(sc).mean_snr_db(-0.5, 0.9)[1]) - 3.0  # the shadow

            # r1 announces itself, then dies: the APs stop waiting for it (ack timeout is 30 s)
            token = session.liveliness().declare_token(keys.alive(RUN, "robot", "r1"))
            time.sleep(0.2)
            token.undeclare()
            time.sleep(0.3)
            session.put(keys.truth(RUN, "r0"), encode(_truth(r0, "r0", 19, 0.0, 0.0, "ap2")))
            # tick 19 closes on r0's truth alone: complete, not by the 30 s ack timeout (which
            # would count a 'partial_ack', checked below in each AP's counters)
            listen.wait(lambda: all((a_, 19) in listen.acked for a_ in ("ap1", "ap2")), timeout_s=60.0)
        finally:
            listen.close()

    for ap, proc in aps.items():
        proc.send_signal(signal.SIGTERM)
        # SIGTERM ends the AP cleanly (exit 0, its counters printed); the timeout only guards a hang
        assert proc.wait(timeout=30) == 0, proc.stderr.read()
        out = proc.stdout.read()
        assert f"ap {ap} stopped" in out
        assert "'malformed_truth': 2" in out and "'truth_stale_seq': 1" in out, out
        assert "'robot_gone': 1" in out and "'partial_ack'" not in out, out
    router.send_signal(signal.SIGTERM)
    assert router.wait(timeout=5) == 0
    assert port_is_free(port), f"port {port} still listened on after the router stopped"


def test_a_late_ap_takes_the_layout_from_the_world_keeper_and_follows_its_moves(children) -> None:
    """The AP queries the keeper's current layout at start (a shelf already moved) and follows
    the keeper's update when the shelf moves again: the shadow moves with the shelf."""
    from proto.messages import WorldOp
    from scenarios.cmd_obstacle import request

    sc = load_scenario("s2")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keeper = children.python(
        "-m", "scenarios.world_keeper", "--scenario", "s2", "--run", RUN, "--mode", "router", "--listen", endpoint
    )  # fmt: skip
    children.wait_for_line(keeper, "world keeper ready")
    a, d = sc.obstacles
    first = dataclasses.replace(d, cx_m=0.5, cy_m=0.9)
    second = dataclasses.replace(d, cx_m=-0.5, cy_m=-0.9)
    cli = Stamper(RUN, "cli", 1)
    opts = runtime.ZenohOptions(mode="client", connect=(endpoint,))
    with runtime.open_session(opts) as session:
        move = WorldOp(h=cli.header(0, "op"), op="move", obstacle_id=d.id, cx_m=first.cx_m, cy_m=first.cy_m)
        reply = request(session, RUN, move, 5.0)
        assert reply is not None and reply.ok, reply
        ap = children.python(
            "-m", "ap_emulator", "--scenario", "s2", "--ap", "ap2", "--run", RUN, "--connect", endpoint,
        )  # fmt: skip
        children.wait_for_line(ap, "ap ap2 ready", timeout_s=30)
        listen = Listener(session)
        try:
            time.sleep(0.3)  # let the AP's subscriptions reach the router
            robot = Stamper(RUN, "r0", 1)
            exp = Expected(sc, sc.seed, "r0")
            base_db = float(RadioTwin(sc).mean_snr_db(-0.5, 0.9)[1])

            def tick(t: int, x: float, y: float) -> LinkEntry:
                session.put(keys.truth(RUN, "r0"), encode(_truth(robot, "r0", t, x, y, "ap2")))
                listen.wait(lambda: ("ap2", "r0", t) in listen.got)
                return listen.got[("ap2", "r0", t)]

            exp.radio.set_obstacles((a, first))
            got = tick(0, -0.5, 0.9)  # west of the moved shelf, seen from AP2 in the east: shadowed
            assert _fields(got) == exp.step(0, -0.5, 0.9, "ap2")["ap2"]
            assert got.snr_db < base_db - 3.0
            move = WorldOp(
                h=cli.header(1, "op"), op="move", obstacle_id=d.id, cx_m=second.cx_m, cy_m=second.cy_m
            )
            world_sub = runtime.fifo_subscriber(session, keys.world(RUN))
            try:
                reply = request(session, RUN, move, 5.0)
                assert reply is not None and reply.ok, reply
                # the keeper publishes the new revision right after its reply: once it reached this
                # session through the router, the AP's copy is on its way too
                deadline = time.monotonic() + 10.0
                seen = 0
                while seen < reply.revision and time.monotonic() < deadline:
                    for sample in runtime.drain(world_sub):
                        seen = max(seen, decode(WorldLayout, sample.payload.to_bytes()).revision)
                    time.sleep(0.005)
                assert seen == reply.revision
            finally:
                world_sub.undeclare()
            time.sleep(0.2)
            exp.radio.set_obstacles((a, second))
            got = tick(1, -0.5, 0.9)
            assert _fields(got) == exp.step(1, -0.5, 0.9, "ap2")["ap2"]
            assert got.snr_db > base_db - 1.0  # the shadow left with the shelf
            got = tick(2, -1.5, -0.9)  # now behind the shelf's new place
            assert _fields(got) == exp.step(2, -1.5, -0.9, "ap2")["ap2"]
        finally:
            listen.close()
    ap.send_signal(signal.SIGTERM)
    assert ap.wait(timeout=5) == 0, ap.stderr.read()
    assert "'world_updates': 2" in ap.stdout.read()


def test_core_on_the_warehouse_uses_the_modelled_map_every_process_builds() -> None:
    """No measurement: the map is the model's, with fading from the scenario's rf/map stream (as
    edge.env builds it); 8 APs give 8-vectors, and the AP publishes its own element."""
    wh = load_scenario("warehouse")
    core = ApCore(wh, "ap5", RUN, Stamper(RUN, "ap5", 1))
    assert core.radio.measured.meta["source"] == "propagation model"
    faded = core.radio.measured.samples_db[4, 50, 30]
    assert faded.size == 120 and 0.02 < faded.std() < 0.1  # the temporal fading is there
    # the fading comes from the rf/map stream: its first normal is the first sample's innovation
    from twin import rf

    params = core.radio.params
    first = stream(wh.seed, "rf", "map").standard_normal()
    scale = params.fading_std_db / rf.expected_sample_std_factor(120, params.fading_rho)
    model_db = rf.mean_snr_map_db(wh, params=params)[2][0, 0, 0]
    assert core.radio.measured.samples_db[0, 0, 0, 0] == pytest.approx(model_db + first * scale, abs=1e-12)
    exp = Expected(wh, wh.seed, "r0", radio=core.radio)
    robot = Stamper(RUN, "r0", 1)
    for tick, (x, y, ap) in enumerate(
        [(30.0, 9.0, ""), (31.0, 9.5, "ap5"), (44.0, 20.0, "ap8"), (44.0, 21.0, "ap8")]
    ):
        link = core.handle_truth(_truth(robot, "r0", tick, x, y, ap), 0.0)
        want = exp.step(tick, x, y, ap)
        assert _fields(link) == want["ap5"]
        assert len(want) == 8
    assert core.handle_truth(_truth(robot, "r0", 9, 44.0, 21.0, "ap8"), 0.0).associated is False
