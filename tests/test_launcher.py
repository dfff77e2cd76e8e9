"""The launcher: start, ready lines, deaths by role, TERM-grace-KILL (fake factory, fake time), then
the `darwin up` shell over a real router with stand-in children (no robot/AP/edge code needed)."""

from __future__ import annotations

import json
import os
import signal
import textwrap
from pathlib import Path

import pytest

from proto import runtime
from scenarios import launcher as launcher_mod
from scenarios.clock import Party
from scenarios.cmd_up import Hooks, UpConfig, build_specs, child_settings, resolve, run_up
from scenarios.launcher import ChildEvent, ChildSpec, Launcher, LaunchError, PopenFactory, python_argv
from twin.scenario import load_scenario


class FakeTime:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


class FakeHandle:
    def __init__(self, name: str, emit, log: list, ignores_term: bool = False) -> None:
        self.name, self.emit, self.log, self.ignores_term = name, emit, log, ignores_term
        self.pid = 1000 + len(log)
        self.dead = False

    def signal_group(self, sig: int) -> None:
        self.log.append((self.name, signal.Signals(sig).name))
        if self.dead:
            raise ProcessLookupError
        if sig == signal.SIGKILL or not self.ignores_term:
            self.dead = True
            self.emit(ChildEvent(self.name, "exit", returncode=-sig))


class FakeFactory:
    def __init__(self, ready: set[str], ignores_term: set[str] = frozenset()) -> None:
        self.ready, self.ignores_term = ready, ignores_term
        self.handles: dict[str, FakeHandle] = {}
        self.signals: list[tuple[str, str]] = []

    def __call__(self, spec: ChildSpec, emit) -> FakeHandle:
        h = FakeHandle(spec.name, emit, self.signals, spec.name in self.ignores_term)
        self.handles[spec.name] = h
        emit(ChildEvent(spec.name, "out", "starting\n"))
        if spec.name in self.ready:
            emit(ChildEvent(spec.name, "out", f"{spec.name} ready\n"))
        return h


SPECS = [
    ChildSpec("world", "world", ("w",)),
    ChildSpec("ap", "ap1", ("a",)),
    ChildSpec("robot", "r0", ("r",)),
    ChildSpec("robot", "r1", ("r",)),
    ChildSpec("edge", "edge", ("e",)),
]
ALL = {s.name for s in SPECS}


def test_start_waits_for_every_ready_line_and_stop_terms_in_reverse_order():
    ft, factory = FakeTime(), FakeFactory(ALL)
    launcher = Launcher(SPECS, factory, now=ft.now, sleep=ft.sleep, grace_s=2.0, out=lambda s: None)
    launcher.start(ready_timeout_s=5.0)
    assert launcher.alive() == [s.name for s in SPECS]
    codes = launcher.stop_all()
    assert [n for n, _ in factory.signals] == ["edge", "robot r1", "robot r0", "ap ap1", "world"]
    assert {sig for _, sig in factory.signals} == {"SIGTERM"}
    assert codes == {n: -signal.SIGTERM for n in ALL} and launcher.deaths == []  # asked to stop: no deaths


def test_a_child_that_ignores_term_is_killed_after_the_grace_period():
    ft, factory = FakeTime(), FakeFactory(ALL, ignores_term={"edge"})
    launcher = Launcher(SPECS, factory, now=ft.now, sleep=ft.sleep, grace_s=3.0, out=lambda s: None)
    launcher.start()
    t0 = ft.t
    codes = launcher.stop_all()
    assert ("edge", "SIGKILL") in factory.signals and codes["edge"] == -signal.SIGKILL
    assert 3.0 <= ft.t - t0 < 3.2  # TERM, the whole grace period, then KILL
    assert factory.signals.count(("robot r0", "SIGKILL")) == 0  # only the stubborn one


def test_a_child_that_dies_before_ready_is_named_with_its_exit_code_and_output():
    ft, factory = FakeTime(), FakeFactory(ALL - {"ap ap1"})
    launcher = Launcher(SPECS, factory, now=ft.now, sleep=ft.sleep, out=lambda s: None)
    launcher.events.put(ChildEvent("ap ap1", "err", "ap_emulator: s9.toml: no such scenario file\n"))
    launcher.events.put(ChildEvent("ap ap1", "exit", returncode=2))
    with pytest.raises(
        LaunchError, match=r"ap ap1 died \(exit code 2\) before it was ready(.|\n)*no such scenario"
    ):
        launcher.start()
    launcher.stop_all()


