"""The clock's stepping rules with injected time and a scripted transport (no processes)."""

from __future__ import annotations

import pytest

from proto.messages import SCHEMA_VERSION, Ack, Header, RobotTruth
from scenarios.clock import ClockConfig, ClockRunner, Lockstep, Party


def _h(sender: str, tick: int) -> Header:
    return Header(v=SCHEMA_VERSION, run="t", sender=sender, boot=1, tick=tick, seq=tick + 1)


class FakeTime:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(s, 1e-4)


class ScriptedWorld:
    """Every party acks each tick after its delay (seconds of fake time); None never acks.

    Robots report truth with the tick, and `reach_at[rid]` is the tick at which a robot reports reached.
    """

    def __init__(
        self, time: FakeTime, delays: dict[Party, float | None], reach_at: dict[str, int] | None = None
    ):
        self.time = time
        self.delays = delays
        self.reach_at = reach_at or {}
        self.pending: list[tuple[float, object]] = []
        self.published: list[tuple[int, float, bool, float]] = []  # (tick, dt_s, stop, at)
        self.modes: list[str] = []  # Clock.acks of each published tick

    def publish_clock(self, tick: int, dt_s: float, stop: bool, acks: str = "all") -> None:
        self.published.append((tick, dt_s, stop, self.time.t))
        self.modes.append(acks)
        if stop:
            return
        if acks == "edge":
            self._edge_speaks(tick)
            return
        for party, delay in self.delays.items():
            if delay is None:
                continue
            at = self.time.t + delay
            if party.role == "robot":
                reached = tick >= self.reach_at.get(party.ident, 10**9)
                truth = RobotTruth(
                    h=_h(party.ident, tick), robot_id=party.ident, x_m=0.0, y_m=0.0, yaw_rad=0.0,
                    lv_mps=0.0, av_radps=0.0, collided=False, reached=reached,
                )  # fmt: skip
                self.pending.append((at, truth))
            self.pending.append((at, Ack(h=_h(party.ident, tick), role=party.role, ident=party.ident)))

    def _edge_speaks(self, tick: int) -> None:
        """Clock(acks="edge"): only the edge acks, once the others are in or after the edge's own
        timeout `edge_timeout_s`, naming the robots and APs it closed the tick without."""
        others = {p: d for p, d in self.delays.items() if p.role != "edge"}
        on_time = [d for d in others.values() if d is not None and d <= self.edge_timeout_s]
        at = self.time.t + max(on_time + [self.delays[EDGE] or 0.0])
        if any(d is None or d > self.edge_timeout_s for d in others.values()):
            at = self.time.t + self.edge_timeout_s
        lacked = [p for p, d in others.items() if d is None or d > self.edge_timeout_s]
        ack = Ack(
            h=_h("edge", tick),
            role="edge",
            ident="edge",
            without_robots=[p.ident for p in lacked if p.role == "robot"],
            without_aps=[p.ident for p in lacked if p.role == "ap"],
        )
        self.pending.append((at, ack))

    edge_timeout_s = 0.3

    def poll(self) -> list:
        ready = [m for at, m in self.pending if at <= self.time.t]
        self.pending = [(at, m) for at, m in self.pending if at > self.time.t]
        return ready


R0, R1, AP, EDGE = Party("robot", "r0"), Party("robot", "r1"), Party("ap", "ap1"), Party("edge", "edge")


def make(cfg: ClockConfig, delays, reach_at=None, hook=None):
    ft = FakeTime()
    world = ScriptedWorld(ft, delays, reach_at)
    robots = [p.ident for p in delays if p.role == "robot"]
    runner = ClockRunner(cfg, delays.keys(), robots, world, now=ft.now, sleep=ft.sleep, hook=hook)
    return ft, world, runner


