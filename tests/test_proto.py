"""The wire protocol: round trips, plain-msgpack readability, and the bad-input matrix."""

from __future__ import annotations

import json
import math

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from proto import keys
from proto.codec import ProtoError, decode, decode_any, encode
from proto.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Ack,
    Clock,
    Command,
    EdgeEvent,
    Header,
    LinkBatch,
    LinkEntry,
    Obstacle,
    RobotTruth,
    StepReward,
    TruthBatch,
    Uplink,
    WorldLayout,
    WorldOp,
    WorldOpReply,
    float32_bin,
)
from proto.samples import sample_messages, sample_uplink
from proto.stamp import Freshness, Stamper

SAMPLES = sample_messages("run1")

# ---------------------------------------------------------------- hypothesis strategies

ids = st.from_regex(r"^[A-Za-z0-9_.-]{1,64}$", fullmatch=True).filter(lambda s: s not in (".", ".."))
counts = st.integers(0, 2**63 - 1)


def floats(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


headers = st.builds(
    Header, v=st.just(SCHEMA_VERSION), run=ids, sender=ids, boot=counts, tick=counts, seq=counts
)
coord, speed = floats(-1e4, 1e4), floats(-100, 100)
obstacles = st.builds(
    Obstacle,
    id=ids,
    cx_m=coord,
    cy_m=coord,
    w_m=floats(1e-3, 1e4),
    h_m=floats(1e-3, 1e4),
    height_m=floats(1e-3, 1e4),
    confidence=floats(0, 1),
    last_seen_tick=counts,
)
f32 = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=32)


@st.composite
def uplinks(draw):
    laser = draw(st.lists(f32, max_size=360))
    camera = draw(st.lists(f32, max_size=64))
    return Uplink(
        h=draw(headers),
        robot_id=draw(ids),
        odom_x_m=draw(coord),
        odom_y_m=draw(coord),
        odom_yaw_rad=draw(floats(-1e3, 1e3)),
        lv_mps=draw(speed),
        av_radps=draw(speed),
        imu_wz_radps=draw(speed),
        imu_ax_mps2=draw(floats(-1e3, 1e3)),
        laser_n=len(laser),
        laser=float32_bin(laser),
        camera_n=len(camera),
        camera=float32_bin(camera),
        cmd_seq=draw(counts),
    )


@st.composite
def step_rewards(draw, max_tick: int):
    """A StepReward of a tick up to the carrying message's, whose total is the sum of its terms."""
    nav = {t: draw(floats(-1e3, 1e3)) for t in NAV_TERMS}
    omega, phi = draw(floats(0, 1.5)), draw(floats(-1.5, 0))
    network = omega + phi
    total = sum(nav.values()) + network
    return StepReward(
        tick=draw(st.integers(0, max_tick)), **nav, omega=omega, phi=phi, network=network, total=total
    )


NAV_TERMS = ("progress", "arrival", "obstacle", "laser", "linear", "angular")


def truths(header_strategy):
    return st.builds(
        RobotTruth,
        h=header_strategy,
        robot_id=ids,
        x_m=coord,
        y_m=coord,
        yaw_rad=floats(-1e3, 1e3),
        lv_mps=speed,
        av_radps=speed,
        collided=st.booleans(),
        reached=st.booleans(),
        cmd_seq=counts,
        stopped_by_watchdog=st.booleans(),
    )


# a LinkBatch entry's fields (one robot's link on the batch's AP)
LINK_FIELDS = dict(
    robot_id=ids,
    snr_db=floats(-200, 200),
    associated=st.booleans(),
    outage=st.booleans(),
    in_handover=st.booleans(),
    until_tick=counts,
)