def test_a_silent_child_times_out_by_name():
    ft, factory = FakeTime(), FakeFactory(ALL - {"robot r1"})
    launcher = Launcher(SPECS, factory, now=ft.now, sleep=ft.sleep, out=lambda s: None)
    with pytest.raises(LaunchError, match=r"not ready within 4 s: robot r1$"):
        launcher.start(ready_timeout_s=4.0)
    launcher.stop_all()


def test_deaths_are_reported_once_with_role_and_signal():
    ft, factory = FakeTime(), FakeFactory(ALL)
    launcher = Launcher(SPECS, factory, now=ft.now, sleep=ft.sleep, out=lambda s: None)
    launcher.start()
    launcher.events.put(ChildEvent("robot r1", "exit", returncode=-9))
    launcher.events.put(ChildEvent("robot r1", "exit", returncode=-9))
    (death,) = launcher.poll()
    assert death.spec.role == "robot" and not death.spec.critical
    assert death.describe() == "robot r1 died (killed by SIGKILL)"
    assert launcher.poll() == [] and "robot r1" not in launcher.alive()
    assert ChildSpec("edge", "edge", ()).critical and ChildSpec("world", "world", ()).critical


def test_duplicate_children_are_refused():
    with pytest.raises(ValueError, match="duplicate child names"):
        Launcher([SPECS[0], SPECS[0]], FakeFactory(ALL))


def test_the_run_config_gives_every_child_the_shared_settings():
    cfg = UpConfig(scenario="s1", robots=2, seed=7, policy="none", sink=False)
    sc, path = resolve(cfg)
    roles = child_settings(cfg, sc, path, "runA", "tcp/127.0.0.1:1234")
    assert sorted(roles) == ["ap", "edge", "robot", "sink", "world"]
    for role, settings in roles.items():
        assert settings["run"] == "runA" and settings["robots"] == 2 and settings["scenario"] == path
        assert settings["connect"] == ["tcp/127.0.0.1:1234"] and "credentials" not in settings
        # S1 has one robot, so r1 is an extra robot, which robot_agent would place from --seed:
        # the robots get no seed, every other process but the sink (no randomness) gets it
        assert ("seed" in settings) == (role not in ("robot", "sink"))
        assert role == "robot" or role == "sink" or settings["seed"] == 7
    same_k = UpConfig(scenario="s1", robots=1, seed=7, sink=False)
    assert child_settings(same_k, sc, path, "runA", "tcp/x:1")["robot"]["seed"] == 7  # no extra robots
    assert roles["edge"]["policy"] == "none" and roles["edge"]["batch_inference"] is False
    cfg = UpConfig(
        scenario="s1", policy="some/ckpt.pt", record=Path("out/x.rrd"), rtf=1.0, edge_args=("--no-retrain",)
    )
    roles = child_settings(cfg, sc, path, "runA", "tcp/127.0.0.1:1234", credentials=Path("c.json"))
    assert roles["edge"]["policy"] == str(Path("some/ckpt.pt").resolve())  # children run in the repository
    assert roles["edge"]["no_retrain"] is True and roles["edge"]["batch_inference"] is True  # real time
    assert roles["sink"]["record"] == str(Path("out/x.rrd").resolve()) and roles["sink"]["headless"] is False
    assert all(r["credentials"] == str(Path("c.json").resolve()) for r in roles.values())
    with pytest.raises(ValueError, match="--edge-arg --bogus: unrecognized arguments: --bogus"):
        child_settings(UpConfig(scenario="s1", edge_args=("--bogus",)), sc, path, "runA", "tcp/x:1")


def test_build_specs_starts_each_child_with_the_run_config_and_its_identity(tmp_path):
    cfg = UpConfig(scenario="s1", robots=2, sink=False, run_config=tmp_path / "run.json")
    sc, _ = resolve(cfg)
    specs = build_specs(cfg, sc, "runA")
    assert [s.name for s in specs] == ["world", "ap ap1", "ap ap2", "robot r0", "robot r1", "edge"]
    for s in specs:
        assert s.argv[3:5] == ("--config", str(tmp_path / "run.json"))
    assert specs[3].argv[2] == "robot_agent" and specs[3].argv[5:] == ("--robot", "r0")
    assert specs[1].argv[2] == "ap_emulator" and specs[1].argv[5:] == ("--ap", "ap1")
    assert specs[-1].argv[2:] == ("edge", "--config", str(tmp_path / "run.json"))