def test_lockstep_waits_for_every_ack_then_advances():
    ft, world, runner = make(ClockConfig(steps=5), {R0: 0.010, R1: 0.003, AP: 0.001, EDGE: 0.020})
    result = runner.run()
    ticks = [p for p in world.published if not p[2]]
    assert [p[0] for p in ticks] == [0, 1, 2, 3, 4]
    # each tick is published only after the slowest party (the edge, 20 ms) acked the previous one
    gaps = [b[3] - a[3] for a, b in zip(ticks, ticks[1:], strict=False)]
    assert all(0.020 <= g < 0.022 for g in gaps), gaps
    assert world.published[-1][:3] == (5, 0.1, True)
    assert result.ticks == 5 and result.lost == {} and result.reason == "5 steps"


def test_a_laggard_loses_the_tick_after_the_timeout_and_the_run_goes_on():
    ft, world, runner = make(ClockConfig(steps=3, ack_timeout_s=0.5), {R0: 0.001, R1: None, EDGE: 0.002})
    result = runner.run()
    assert result.lost == {"robot r1": [0, 1, 2]}
    ticks = [p for p in world.published if not p[2]]
    assert [round(b[3] - a[3], 3) for a, b in zip(ticks, ticks[1:], strict=False)] == [0.5, 0.5]


def test_a_dropped_party_is_no_longer_awaited():
    calls = {"n": 0}

    def hook():
        calls["n"] += 1
        if runner.lockstep.tick == 2:
            runner.drop(R1)

    ft, world, runner = make(
        ClockConfig(steps=4, ack_timeout_s=0.5), {R0: 0.001, R1: None, EDGE: 0.001}, hook=hook
    )
    result = runner.run()
    # r1 is awaited (and lost) on ticks 0 and 1, then dropped while tick 2 is open
    assert result.lost == {"robot r1": [0, 1]}
    assert result.ticks == 4


def test_edge_acks_close_each_tick_on_the_edge_alone_and_count_what_it_lacked():
    cfg = ClockConfig(steps=3, ack_timeout_s=0.5, edge_acks=True)
    ft, world, runner = make(cfg, {R0: 0.001, R1: None, AP: 0.002, EDGE: 0.003})
    result = runner.run()
    assert world.modes == ["edge"] * 4  # three ticks and the stop
    # r1 never sends: the edge closes each tick at its 0.3 s timeout and names it
    assert result.lost == {"robot r1": [0, 1, 2]}
    ticks = [p for p in world.published if not p[2]]
    assert [round(b[3] - a[3], 3) for a, b in zip(ticks, ticks[1:], strict=False)] == [0.3, 0.3]
    # real time and runs without an edge keep every party's ack
    assert make(ClockConfig(steps=2, rtf=2.0, edge_acks=True), {R0: 0.001, EDGE: 0.001})[2].ack_mode == "all"
    assert make(ClockConfig(steps=2, edge_acks=True), {R0: 0.001, AP: 0.001})[2].ack_mode == "all"


def test_stops_when_every_active_robot_is_done():
    ft, world, runner = make(
        ClockConfig(steps=100), {R0: 0.001, R1: 0.001, EDGE: 0.001}, reach_at={"r0": 3, "r1": 6}
    )
    result = runner.run()
    assert result.reason.startswith("all robots reached")
    assert result.ticks == 7  # tick 6 is the first at which both have reported reached
    assert world.published[-1][2] is True


def test_real_time_paces_ticks_and_never_waits():
    # A party that never acks must not slow real time down; its missed deadlines count as lost.
    ft, world, runner = make(ClockConfig(steps=10, rtf=2.0), {R0: 0.001, EDGE: None})
    result = runner.run()
    ticks = [p for p in world.published if not p[2]]
    assert [p[0] for p in ticks] == list(range(10))
    for k, p in enumerate(ticks):
        assert k * 0.05 <= p[3] < k * 0.05 + 0.003  # dt 0.1 s at 2x wall speed
    assert result.lost == {"edge edge": list(range(10))}


def test_owner_stop_ends_the_run_with_a_stop_clock():
    ft, world, runner = make(
        ClockConfig(),
        {R0: 0.001, EDGE: 0.001},
        hook=lambda: runner.tick >= 3 and runner.request_stop("signal"),
    )
    result = runner.run()
    assert result.reason == "signal" and result.ticks == 3 and world.published[-1][2] is True