STRATEGIES = {
    Clock: st.builds(
        Clock, h=headers, dt_s=floats(1e-6, 10), stop=st.booleans(), acks=st.sampled_from(["all", "edge"])
    ),
    RobotTruth: truths(headers),
    # a relayed batch: every truth of the batch's own run, each robot once
    TruthBatch: headers.flatmap(
        lambda h: st.builds(
            TruthBatch,
            h=st.just(h),
            truths=st.lists(
                truths(headers.map(lambda th: msgspec.structs.replace(th, run=h.run))),
                max_size=3,
                unique_by=lambda t: t.robot_id,
            ),
        )
    ),
    Uplink: uplinks(),
    Command: headers.flatmap(
        lambda h: st.builds(
            Command,
            h=st.just(h),
            robot_id=ids,
            lv_mps=speed,
            av_radps=speed,
            ap_id=ids,
            for_tick=counts,
            stop=st.booleans(),
            reward=st.none() | step_rewards(h.tick),
        )
    ),
    LinkBatch: st.builds(
        LinkBatch,
        h=headers,
        ap_id=ids,
        links=st.lists(
            st.builds(LinkEntry, **LINK_FIELDS),
            max_size=4,
            unique_by=lambda e: e.robot_id,
        ),
    ),
    WorldLayout: st.builds(
        WorldLayout,
        h=headers,
        revision=counts,
        obstacles=st.lists(obstacles, max_size=5),
        cause=st.text(max_size=50),
    ),
    WorldOp: st.builds(
        WorldOp,
        h=headers,
        op=st.sampled_from(["list", "add", "move", "remove"]),
        obstacle_id=ids,
        cx_m=st.none() | coord,
        cy_m=st.none() | coord,
        w_m=st.none() | floats(1e-3, 1e4),
        h_m=st.none() | floats(1e-3, 1e4),
    ),
    WorldOpReply: st.builds(
        WorldOpReply,
        h=headers,
        ok=st.booleans(),
        revision=counts,
        error=st.text(max_size=50),
        obstacles=st.lists(obstacles, max_size=3),
    ),
    EdgeEvent: st.builds(
        EdgeEvent,
        h=headers,
        kind=st.sampled_from(["trigger", "swap", "safety_stop", "twin_instance"]),
        robot_id=st.just("") | ids,
        text=st.text(max_size=80),
        similarity=st.none() | floats(0, 1),
        values=st.dictionaries(ids, floats(-1e12, 1e12), max_size=4),
        obstacles=st.lists(obstacles, max_size=3),
    ),
    Ack: st.builds(
        Ack,
        h=headers,
        role=st.sampled_from(["robot", "ap", "edge"]),
        ident=ids,
        without_robots=st.lists(ids, max_size=3),
        without_aps=st.lists(ids, max_size=3),
    ),
}


def test_every_message_type_has_a_strategy_and_a_sample():
    assert set(STRATEGIES) == set(MESSAGE_TYPES)
    assert {type(m) for _, m in SAMPLES} == set(MESSAGE_TYPES)


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_round_trip(cls, data):
    msg = data.draw(STRATEGIES[cls])
    wire = encode(msg)
    assert decode(cls, wire) == msg
    assert decode_any(wire) == msg
    # Plain msgpack reads it as a map with field names and the type tag.
    plain = msgpack.unpackb(wire, raw=False)
    assert plain["msg"] == cls.__struct_config__.tag
    assert plain["h"]["v"] == SCHEMA_VERSION


def test_arrays_are_little_endian_float32_bins_with_declared_length():
    up = sample_uplink(Stamper("r", "r0", 1), 5)
    plain = msgpack.unpackb(encode(up), raw=False)
    assert isinstance(plain["laser"], bytes) and plain["laser_n"] == 360
    np.testing.assert_array_equal(
        np.frombuffer(plain["laser"], "<f4"), np.linspace(0.12, 3.5, 360).astype("<f4")
    )
    assert len(plain["camera"]) == 4 * plain["camera_n"] == 4 * 1920
    np.testing.assert_allclose(up.laser_m()[[0, -1]], [0.12, 3.5], rtol=1e-6)


# ---------------------------------------------------------------- the bad-input matrix


def expect_error(cls, wire, field_part: str | None = None, reason_part: str | None = None) -> ProtoError:
    with pytest.raises(ProtoError) as info:
        decode(cls, wire)
    err = info.value
    assert err.message == cls.__struct_config__.tag
    if field_part is not None:
        assert field_part in err.field, err
    if reason_part is not None:
        assert reason_part in err.reason.lower(), err
    return err