def test_a_child_reads_its_section_and_its_own_flags_override_it(tmp_path):
    from robot_agent.__main__ import build_parser

    path = runtime.write_run_config(
        tmp_path / "run.json",
        "runA",
        {"robot": {"scenario": "s1", "run": "runA", "rtf": 2, "connect": ["tcp/a:1"]}},
    )
    assert not list(tmp_path.glob(".run.json.*"))  # written through a temporary file, then renamed
    args = runtime.parse_with_config(build_parser(), ["--config", str(path), "--robot", "r0"], "robot")
    assert (args.scenario, args.run, args.rtf, args.connect, args.robot) == (
        "s1",
        "runA",
        2.0,
        ["tcp/a:1"],
        "r0",
    )
    argv = ["--config", str(path), "--robot", "r0", "--rtf", "3", "--connect", "tcp/b:2"]
    args = runtime.parse_with_config(build_parser(), argv, "robot")
    assert args.rtf == 3.0 and args.connect == ["tcp/b:2"]  # replaced, not appended to
    # argparse's abbreviations name the same settings: the file's list is replaced here too
    argv = ["--config", str(path), "--robot", "r0", "--rt=4", "--conn", "tcp/c:3"]
    args = runtime.parse_with_config(build_parser(), argv, "robot")
    assert args.rtf == 4.0 and args.connect == ["tcp/c:3"]


def test_every_child_reads_the_section_darwin_up_writes_for_it(tmp_path):
    """Every key darwin up writes is a flag of that child, and each child parses its section to
    the values the flags would give (the file is what the children run with)."""
    from ap_emulator.__main__ import _parser as ap_parser
    from edge.__main__ import build_parser as edge_parser
    from robot_agent.__main__ import build_parser as robot_parser
    from scenarios.rerun.cli import build_parser as sink_parser
    from scenarios.world_keeper import build_parser as world_parser

    cfg = UpConfig(
        scenario="s1", robots=2, seed=3, policy="none", record=Path("x.rrd"), edge_args=("--no-retrain",)
    )
    sc, path = resolve(cfg)
    roles = child_settings(cfg, sc, path, "runA", "tcp/127.0.0.1:9", credentials=tmp_path / "c.json")
    file = runtime.write_run_config(tmp_path / "run.json", "runA", roles)
    parsers = {
        "world": world_parser,
        "ap": ap_parser,
        "robot": robot_parser,
        "edge": edge_parser,
        "sink": sink_parser,
    }
    ident = {"ap": ["--ap", "ap1"], "robot": ["--robot", "r1"]}
    for role, build in parsers.items():
        args = runtime.parse_with_config(build(), ["--config", str(file), *ident.get(role, [])], role)
        assert (args.scenario, args.run, args.connect) == (path, "runA", ["tcp/127.0.0.1:9"]), role
        assert args.credentials == (tmp_path / "c.json").resolve(), role  # a Path, as the flag gives
        assert args.robots == 2, role
    edge = runtime.parse_with_config(edge_parser(), ["--config", str(file)], "edge")
    assert edge.no_retrain and edge.policy == "none" and edge.seed == 3 and not edge.batch_inference
    robot = runtime.parse_with_config(robot_parser(), ["--config", str(file), "--robot", "r1"], "robot")
    assert robot.seed is None  # r1 is an extra robot: no seed for the robots (see above)
    sink = runtime.parse_with_config(sink_parser(), ["--config", str(file), "--viewer"], "sink")
    assert sink.viewer and not sink.headless and sink.record == Path("x.rrd").resolve()  # --viewer wins