def test_lockstep_ignores_stale_and_foreign_acks():
    ls = Lockstep([R0, EDGE], timeout_s=1.0)
    ls.begin(5, 0.0)
    ls.ack("robot", "r0", 4)  # late ack for a closed tick
    ls.ack("ap", "zz", 5)  # not a party of this run
    assert not ls.complete() and ls.late_acks == 1 and ls.unknown_acks == {Party("ap", "zz"): 1}
    ls.ack("robot", "r0", 5)
    ls.ack("edge", "edge", 5)
    assert ls.complete() and ls.finish(0.1).laggards == ()


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"dt_s": 0.0}, "dt_s"),
        ({"steps": 0}, "--steps"),
        ({"rtf": -1.0}, "--rtf"),
        ({"ack_timeout_s": 0}, "timeout"),
    ],
)
def test_bad_config_names_the_setting(kw, needle):
    with pytest.raises(ValueError, match=needle):
        ClockConfig(**kw)


def test_the_truth_relay_sends_each_tick_once_complete_or_late_and_late_truths_alone():
    from scenarios.clock import TruthRelay

    def truth(rid: str, tick: int) -> RobotTruth:
        return RobotTruth(
            h=_h(rid, tick), robot_id=rid, x_m=0.0, y_m=0.0, yaw_rad=0.0,
            lv_mps=0.0, av_radps=0.0, collided=False, reached=False,
        )  # fmt: skip

    relay, robots = TruthRelay(timeout_s=0.4), {"r0", "r1"}
    assert relay.awaited(robots) == 2
    assert relay.offer(truth("r0", 0), robots, 0.0) == [] and relay.due(robots, 0.1) == []
    assert relay.offer(truth("r0", 0), robots, 0.0) == [] and relay.duplicates == 1  # named once per batch
    assert relay.awaited(robots) == 1
    ((tick, truths),) = relay.offer(truth("r1", 0), robots, 0.1)  # complete: out at once
    assert tick == 0 and [t.robot_id for t in truths] == ["r0", "r1"] and relay.due(robots, 0.1) == []
    relay.offer(truth("r0", 1), robots, 1.0)  # r1 is slow: the batch goes out at the timeout without it
    assert relay.due(robots, 1.3) == []
    ((tick, truths),) = relay.due(robots, 1.41)
    assert tick == 1 and [t.robot_id for t in truths] == ["r0"] and relay.partial == 1
    ((tick, truths),) = relay.offer(truth("r1", 1), robots, 1.5)  # late: relayed at once, alone
    assert tick == 1 and [t.robot_id for t in truths] == ["r1"] and relay.late == 1


def test_darwin_up_has_the_children_read_the_relay_whenever_robots_have_peers_in_lockstep():
    from scenarios.cmd_up import RELAY_MIN_ROBOTS, UpConfig, child_settings, relays_truth, resolve

    def flagged(cfg: UpConfig) -> set[str]:
        sc, path = resolve(cfg)
        return {
            role
            for role, s in child_settings(cfg, sc, path, "runA", "tcp/x:1").items()
            if s.get("truth_relay")
        }

    few = UpConfig(scenario="s2", robots=RELAY_MIN_ROBOTS - 1, sink=False)
    many = UpConfig(scenario="s2", robots=RELAY_MIN_ROBOTS, sink=False)
    assert flagged(few) == set() and not relays_truth(few, resolve(few)[0])
    assert flagged(many) == {"world", "ap", "robot"}  # the edge never reads truth
    assert RELAY_MIN_ROBOTS == 2  # one robot has no peers to relay to
    forced = UpConfig(scenario="s2", robots=1, sink=False, truth_relay=True)
    assert flagged(forced) == {"world", "ap", "robot"}
    real_time = UpConfig(scenario="s2", robots=RELAY_MIN_ROBOTS, sink=False, rtf=1.0)
    assert flagged(real_time) == set()  # the clock relays in lockstep only