def plain_of(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def pack(doc) -> bytes:
    return msgpack.packb(doc, use_bin_type=True)


@pytest.mark.parametrize("key,msg", SAMPLES, ids=[type(m).__name__ for _, m in SAMPLES])
def test_truncation_at_every_offset_and_trailing_bytes(key, msg):
    wire = encode(msg)
    cls = type(msg)
    step = max(1, len(wire) // 400)  # the uplink is ~9 kB: every offset of the header, sampled after
    offsets = list(range(0, min(len(wire), 200))) + list(range(200, len(wire), step))
    for cut in offsets:
        with pytest.raises(ProtoError):
            decode(cls, wire[:cut])
    expect_error(cls, wire + b"\x00", reason_part="trailing")


@pytest.mark.parametrize(
    "blob,why",
    [
        (b"", "empty"),
        (b"\xc1", "reserved byte"),
        (b"\x91" * 100_000 + b"\x00", "deep nesting"),
        (b"\xdd\xff\xff\xff\xff", "array header claiming 4 G elements"),
        (b"\xdf\xff\xff\xff\xff", "map header claiming 4 G entries"),
        (b"\xc6\xff\xff\xff\xff", "bin header claiming 4 GiB"),
        (b"\xdb\xff\xff\xff\xff", "str header claiming 4 GiB"),
        (b"\xc0", "nil"),
        (b"\x01", "an int"),
        (pack([1, 2, 3]), "an array"),
        (b"\x00" * (2 << 20), "over the frame bound"),
    ],
)
@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_garbage_raises_only_proto_error(cls, blob, why):
    expect_error(cls, blob)


def test_non_bytes_input_is_a_proto_error():
    with pytest.raises(ProtoError):
        decode(Clock, 12345)  # type: ignore[arg-type]


def test_bool_is_not_an_int():
    doc = plain_of(SAMPLES[0][1])
    doc["h"]["tick"] = True
    expect_error(Clock, pack(doc), "h.tick", "bool")


@pytest.mark.parametrize(
    "field,value",
    [
        ("x_m", "1.0"),
        ("collided", 1),
        ("robot_id", 7),
        ("yaw_rad", None),
        ("lv_mps", [0.1]),
        ("reached", "yes"),
    ],
)
def test_each_wrong_type(field, value):
    doc = plain_of(SAMPLES[1][1])
    doc[field] = value
    expect_error(RobotTruth, pack(doc), field)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", ["x_m", "yaw_rad", "lv_mps"])
def test_non_finite_scalars(field, value):
    doc = plain_of(SAMPLES[1][1])
    doc[field] = value
    expect_error(RobotTruth, pack(doc), field)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("field,index", [("laser", 0), ("laser", 359), ("camera", 1000)])
def test_non_finite_inside_arrays(field, index, value):
    doc = plain_of(SAMPLES[2][1])
    arr = np.frombuffer(doc[field], "<f4").copy()
    arr[index] = value
    doc[field] = arr.tobytes()
    err = expect_error(Uplink, pack(doc), field, "non-finite")
    assert f"index {index}" in err.reason


@pytest.mark.parametrize("field,delta", [("laser", -1), ("laser", 1), ("camera", 5)])
def test_array_length_must_match_declaration(field, delta):
    doc = plain_of(SAMPLES[2][1])
    doc[f"{field}_n"] += delta
    expect_error(Uplink, pack(doc), field, "float32 values")


def test_oversized_arrays_and_strings_are_rejected():
    doc = plain_of(SAMPLES[2][1])
    doc["camera"] = b"\x00" * (4 * 8193)
    doc["camera_n"] = 8193
    expect_error(Uplink, pack(doc), "camera")
    doc = plain_of(SAMPLES[1][1])
    doc["robot_id"] = "r" * 65
    expect_error(RobotTruth, pack(doc), "robot_id")
    doc["robot_id"] = "r0/../r1"  # not a safe key chunk
    expect_error(RobotTruth, pack(doc), "robot_id")


@pytest.mark.parametrize("where", ["top", "header", "nested obstacle"])
def test_unknown_fields(where):
    doc = plain_of(next(m for _, m in SAMPLES if type(m) is WorldLayout))
    if where == "top":
        doc["extra"] = 1
        field = "extra"
    elif where == "header":
        doc["h"]["extra"] = 1
        field = "h.extra"
    else:
        doc["obstacles"][0]["extra"] = 1
        field = "extra"
    err = expect_error(WorldLayout, pack(doc), field, "unknown field")
    assert err.field.endswith("extra")


def test_future_version_is_reported_as_such_even_with_new_fields():
    doc = plain_of(SAMPLES[1][1])
    doc["h"]["v"] = SCHEMA_VERSION + 1
    expect_error(RobotTruth, pack(doc), "h.v", "unknown schema version")
    doc["brand_new_field"] = [1, 2]
    expect_error(RobotTruth, pack(doc), "h.v", "unknown schema version")


def test_a_frame_of_a_removed_message_type_names_its_cause():
    # "link" (one LinkState) and "assoc" (Association) are gone: a build that still sends them is
    # refused by its schema version, and a frame of the current version by its unknown tag
    link = plain_of(SAMPLES[1][1])
    link.update(msg="link", ap_id="ap1")
    with pytest.raises(ProtoError, match="unknown schema version 2") as old:
        decode_any(pack({**link, "h": {**link["h"], "v": 2}}))
    assert old.value.field == "h.v"
    for tag in ("link", "assoc"):
        with pytest.raises(ProtoError, match=f"Invalid value '{tag}'"):
            decode_any(pack({**link, "msg": tag}))


def test_wrong_message_type_on_a_key():
    with pytest.raises(ProtoError):
        decode(Command, encode(SAMPLES[1][1]))


def test_robot_id_in_payload_must_match_the_key():
    key, msg = SAMPLES[3]
    parsed = keys.parse(key)
    assert decode(Command, encode(msg), robot_id=parsed.robot_id) == msg
    err = pytest.raises(ProtoError, decode, Command, encode(msg), robot_id="r7").value
    assert err.field == "robot_id" and "r7" in err.reason


def test_a_command_carries_the_edges_step_reward_and_a_bad_one_names_the_cause():
    """Command.reward: absent (an older edge, or a robot's first frame) still decodes; a reward of
    a later tick than its message, a total that is not the sum of its terms, an unbounded or a
    missing term are refused, each by name."""
    key, cmd = SAMPLES[3]
    assert isinstance(cmd, Command) and cmd.reward is None
    old = plain_of(cmd)
    old.pop("reward", None)  # what an edge without the field sends
    assert decode(Command, pack(old)).reward is None
    nav = dict(progress=42.0, arrival=0.0, obstacle=-80.0, laser=-3.0, linear=-2.0, angular=0.0)
    good = StepReward(tick=cmd.h.tick, **nav, omega=0.8, phi=-0.4, network=0.4, total=sum(nav.values()) + 0.4)
    with_reward = msgspec.structs.replace(cmd, reward=good)
    assert decode(Command, encode(with_reward), robot_id="r0").reward == good
    doc = plain_of(with_reward)
    doc["reward"]["tick"] = cmd.h.tick + 1
    expect_error(Command, pack(doc), "reward.tick", f"reward of tick {cmd.h.tick + 1} in a message of tick")
    doc = plain_of(with_reward)
    doc["reward"]["total"] += 1.0
    expect_error(Command, pack(doc), "reward.total", "is not the sum of its terms")
    for bad in (math.nan, 1e9, "1.0"):
        doc = plain_of(with_reward)
        doc["reward"]["progress"] = bad
        expect_error(Command, pack(doc), "reward.progress")
    doc = plain_of(with_reward)
    del doc["reward"]["laser"]
    expect_error(Command, pack(doc), "reward", "laser")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise_anything_but_proto_error(blob):
    for cls in (Uplink, WorldLayout, EdgeEvent):
        try:
            decode(cls, blob)
        except ProtoError:
            pass


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_mutated_frames_never_raise_anything_but_proto_error(data):
    _, msg = data.draw(st.sampled_from(SAMPLES))
    wire = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        wire[data.draw(st.integers(0, len(wire) - 1))] = data.draw(st.integers(0, 255))
    try:
        decode(type(msg), bytes(wire))
    except ProtoError:
        pass


def test_msgspec_and_plain_msgpack_write_the_same_bytes():
    msg = SAMPLES[1][1]
    assert msgpack.packb(msgspec.to_builtins(msg), use_bin_type=True) == encode(msg)


# ---------------------------------------------------------------- keys and freshness


def test_keys_round_trip_and_runs_do_not_mix():
    assert keys.parse(keys.links("runA", "ap2")) == keys.ParsedKey("runA", "links", ap_id="ap2")
    assert keys.all_links("runA") == "darwin/runA/ap/*/links"
    assert keys.parse(keys.cmd("runB", "r0")).kind == "cmd"
    assert keys.parse(keys.alive("runA", "robot", "r0")).role == "robot"
    assert keys.uplink("a", "r0") != keys.uplink("b", "r0")
    for builder in (keys.clock, keys.world, keys.world_op, keys.edge_event):
        assert keys.parse(builder("x")).run == "x"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a$b", "x" * 65, ".."])
def test_bad_ids_are_refused(bad):
    with pytest.raises(keys.KeyExprError):
        keys.truth("run", bad)


@pytest.mark.parametrize(
    "key",
    [
        "other/run/clock",
        "darwin/run/robot/r0/foo",
        "darwin/run",
        "darwin/r*/clock",
        # keys nobody publishes any more: a single link state, the edge's association record
        "darwin/run/ap/ap1/link/r0",
        "darwin/run/edge/assoc/r0",
    ],
)
def test_bad_keys_are_refused(key):
    with pytest.raises(keys.KeyExprError):
        keys.parse(key)


def test_freshness_drops_replays_and_accepts_restarts():
    fresh = Freshness("run")
    old = Stamper("run", "edge", boot=100)
    h1, h2 = old.header(1), old.header(2)
    assert fresh.check(h2) is None
    assert fresh.check(h1) == "stale_seq"
    assert fresh.check(h2) == "stale_seq"  # a duplicate is a replay
    restarted = Stamper("run", "edge", boot=200)
    assert fresh.check(restarted.header(1)) is None  # seq restarts with the new boot epoch
    assert fresh.check(old.header(3)) == "stale_boot"
    assert fresh.check(Stamper("other", "edge", 300).header(1)) == "foreign_run"


def test_a_link_batch_carries_its_entries_and_a_bad_one_names_the_cause():
    key, batch = next((k, m) for k, m in SAMPLES if isinstance(m, LinkBatch))
    assert keys.parse(key).ap_id == "ap1"
    got = decode(LinkBatch, encode(batch), ap_id="ap1")
    assert got == batch and [e.robot_id for e in got.links] == ["r0", "r1"]
    assert got.entry("r1") is got.links[1] and got.entry("r9") is None
    with pytest.raises(ProtoError, match="payload names 'ap1' but the key names 'ap2'"):
        decode(LinkBatch, encode(batch), ap_id="ap2")
    twice = msgspec.structs.replace(batch, links=[batch.links[0], batch.links[0]])
    with pytest.raises(ProtoError, match=r"links\[1\].robot_id.*'r0' appears twice"):
        decode(LinkBatch, encode(twice))


def test_reliable_publishers_block_and_express_is_a_switch(monkeypatch):
    """proto.runtime: reliable publishers block rather than drop and batch by default;
    DARWIN_ZENOH_EXPRESS=1 makes their puts express (sent at once). A burst across two keys
    arrives complete and in order per key either way."""
    import time

    from proto import runtime
    from tests.helpers import loopback_pair

    with loopback_pair() as (rs, cs):
        inbox = runtime.Inbox()
        try:
            ch = inbox.subscribe(rs, "rt/**")
            time.sleep(0.3)  # the subscription reaches the client
            monkeypatch.delenv(runtime.EXPRESS_ENV, raising=False)
            batched = runtime.reliable_publisher(cs, "rt/b")
            monkeypatch.setenv(runtime.EXPRESS_ENV, "1")
            fast = runtime.reliable_publisher(cs, "rt/a")
            for i in range(100):
                fast.put(str(i).encode())
                batched.put(str(i).encode())
            got: list = []
            deadline = time.monotonic() + 5.0
            while len(got) < 200 and time.monotonic() < deadline:
                inbox.wait(0.1)
                got += list(runtime.drain(ch))
            for key, express in (("rt/a", True), ("rt/b", False)):
                mine = [s for s in got if str(s.key_expr) == key]
                assert [int(s.payload.to_bytes()) for s in mine] == list(range(100))
                assert all(s.express == express for s in mine)
                assert all(s.congestion_control == runtime.zenoh.CongestionControl.BLOCK for s in mine)
            fast.undeclare()
            batched.undeclare()
        finally:
            inbox.close()


def test_a_truth_batch_names_each_robot_once_and_carries_only_its_runs_truths():
    truth = next(m for _, m in SAMPLES if isinstance(m, RobotTruth))
    batch = TruthBatch(h=Stamper(truth.h.run, "clock", 1).header(truth.h.tick, "truths"), truths=[truth])
    assert decode(TruthBatch, encode(batch)).truths == [truth]
    assert keys.parse(keys.truths("runA")) == keys.ParsedKey("runA", "truths")
    with pytest.raises(ProtoError, match=r"truths\[1\].robot_id.*'r0' appears twice"):
        decode(TruthBatch, encode(msgspec.structs.replace(batch, truths=[truth, truth])))
    foreign = msgspec.structs.replace(truth, h=msgspec.structs.replace(truth.h, run="elsewhere"))
    with pytest.raises(ProtoError, match=r"truths\[0\].h': a truth of another schema version or run"):
        decode(TruthBatch, encode(msgspec.structs.replace(batch, truths=[foreign])))


# -- header rules (proto.stamp, docs/architecture.md "Header rules") ----------------------------

NOW_NS = 1_700_000_000 * 10**9


def test_a_boot_in_the_future_is_refused_and_does_not_lock_out_the_real_sender():
    from proto.stamp import BOOT_FUTURE_SLACK_NS

    fresh = Freshness("run", now_ns=lambda: NOW_NS)
    real = Stamper("run", "edge", boot=NOW_NS - 10**9)
    assert fresh.check(real.header(1)) is None
    forged = Stamper("run", "edge", boot=2**63 - 1).header(1)
    assert fresh.check(forged) == "future_boot"
    assert fresh.check(real.header(2)) is None  # the real sender goes on
    within = Stamper("run", "edge", boot=NOW_NS + BOOT_FUTURE_SLACK_NS).header(1)
    assert fresh.check(within) is None  # a clock skew within the stated slack is no reason to refuse
    restarted = Stamper("run", "edge", boot=NOW_NS + BOOT_FUTURE_SLACK_NS + 1)
    assert fresh.check(restarted.header(1)) == "future_boot"


def test_a_seq_far_beyond_the_last_is_refused_within_one_boot():
    from proto.messages import Header
    from proto.stamp import SEQ_WINDOW

    fresh = Freshness("run", now_ns=lambda: NOW_NS)
    real = Stamper("run", "edge", boot=5)
    assert fresh.check(real.header(1)) is None
    jump = Header(v=SCHEMA_VERSION, run="run", sender="edge", boot=5, tick=1, seq=2**63 - 1)
    assert fresh.check(jump) == "seq_window"
    assert fresh.check(real.header(2)) is None
    near = Header(v=SCHEMA_VERSION, run="run", sender="edge", boot=5, tick=1, seq=2 + SEQ_WINDOW)
    assert fresh.check(near) is None


def test_tick_windows():
    from proto.stamp import TICK_WINDOW, clock_tick_window, tick_window

    assert tick_window(2**62, None) is None  # nothing known yet: a late joiner takes what comes
    assert tick_window(2**62, 10) == "tick_window"
    assert tick_window(10 + TICK_WINDOW, 10) is None and tick_window(11 + TICK_WINDOW, 10) == "tick_window"
    assert tick_window(0, 10 + TICK_WINDOW + 1) == "tick_window"  # far behind as well
    assert clock_tick_window(2**62, 5) == "tick_window"
    assert clock_tick_window(0, 5) is None  # a tick behind is the receiver's own stale rule


def _layout(revision: int, sender: str = "world", boot: int = 7):
    from proto.messages import Header, WorldLayout

    h = Header(v=SCHEMA_VERSION, run="run", sender=sender, boot=boot, tick=0, seq=1)
    return WorldLayout(h=h, revision=revision, obstacles=[])


def test_layouts_apply_only_from_the_keeper_and_only_the_next_revision():
    from proto.stamp import LayoutRevisions

    gate = LayoutRevisions()
    assert gate.accept(_layout(3)) is None  # the first one seen
    assert gate.accept(_layout(3)) is None  # the same again (push after query answer): a no-op
    assert gate.accept(_layout(4, sender="evil")) == "not_keeper"
    assert gate.accept(_layout(2**63 - 1)) == "revision_gap" and gate.needs_query
    assert gate.accept(_layout(2)) == "stale_revision"
    assert gate.accept(_layout(3), answered=True) is None and not gate.needs_query  # the keeper's answer
    assert gate.accept(_layout(4)) is None and gate.revision == 4  # a real edit after the forgery


def test_a_restarted_keeper_is_followed_after_a_query():
    from proto.stamp import LayoutRevisions

    gate = LayoutRevisions()
    assert gate.accept(_layout(5, boot=7)) is None
    assert gate.accept(_layout(1, boot=9)) == "stale_revision" and gate.needs_query
    assert gate.accept(_layout(1, boot=9), answered=True) is None
    assert gate.accept(_layout(2, boot=9)) is None and gate.revision == 2


# -- roles (proto.acl) and credentials (proto.runtime) -------------------------------------------


def test_the_acl_gives_each_role_only_its_own_keys():
    from proto import acl

    users = acl.users_for(["r0", "r1"], ["ap1"])
    assert users == ["robot.r0", "robot.r1", "ap.ap1", "edge", "clock", "world", "sink", "cli"]
    block = acl.access_control("run", users)
    assert block["enabled"] and block["default_permission"] == "deny"
    rules = {r["id"]: r for r in block["rules"]}
    policies = {p["id"]: p for p in block["policies"]}

    def puts(user: str) -> set[str]:
        return {k for rid in policies[user]["rules"] if "put" in rules[rid]["messages"]
                for k in rules[rid]["key_exprs"]}  # fmt: skip

    assert puts("robot.r0") == {
        "darwin/run/robot/r0/truth",
        "darwin/run/robot/r0/uplink",
        "darwin/run/ack/robot/r0",
    }
    assert puts("edge") == {"darwin/run/robot/*/cmd", "darwin/run/edge/event", "darwin/run/ack/edge/*"}
    assert puts("ap.ap1") == {"darwin/run/ap/ap1/links", "darwin/run/ack/ap/ap1"}
    assert puts("clock") == {"darwin/run/clock", "darwin/run/truths"}
    assert puts("sink") == set() and puts("cli") == set()
    assert all(k.startswith("darwin/run/") for r in block["rules"] for k in r["key_exprs"])
    with pytest.raises(ValueError, match="no Zenoh user for role"):
        acl.user_for("intruder")


def test_credentials_are_written_0600_and_bad_files_name_themselves(tmp_path):
    import json
    import stat

    from proto import runtime

    creds = runtime.generate_credentials("run", ["edge", "cli"])
    assert len(set(creds.users.values())) == 2 and all(len(p) >= 20 for p in creds.users.values())
    path = runtime.write_credentials(tmp_path / "run" / "credentials.json", creds)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    back = runtime.load_credentials(path)
    assert back.users == creds.users and back.run == "run"
    with pytest.raises(runtime.CredentialsError, match="no credentials for user 'robot.r0'"):
        back.password("robot.r0")
    one = runtime.write_credentials(tmp_path / "one.json", creds, ["cli"])
    assert json.loads(one.read_text())["users"].keys() == {"cli"}
    (tmp_path / "bad.json").write_text("[" * 100_000)
    for bad, why in (
        (tmp_path / "none.json", "no such credentials file"),
        (tmp_path / "bad.json", "not a readable"),
    ):
        with pytest.raises(runtime.CredentialsError, match=why) as err:
            runtime.load_credentials(bad)
        assert str(bad) in str(err.value) and "\n" not in str(err.value)


def test_rejects_are_counted_by_kind_and_reason_and_reported_in_one_line():
    from proto import runtime

    r = runtime.Rejects()
    r.add("clock", "malformed_clock")  # a service's own counter name: the kind is not repeated
    r.add("clock", "tick_window", n=2)
    r.absorb({"truth_stale_seq": 3, "links": 40}, ("truth_stale_seq",))
    assert r.as_dict() == {"clock/malformed": 1, "clock/tick_window": 2, "truth/stale_seq": 3}
    line = r.report_line("robot r0")
    assert runtime.parse_rejects(line) == r.as_dict()
    assert runtime.parse_rejects("robot r0 ready") is None
    assert runtime.parse_rejects(runtime.REJECTS_PREFIX + "{not json") is None


def test_every_session_bounds_message_sizes():
    from proto import runtime
    from proto.codec import MAX_FRAME_BYTES

    cfg = runtime.zenoh_config(runtime.ZenohOptions())
    (flt,) = json.loads(cfg.get_json("low_pass_filter"))
    assert flt["size_limit"] == runtime.MAX_MESSAGE_BYTES > MAX_FRAME_BYTES and flt["key_exprs"] == ["**"]
    assert json.loads(cfg.get_json("transport/link/rx/max_message_size")) == runtime.MAX_MESSAGE_BYTES