@pytest.mark.parametrize(
    "text, needle",
    [
        (None, "cannot read the run config"),
        ("{not json", "not a JSON run config"),
        ('{"roles": {}}', "not a run config of version 1"),
        ('{"darwin_run_config": 1, "roles": {"edge": {}}}', "no settings for role 'robot' (it has ['edge'])"),
        ('{"darwin_run_config": 1, "roles": {"robot": {"rtff": 1}}}', "robot: unknown setting 'rtff'"),
        ('{"darwin_run_config": 1, "roles": {"robot": {"rtf": "fast"}}}', "robot.rtf: expected a number"),
        (
            '{"darwin_run_config": 1, "roles": {"robot": {"truth_relay": 1}}}',
            "truth_relay: expected true or false",
        ),
        ('{"darwin_run_config": 1, "roles": {"robot": {"connect": "tcp/a:1"}}}', "connect: expected a list"),
        ('{"darwin_run_config": 1, "roles": {"robot": {"log_level": "LOUD"}}}', "'LOUD' is not one of"),
    ],
)
def test_a_bad_run_config_is_one_line_naming_the_file_and_exit_2(tmp_path, capsys, text, needle):
    from robot_agent.__main__ import main

    path = tmp_path / "run.json"
    if text is not None:
        path.write_text(text)
    with pytest.raises(SystemExit) as exc:
        main(["--config", str(path), "--robot", "r0"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1 and str(path) in err and needle in err, err


def test_bad_arguments_fail_before_anything_starts():
    lines: list[str] = []
    result = run_up(UpConfig(scenario="nope"), out=lines.append, install_signals=False)
    assert result.exit_code == 2 and "no such scenario" in lines[0]


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"robots": 0}, "robots: --robots must be >= 1"),
        ({"run_id": "a/b"}, "run id"),
        ({"rtf": -2.0}, "rtf: --rtf"),
        ({"steps": 0}, "steps: --steps"),
        ({"ack_timeout_s": 0.0}, "ack_timeout_s must be > 0"),
        ({"ready_timeout_s": float("nan")}, "ready_timeout_s must be > 0"),
        ({"grace_s": -1.0}, "grace_s must be >= 0"),
        ({"remote_robots": ("r*",)}, "robot id"),
        ({"record": Path("out.txt")}, "record (--record) out.txt"),
    ],
)
def test_up_config_names_the_bad_field(kw, needle):
    with pytest.raises(ValueError) as err:
        UpConfig(scenario="s1", **kw)
    assert needle in str(err.value)


def test_darwin_up_prints_a_bad_value_in_one_line_and_exits_2(capsys):
    from scenarios.cmd_up import main

    assert main(["s1", "--robots", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--robots must be >= 1" in err


# --- the shell over a real router, with stand-in children ------------------------------------

STAND_IN = textwrap.dedent(
    """
    import argparse, os, sys, time
    from proto import keys, runtime
    from proto.codec import decode, encode
    from proto.messages import Ack, Clock, RobotTruth
    from proto.stamp import Stamper

    p = argparse.ArgumentParser()
    p.add_argument("--role"); p.add_argument("--ident"); p.add_argument("--run"); p.add_argument("--connect")
    p.add_argument("--die-at", type=int, default=-1); p.add_argument("--reach-at", type=int, default=10**9)
    p.add_argument("--garbage-at", type=int, default=-1); p.add_argument("--no-ack", action="store_true")
    a = p.parse_args()
    stop = runtime.stop_on_signals()
    st = Stamper(a.run, a.ident, boot=time.time_ns())
    with runtime.open_session(runtime.ZenohOptions(connect=(a.connect,))) as s:
        clock = runtime.fifo_subscriber(s, keys.clock(a.run))
        ack = runtime.reliable_publisher(s, keys.ack(a.run, a.role, a.ident))
        truth = runtime.reliable_publisher(s, keys.truth(a.run, a.ident)) if a.role == "robot" else None
        token = runtime.declare_alive(s, a.run, a.role, a.ident)
        print(f"{a.role} {a.ident} ready", flush=True)
        done = False
        while not stop.is_set() and not done:
            for sample in runtime.drain(clock):
                c = decode(Clock, sample.payload.to_bytes())
                if c.stop:
                    done = True
                    break
                t = c.h.tick
                if t == a.die_at:
                    print(f"dying at tick {t}", file=sys.stderr, flush=True)
                    os._exit(3)
                if truth is not None and t == a.garbage_at:
                    truth.put(b"\\x93not a darwin message")
                if truth is not None:
                    truth.put(encode(RobotTruth(h=st.header(t, "truth"), robot_id=a.ident, x_m=0.01 * t,
                        y_m=0.0, yaw_rad=0.0, lv_mps=0.1, av_radps=0.0, collided=False,
                        reached=t >= a.reach_at, ap_id="ap1" if t < 3 else "ap2")))
                if not a.no_ack:
                    ack.put(encode(Ack(h=st.header(t, "ack"), role=a.role, ident=a.ident)))
            time.sleep(0.0005)
        token.undeclare()
    """
)


@pytest.fixture
def stand_in(tmp_path):
    path = tmp_path / "stand_in.py"
    path.write_text(STAND_IN)
    return path


def _stand_in_specs(cfg: UpConfig, stand_in, endpoint: str, run_id: str, **extra: dict[str, list[str]]):
    sc, _ = resolve(cfg)
    real = build_specs(cfg, sc, run_id)
    specs = [real[0]]  # the real world keeper
    for s in real[1:]:
        argv = ["--role", s.role, "--ident", s.ident, "--run", run_id, "--connect", endpoint]
        argv += extra.get(s.ident, [])
        specs.append(ChildSpec(s.role, s.ident, (os.sys.executable, str(stand_in), *argv)))
    return specs


def _run(tmp_path, stand_in, steps: int, sink_dies_at: int | None = None, **extra):
    from tests.helpers import REPO, free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = f"lt{os.getpid()}"
    cfg = UpConfig(
        scenario="s1", robots=2, steps=steps, sink=False, listen=endpoint, run_id=run_id,
        summary=tmp_path / "summary.json", log_dir=tmp_path / "logs", run_config=tmp_path / "run.json", ack_timeout_s=1.0, grace_s=3.0,
    )  # fmt: skip
    lines: list[str] = []
    seen: list = []
    specs = _stand_in_specs(cfg, stand_in, endpoint, run_id, **extra)
    if sink_dies_at is not None:
        argv = ["--role", "sink", "--ident", "sink", "--run", run_id, "--connect", endpoint, "--no-ack"]
        specs.append(
            ChildSpec(
                "sink", "sink", (os.sys.executable, str(stand_in), *argv, "--die-at", str(sink_dies_at))
            )
        )
    result = run_up(
        cfg,
        factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO),
        specs=specs,
        hooks=Hooks(on_message=seen.append),
        out=lines.append,
        install_signals=False,
    )
    return result, lines, json.loads(cfg.summary.read_text()), seen


def test_up_runs_lockstep_and_a_dead_robot_is_lost_while_the_run_goes_on(tmp_path, stand_in):
    result, lines, summary, seen = _run(
        tmp_path, stand_in, steps=12, r1=["--die-at", "5"], r0=["--garbage-at", "2"]
    )
    assert result.exit_code == 0, lines
    assert summary["clock"]["ticks"] == 12 and summary["clock"]["stop_reason"] == "12 steps"
    assert any(
        "robot r1 died (exit code 3) at tick 5" in line and "dying at tick 5" in line for line in lines
    )
    r0, r1 = summary["robots"]["r0"], summary["robots"]["r1"]
    assert r1["lost"] and "exit code 3" in r1["lost_reason"] and not r0["lost"]
    assert r0["steps"] == 12 and r1["steps"] == 5  # r1 published truth for ticks 0..4 only
    assert r0["handovers"] == 1 and r0["share_per_ap"] == {"ap1": 0.25, "ap2": 0.75}
    assert summary["deaths"] == [{"role": "robot", "id": "r1", "exit_code": 3, "tick": 5}]
    # the death is seen within milliseconds, long before tick 5's 1 s ack timeout: nothing is lost
    assert summary["lost_ticks"] == {}
    assert summary["world_revisions"][0]["revision"] == 1
    assert summary["malformed_frames"] == {"truth": 1}  # counted and dropped; the run went on
    ticks = sorted({m.h.tick for m in seen if type(m).__name__ == "RobotTruth" and m.robot_id == "r0"})
    assert ticks == list(range(12))
    # every child was reaped: the stand-ins and the keeper left on Clock(stop)
    assert all(rc is not None for rc in result.returncodes.values())
    assert result.returncodes["robot r0"] == 0 and result.returncodes["world"] is not None


def test_up_stops_the_run_when_the_edge_dies(tmp_path, stand_in):
    result, lines, summary, _ = _run(tmp_path, stand_in, steps=200, edge=["--die-at", "4"])
    assert result.exit_code == 1 and result.error == "edge died (exit code 3)"
    assert summary["clock"]["stop_reason"].startswith("edge died (exit code 3): run stopped")
    assert summary["clock"]["ticks"] <= 6
    assert all(rc is not None for rc in result.returncodes.values())


def test_up_stops_when_every_robot_has_reached(tmp_path, stand_in):
    result, _, summary, _ = _run(
        tmp_path, stand_in, steps=500, r0=["--reach-at", "3"], r1=["--reach-at", "6"]
    )
    assert result.exit_code == 0
    assert summary["clock"]["stop_reason"].startswith("all robots reached") and summary["clock"]["ticks"] == 7
    assert summary["robots"]["r0"]["reached_tick"] == 3 and summary["robots"]["r0"]["steps"] == 4
    assert summary["robots"]["r1"]["steps"] == 7


def test_party_names_match_the_ack_roles():
    sc = load_scenario("s1")
    assert Party("robot", sc.robots[0].id) == Party("robot", "r0")
    assert python_argv("edge", "--x")[1:] == ("-m", "edge", "--x")


# --- the summary, fed with wire messages ------------------------------------------------------


def _hdr(tick: int, sender: str = "x"):
    from proto.messages import SCHEMA_VERSION, Header

    return Header(v=SCHEMA_VERSION, run="s", sender=sender, boot=1, tick=tick, seq=tick + 1)


def test_summary_outage_ratio_collisions_drops_and_time_to_adapt(tmp_path):
    from proto.messages import EdgeEvent, LinkBatch, LinkEntry, Obstacle, RobotTruth, WorldLayout
    from scenarios.summary import RunSummary

    def links(t: int, ap: str, rid: str, associated: bool, outage: bool) -> LinkBatch:
        entry = LinkEntry(robot_id=rid, snr_db=5.0, associated=associated, outage=outage, in_handover=False,
                          until_tick=t)  # fmt: skip
        return LinkBatch(h=_hdr(t, ap), ap_id=ap, links=[entry])

    s = RunSummary("s", "S1", ["r0"], dt_s=0.1)
    for t in range(10):
        for ap, assoc in (("ap1", True), ("ap2", False)):
            s.feed(links(t, ap, "r0", assoc, outage=assoc and t in (2, 3, 7)))
        collided = t in (4, 5, 8)
        s.feed(RobotTruth(h=_hdr(t, "r0"), robot_id="r0", x_m=0.0, y_m=0.0, yaw_rad=0.0, lv_mps=0.0,
                          av_radps=0.0, collided=collided, reached=t >= 9, ap_id="ap1"))  # fmt: skip
    s.feed(links(3, "ap1", "r0", True, outage=True))  # a duplicate tick counts once
    for text, n in (("outage", 2), ("stale_seq", 1), ("outage", 1)):
        s.feed(
            EdgeEvent(h=_hdr(1, "edge"), kind="frame_dropped", robot_id="r0", text=text, values={"count": n})
        )
    s.feed(EdgeEvent(h=_hdr(1, "edge"), kind="frame_delayed", robot_id="r0"))
    box = [Obstacle(id="D", cx_m=1.0, cy_m=0.0, w_m=0.5, h_m=0.5)]
    s.feed(WorldLayout(h=_hdr(0, "world"), revision=1, obstacles=box, cause="scenario"))
    s.feed(WorldLayout(h=_hdr(50, "world"), revision=2, obstacles=box, cause="move D"))
    for kind, tick in (("trigger", 40), ("trigger", 57), ("retrain_end", 75), ("swap", 30)):
        s.feed(EdgeEvent(h=_hdr(tick, "edge"), kind=kind))
    # the guard kept the serving weights at tick 80: still a swap event (a no-op), counted apart
    s.feed(EdgeEvent(h=_hdr(80, "edge"), kind="swap", values={"new_won": 0.0}))
    d = s.to_dict()
    r0 = d["robots"]["r0"]
    assert r0["outage_ratio"] == 0.3 and r0["outage_ticks"] == 3
    assert r0["collisions"] == 2 and r0["reached"] and r0["steps"] == 10
    assert r0["frames_dropped"] == 4 and r0["frames_dropped_by_reason"] == {"outage": 3, "stale_seq": 1}
    assert r0["frames_delayed"] == 1 and r0["share_per_ap"] == {"ap1": 1.0} and r0["handovers"] == 0
    e = d["edge"]
    assert (e["triggers"], e["retrains"], e["swaps"], e["swaps_kept_serving"]) == (2, 1, 2, 1)
    (adapt,) = e["time_to_adapt"]
    assert (adapt["change_tick"], adapt["detect_tick"], adapt["swap_tick"]) == (50, 57, 80)
    assert adapt["detect_after_s"] == pytest.approx(0.7) and adapt["swap_after_s"] == pytest.approx(3.0)
    path = s.write_json(tmp_path / "out" / "s.json")
    assert json.loads(path.read_text())["robots"]["r0"]["collisions"] == 2
    assert "outage on every tick" not in s.table()
    for t in range(10, 12):  # a second robot whose link was never usable is called out
        s.feed(links(t, "ap1", "r9", True, outage=True))
        s.feed(RobotTruth(h=_hdr(t, "r9"), robot_id="r9", x_m=0.0, y_m=0.0, yaw_rad=0.0, lv_mps=0.0,
                          av_radps=0.0, collided=False, reached=False, ap_id="ap1"))  # fmt: skip
    assert "note: r9 was in outage on every tick (on ap1)" in s.table()
    table = s.table()
    assert "r0" in table and "30.0%" in table and "detected tick 57, swapped tick 80" in table
    assert "2 swap(s) (1 new policy, 1 serving kept)" in table


def test_up_names_the_endpoint_it_cannot_use(tmp_path):
    import socket

    from tests.helpers import free_port

    lines: list[str] = []
    port = free_port()
    r = run_up(
        UpConfig(scenario="s1", connect=(f"tcp/127.0.0.1:{port}",)), out=lines.append, install_signals=False
    )
    assert r.exit_code == 2 and f"cannot join the router at tcp/127.0.0.1:{port}" in lines[-1]
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        lines.clear()
        r = run_up(
            UpConfig(scenario="s1", listen=f"tcp/127.0.0.1:{taken}"), out=lines.append, install_signals=False
        )
    assert r.exit_code == 2 and f"cannot open a router on tcp/127.0.0.1:{taken}" in lines[-1]


def test_up_joins_an_existing_router_and_waits_for_a_remote_robot(tmp_path, stand_in, children):
    """Multi-host shape: `darwin router` runs the router, r1 is started "elsewhere" (by hand), and
    `darwin up --connect ... --remote-robot r1` starts the rest and drives r1 in the lockstep."""
    from tests.helpers import REPO, free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = children.python("-m", "scenarios.cli", "router", "--listen", endpoint)
    children.wait_for_line(router, "router ready")
    run_id = f"rr{os.getpid()}"
    remote = children.python(
        str(stand_in), "--role", "robot", "--ident", "r1", "--run", run_id, "--connect", endpoint
    )
    children.wait_for_line(remote, "robot r1 ready")
    cfg = UpConfig(
        scenario="s1", robots=2, steps=8, sink=False, connect=(endpoint,), run_id=run_id,
        remote_robots=("r1",), summary=tmp_path / "s.json", log_dir=tmp_path / "logs", grace_s=3.0,
        run_config=tmp_path / "run.json",
    )  # fmt: skip
    sc, path = resolve(cfg)
    specs = [s for s in _stand_in_specs(cfg, stand_in, endpoint, run_id)]
    assert "robot r1" not in [s.name for s in build_specs(cfg, sc, run_id)]
    specs = [s for s in specs if s.name != "robot r1"]
    lines: list[str] = []
    result = run_up(
        cfg, factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO), specs=specs, out=lines.append,
        install_signals=False,
    )  # fmt: skip
    assert result.exit_code == 0, lines
    assert any("waiting for remote robot(s) r1" in line for line in lines)
    summary = json.loads(cfg.summary.read_text())
    assert summary["robots"]["r1"]["steps"] == 8 and summary["lost_ticks"] == {}
    assert remote.wait(timeout=10) == 0  # the remote robot left on Clock(stop) as well


def test_a_remote_robot_that_never_joins_is_named(tmp_path, stand_in):
    from tests.helpers import REPO, free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = f"rn{os.getpid()}"
    cfg = UpConfig(
        scenario="s1", robots=2, steps=8, sink=False, listen=endpoint, run_id=run_id, remote_robots=("r1",),
        log_dir=tmp_path / "logs", run_config=tmp_path / "run.json", ready_timeout_s=6.0, grace_s=3.0,
    )  # fmt: skip
    # 6 s, not 1.5: the local children must be ready within it too (on a loaded machine the world keeper
    # may take seconds)
    specs = [s for s in _stand_in_specs(cfg, stand_in, endpoint, run_id) if s.name != "robot r1"]
    lines: list[str] = []
    result = run_up(
        cfg, factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO), specs=specs, out=lines.append,
        install_signals=False,
    )  # fmt: skip
    assert result.exit_code == 1 and "remote robot(s) r1 did not join within 6 s" in result.error
    assert f"--run {run_id} --connect {endpoint}" in result.error
    assert all(rc is not None for rc in result.returncodes.values())


def test_the_clock_runs_alone_for_processes_started_by_hand(stand_in, children):
    """`python -m scenarios.clock` (docs/running.md, several hosts) drives parties it did not start."""
    from tests.helpers import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = children.python("-m", "scenarios.cli", "router", "--listen", endpoint)
    children.wait_for_line(router, "router ready")
    run_id = f"ck{os.getpid()}"
    parties = [("robot", "r0"), ("ap", "ap1"), ("ap", "ap2"), ("edge", "edge")]
    procs = []
    for role, ident in parties:
        p = children.python(
            str(stand_in), "--role", role, "--ident", ident, "--run", run_id, "--connect", endpoint
        )
        children.wait_for_line(p, f"{role} {ident} ready")
        procs.append(p)
    clock = children.python(
        "-m", "scenarios.clock", "--scenario", "s1", "--run", run_id, "--connect", endpoint, "--steps", "7"
    )
    out, err = clock.communicate(timeout=60)
    assert clock.returncode == 0, err
    assert out.startswith("clock: 7 ticks in ") and out.rstrip().endswith("7 steps") and "lost" not in out
    assert all(p.wait(timeout=10) == 0 for p in procs)  # every party left on Clock(stop)
    bad = children.python("-m", "scenarios.clock", "--scenario", "s1", "--run", "x", "--steps", "0")
    _, err = bad.communicate(timeout=30)
    assert bad.returncode == 2 and "--steps must be >= 1" in err


def test_a_dead_sink_loses_the_recording_not_the_run(tmp_path, stand_in):
    result, lines, summary, _ = _run(tmp_path, stand_in, steps=10, sink_dies_at=3)
    assert result.exit_code == 0, lines
    assert any("sink died (exit code 3)" in line for line in lines)
    assert any("sink is gone; the run goes on without it" in line for line in lines)
    assert summary["clock"]["ticks"] == 10 and summary["deaths"][0]["role"] == "sink"


# -- process priorities by role ------------------------------------------------------

PRINT_NICE = (
    "import os, time; time.sleep(0.2); "  # the launcher sets the priority right after Popen
    "print(f'nice {os.getpriority(os.PRIO_PROCESS, 0)} ready', flush=True); time.sleep(60)"
)


def _nice_of_children(tmp_path, factory: PopenFactory, roles: list[str]) -> dict[str, int]:
    specs = [ChildSpec(r, r, (os.sys.executable, "-c", PRINT_NICE)) for r in roles]
    launcher = Launcher(specs, factory, grace_s=2.0, out=lambda s: None)
    try:
        launcher.start(ready_timeout_s=30.0)
        launcher.poll()
        return {name: int(c.tail[-1].split()[1]) for name, c in launcher.children.items()}
    finally:
        launcher.stop_all()


def test_children_run_nicer_by_role_and_the_path_keeps_the_launchers_priority(tmp_path):
    base = os.getpriority(os.PRIO_PROCESS, 0)
    got = _nice_of_children(
        tmp_path,
        PopenFactory(env={**os.environ, "DARWIN_NICE": "robot=3,sink=7"}),
        ["edge", "ap", "robot", "sink"],
    )
    assert got == {"edge": base, "ap": base, "robot": min(19, base + 3), "sink": min(19, base + 7)}
    off = _nice_of_children(tmp_path, PopenFactory(nice={}), ["robot", "sink"])
    assert off == {"robot": base, "sink": base}
    assert PopenFactory(env={}).nice == launcher_mod.DEFAULT_NICE


def test_a_refused_priority_change_is_logged_and_the_child_runs(tmp_path, monkeypatch, caplog):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(launcher_mod.os, "setpriority", refuse)
    base = os.getpriority(os.PRIO_PROCESS, 0)
    assert _nice_of_children(tmp_path, PopenFactory(nice={"robot": 5}), ["robot"]) == {"robot": base}
    assert "could not lower the priority of robot" in caplog.text


@pytest.mark.parametrize("text", ["robot", "robot=-5", "robot=20", "robot=x", "=3", "robot=1,,sink=2"])
def test_bad_nice_settings_name_the_item(text):
    with pytest.raises(ValueError, match="DARWIN_NICE item"):
        launcher_mod.parse_nice(text)
    with pytest.raises(LaunchError, match="DARWIN_NICE item"):
        PopenFactory(env={"DARWIN_NICE": text})
    assert launcher_mod.parse_nice("off") == {} and launcher_mod.parse_nice(" robot=2, sink=9 ") == {
        "robot": 2,
        "sink": 9,
    }
