"""`darwin up [SCENARIO] ...`: launch a whole run and drive its clock.

With no arguments it runs the paper's S2 with the shipped policy (the edge picks its default
checkpoint), in lockstep, headless, until every robot has reached its target or collided (at most
the scenario's `max_steps`, 2,000 in Sec. 5.2).

What it does, in order:
1. opens the router session itself on `--listen` (default tcp/127.0.0.1:7447, or a free port if
   that one is taken), or joins an existing router with `--connect` (multi-host: docs/running.md);
2. subscribes to truth, link states, edge events, the world layout and acks, before any child
   starts, so that the summary misses nothing;
3. writes every child's settings into one run config file, runs/<run-id>/run.json (atomically;
   one section per role: `child_settings`), then starts, as subprocesses in their own process
   groups, each with `--config FILE` and its identity only: the world keeper, one `ap_emulator`
   per AP (`--ap`), one `robot_agent` per robot (`--robot`), the edge and the Rerun sink (if
   `scenarios/rerun_sink.py` exists), and waits for each one's "ready" line;
4. runs the clock (scenarios/clock.py) in lockstep or at `--rtf X`, then publishes Clock(stop);
5. stops every child (they exit on Clock(stop); TERM, grace, KILL, reap), writes the summary JSON
   (`--summary`) and prints the summary table.

A child that dies is reported with its role and exit code. A dead robot is marked lost in the
summary and the run goes on; a dead world keeper, AP or edge stops the run (exit code 1).
Ctrl-C or SIGTERM stops the run cleanly.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from proto import acl, keys, runtime
from proto.codec import ProtoError, decode
from proto.messages import Message, WorldLayout
from proto.stamp import LayoutRevisions
from scenarios.clock import (
    DEFAULT_ACK_TIMEOUT_S,
    ClockConfig,
    ClockResult,
    ClockRunner,
    Party,
    ZenohClockTransport,
    parties_for,
)
from scenarios.launcher import ChildSpec, Launcher, LaunchError, PopenFactory, ProcessFactory, python_argv
from scenarios.summary import RunSummary
from twin.scenario import Scenario, ScenarioError, load_scenario, resolve_scenario_path, with_robot_count

DEFAULT_PORT = 7447
# The truth relay saves K x (K + M) - (2K + M) deliveries a tick but adds a hop through the
# launcher to every robot's peer wait: it breaks even at 2 robots, saves from 4 on, and with one
# robot, which has no peers, it only costs (benchmarks/bench_protocol.py).
RELAY_MIN_ROBOTS = 2
REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class UpConfig:
    scenario: str = "s2"
    robots: int | None = None
    seed: int | None = None
    rtf: float | None = None  # None: lockstep
    steps: int | None = None  # None: until all robots are done, at most scenario.max_steps
    policy: str | None = None  # None: the edge's default (the shipped policy)
    viewer: bool = False
    record: Path | None = None
    summary: Path | None = None
    run_id: str | None = None
    connect: tuple[str, ...] = ()  # join this router instead of opening one
    listen: str | None = None  # the router's endpoint (default tcp/127.0.0.1:7447)
    ack_timeout_s: float = DEFAULT_ACK_TIMEOUT_S
    ready_timeout_s: float = 90.0
    grace_s: float = 5.0
    log_dir: Path | None = None  # default runs/<run-id>/logs
    sink: bool = True  # start the Rerun sink when it exists
    echo_children: bool = False
    edge_args: tuple[str, ...] = ()  # passed through to the edge, e.g. ("--no-retrain",)
    remote_robots: tuple[str, ...] = ()  # robots started elsewhere (other hosts): awaited, not started
    stop_when_done: bool = True  # end the run once every robot reached or collided (benchmarks: False)
    # Lockstep: close each tick on the edge's ack alone (Clock(acks="edge"), scenarios/clock.py).
    # None: on when the launcher starts the children itself (it knows they speak this protocol),
    # off with injected stand-ins (`specs` or `parties` given to run_up).
    edge_acks: bool | None = None
    # Lockstep: the clock relays each tick's truths in one TruthBatch and the world keeper, APs and
    # robots it starts read that (`--truth-relay`) instead of every robot's own (fewer deliveries).
    # None: from RELAY_MIN_ROBOTS robots on (`relays_truth`)
    truth_relay: bool | None = None
    # Roles on the wire (proto.acl, docs/architecture.md "Roles on the wire"): the router admits
    # only the run's users and enforces who may publish what. None: on when the launcher starts
    # the children itself, off with injected stand-ins (`specs` given to run_up), which speak
    # Zenoh without credentials. True: today's open mode, said so in the log.
    insecure: bool | None = None
    # The run's credentials file. None: runs/<run-id>/credentials.json, generated for this run
    # and removed at its end. A path: used if it exists (several hosts share one), else generated
    # there and kept.
    credentials: Path | None = None
    zenoh_config: Path | None = None  # JSON5 config for the launcher's own session (flags override it)
    run_config: Path | None = None  # the children's settings file; None: runs/<run-id>/run.json

    def __post_init__(self) -> None:
        """Every field in its range, else ValueError naming the field (and its flag); the scenario
        file itself is read by `resolve`."""
        if self.robots is not None and self.robots < 1:
            raise ValueError(f"robots: --robots must be >= 1, got {self.robots}")
        if self.rtf is not None and not (math.isfinite(self.rtf) and 0 < self.rtf <= 1e4):
            raise ValueError(f"rtf: --rtf must be in (0, 1e4], got {self.rtf!r}")
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"steps: --steps must be >= 1, got {self.steps}")
        for name, flag in (("ack_timeout_s", "--ack-timeout"), ("ready_timeout_s", "--ready-timeout")):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0 s ({flag}), got {value!r}")
        if not (math.isfinite(self.grace_s) and self.grace_s >= 0):
            raise ValueError(f"grace_s must be >= 0 s, got {self.grace_s!r}")
        if self.run_id is not None:
            keys.check_id("run id (--run-id)", self.run_id)
        for rid in self.remote_robots:
            keys.check_id("robot id (--remote-robot)", rid)
        if self.record is not None and Path(self.record).suffix != ".rrd":
            raise ValueError(f"record (--record) {self.record}: the file name must end in .rrd")
        for endpoint in (*self.connect, *([self.listen] if self.listen else [])):
            runtime.check_endpoint(endpoint)  # --connect, --listen


@dataclass
class UpResult:
    exit_code: int
    run_id: str
    endpoint: str
    summary: RunSummary | None = None
    clock: ClockResult | None = None
    error: str = ""
    returncodes: dict[str, int | None] = field(default_factory=dict)


@dataclass
class Hooks:
    """Test and tool hooks: every message the launcher polls, and the launcher once all are ready."""

    on_message: Callable[[Message], None] | None = None
    on_ready: Callable[[Launcher, str, str], None] | None = None  # (launcher, endpoint, run id)
    extra_keys: tuple[str, ...] = ()  # further key expressions to poll (e.g. uplinks, commands)
    stop_when: Callable[[], str | None] | None = None  # a reason to end the run now, or None


def sink_available() -> bool:
    return importlib.util.find_spec("scenarios.rerun_sink") is not None


def resolve(cfg: UpConfig) -> tuple[Scenario, str]:
    """The scenario as every child will load it (same file, same K), and its path for the children."""
    path = str(resolve_scenario_path(cfg.scenario).resolve())
    sc = load_scenario(path)
    if cfg.robots is not None:
        sc = with_robot_count(sc, cfg.robots)
    return sc, path


def seed_moves_robots(cfg: UpConfig, scenario_path: str) -> bool:
    """True when --seed together with --robots K would place extra robots (beyond the file's)."""
    return cfg.robots is not None and cfg.robots > len(load_scenario(scenario_path).robots)


def relays_truth(cfg: UpConfig, sc: Scenario) -> bool:
    """Whether the clock relays truth and the children read the relay (lockstep only)."""
    if cfg.rtf is not None:
        return False
    return cfg.truth_relay if cfg.truth_relay is not None else len(sc.robots) >= RELAY_MIN_ROBOTS


def edge_flags(edge_args: tuple[str, ...]) -> dict[str, object]:
    """`--edge-arg`s as edge settings (the flags' argparse names), parsed by the edge's own parser
    so that a bad one is refused before anything starts (ValueError naming it)."""
    from edge.__main__ import build_parser

    parser = build_parser()

    def refuse(message: str):
        raise ValueError(f"--edge-arg {' '.join(edge_args)}: {message}")

    parser.error = refuse  # argparse would print the edge's usage and exit
    values = vars(parser.parse_args(list(edge_args)))
    return {
        k: str(v) if isinstance(v, Path) else v
        for k, v in values.items()
        if v != parser.get_default(k) and k != "config"
    }


def child_settings(
    cfg: UpConfig,
    sc: Scenario,
    scenario_path: str,
    run_id: str,
    endpoint: str,
    credentials: Path | None = None,
) -> dict[str, dict[str, object]]:
    """Every child's settings by role, as the run config file holds them (`--config`): keys are
    the children's flags' argparse names. `credentials`: each child authenticates as its role
    with it. ValueError if an `--edge-arg` is not an edge flag."""
    common: dict[str, object] = {"scenario": scenario_path, "run": run_id, "connect": [endpoint]}
    if credentials is not None:
        common["credentials"] = str(Path(credentials).resolve())
    if cfg.robots is not None:
        common["robots"] = cfg.robots
    sink = dict(common)  # the sink has no randomness, so no seed
    if cfg.seed is not None:
        common["seed"] = cfg.seed
    # the edge never reads truth; the sink records every robot's own
    relay = {"truth_relay": relays_truth(cfg, sc)}
    robot = {**common, **relay}
    if cfg.seed is not None and seed_moves_robots(cfg, scenario_path):
        # robot_agent applies --seed before --robots (extra robots placed from N), every other
        # process places them from the file's seed: without --seed the robots agree with the rest
        # on where every robot starts and where it goes (their sensor noise then uses the file's seed)
        del robot["seed"]
    # Children run in the repository (cwd=REPO), so file arguments are made absolute here: a
    # relative --policy or --record means relative to where `darwin up` was typed.
    edge = dict(common)
    if cfg.policy:
        edge["policy"] = cfg.policy if cfg.policy.lower() == "none" else str(Path(cfg.policy).resolve())
    edge.update(edge_flags(cfg.edge_args))
    # real time: the robots' frames come in a burst; one batched actor pass serves the robots that
    # are ready together (~10x cheaper for 16 robots). Lockstep keeps the per-robot passes that
    # reproduce the in-process env bit for bit (edge.records.EdgeSettings.batch_inference).
    edge["batch_inference"] = bool(edge.get("batch_inference")) or cfg.rtf is not None
    # With a recording and no viewer the sink only writes the file; with neither it hosts its
    # gRPC server so that a viewer can connect later.
    if cfg.record is not None:
        sink["record"] = str(Path(cfg.record).resolve())
    sink["viewer"] = cfg.viewer
    sink["headless"] = not cfg.viewer and cfg.record is None
    return {
        "world": {**common, **relay},
        "ap": {**common, **relay},
        "robot": robot,
        "edge": edge,
        "sink": sink,
    }


def run_config_path(cfg: UpConfig, run_id: str) -> Path:
    """Where the run config goes: `cfg.run_config`, else runs/<run-id>/run.json (absolute, so the
    children, which run in the repository, read the file `darwin up` wrote)."""
    return Path(cfg.run_config or Path("runs") / run_id / "run.json").resolve()


def build_specs(cfg: UpConfig, sc: Scenario, run_id: str) -> list[ChildSpec]:
    """The children `darwin up` starts: each reads its settings from the run config file, and
    takes only its identity from the command line."""
    config = ("--config", str(run_config_path(cfg, run_id)))
    specs = [ChildSpec("world", "world", python_argv("scenarios.world_keeper", *config))]
    specs += [ChildSpec("ap", a.id, python_argv("ap_emulator", *config, "--ap", a.id)) for a in sc.aps]
    specs += [
        ChildSpec("robot", r.id, python_argv("robot_agent", *config, "--robot", r.id))
        for r in sc.robots
        if r.id not in cfg.remote_robots  # started on another host: awaited at the router instead
    ]
    specs.append(ChildSpec("edge", "edge", python_argv("edge", *config)))
    if cfg.sink and sink_available():
        specs.append(ChildSpec("sink", "sink", python_argv("scenarios.rerun_sink", *config)))
    return specs


def credentials_path(cfg: UpConfig, run_id: str) -> Path:
    """Where the run's credentials live: `--credentials`, else the run's folder runs/<run-id>/
    (absolute, so children started in the repository and `darwin obstacle --run` typed in the
    same directory find the same file)."""
    return (
        Path(cfg.credentials)
        if cfg.credentials is not None
        else Path.cwd() / "runs" / run_id / "credentials.json"
    )


def run_credentials(
    cfg: UpConfig, run_id: str, robot_ids: list[str], ap_ids: list[str]
) -> tuple[runtime.Credentials, Path, bool]:
    """(credentials, file, generated here). An existing `--credentials` file is used as it is
    (several hosts share it) and must be for this run and hold every role; otherwise fresh
    passwords are written (mode 0600) for every role of the run. CredentialsError on a bad file."""
    path = credentials_path(cfg, run_id)
    needed = acl.users_for(robot_ids, ap_ids)
    if cfg.credentials is not None and path.exists():
        creds = runtime.load_credentials(path)
        if creds.run != run_id:
            raise runtime.CredentialsError(
                f"{path}: credentials of run {creds.run!r}, not {run_id!r} (--run-id)"
            )
        missing = [u for u in needed if u not in creds.users]
        if missing:
            raise runtime.CredentialsError(f"{path}: no credentials for {', '.join(missing)}")
        return creds, path, False
    creds = runtime.generate_credentials(run_id, needed)
    return creds, runtime.write_credentials(path, creds), True


def _router_endpoint(cfg: UpConfig, out: Callable[[str], None]) -> str:
    if cfg.listen:
        return cfg.listen
    if _port_free(DEFAULT_PORT):
        return f"tcp/127.0.0.1:{DEFAULT_PORT}"
    port = runtime.free_tcp_port()
    out(f"darwin up: port {DEFAULT_PORT} is taken; the router listens on 127.0.0.1:{port}")
    return f"tcp/127.0.0.1:{port}"


def _port_free(port: int) -> bool:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def _wait_alive(session, run_id: str, parties: list[Party], timeout_s: float) -> list[Party]:
    """Wait until every party's liveliness token reached the router (so its subscriptions did too,
    they are declared first on the same link). Returns the parties still missing at the timeout."""
    deadline = time.monotonic() + timeout_s
    missing = list(parties)
    while missing and time.monotonic() < deadline:
        seen: set[tuple[str, str]] = set()
        for reply in session.liveliness().get(keys.all_alive(run_id), timeout=0.5):
            if reply.ok is None:
                continue
            try:
                k = keys.parse(str(reply.ok.key_expr))
            except keys.KeyExprError:
                continue
            seen.add((k.role or "", k.ident or ""))
        roles_seen = {r for r, _ in seen}
        # The edge may name its token as it likes; any edge token counts.
        missing = [
            p
            for p in parties
            if (p.role, p.ident) not in seen and not (p.role == "edge" and "edge" in roles_seen)
        ]
        if missing:
            time.sleep(0.05)
    return missing


def run_up(
    cfg: UpConfig,
    *,
    factory: ProcessFactory | None = None,
    specs: list[ChildSpec] | None = None,
    parties: list[Party] | None = None,
    hooks: Hooks | None = None,
    out: Callable[[str], None] = print,
    install_signals: bool = True,
) -> UpResult:
    """The launcher's whole job (what `darwin up` runs). `factory`, `specs` and `parties` are
    injectable so that the shell can be tested with stand-in children."""
    hooks = hooks or Hooks()
    run_id = cfg.run_id or _run_of(cfg) or f"up{os.getpid()}"
    try:
        keys.check_id("run id", run_id)
        sc, scenario_path = resolve(cfg)
        if cfg.seed is not None and seed_moves_robots(cfg, scenario_path):
            out(
                f"darwin up: note: robots get no --seed {cfg.seed}: robot_agent would place the extra "
                "robots from it while the edge, APs and world keeper place them from the file's seed"
            )
        unknown = sorted(set(cfg.remote_robots) - {r.id for r in sc.robots})
        if unknown:
            raise ValueError(
                f"--remote-robot {', '.join(unknown)}: not a robot of {sc.name} ({[r.id for r in sc.robots]})"
            )
        edge_flags(cfg.edge_args)  # a bad --edge-arg is refused before anything starts
        steps = cfg.steps if cfg.steps is not None else sc.max_steps
        edge_acks = cfg.edge_acks if cfg.edge_acks is not None else (specs is None and parties is None)
        clock_cfg = ClockConfig(
            dt_s=sc.dt_s,
            steps=steps,
            rtf=cfg.rtf,
            ack_timeout_s=cfg.ack_timeout_s,
            stop_when_done=cfg.stop_when_done,
            edge_acks=edge_acks,
            truth_relay=relays_truth(cfg, sc),
        )
    except (ScenarioError, ValueError, keys.KeyExprError) as exc:
        out(f"darwin up: {exc}")
        return UpResult(2, run_id, "", error=str(exc))
    robot_ids = [r.id for r in sc.robots]
    ap_ids = [a.id for a in sc.aps]
    insecure = cfg.insecure if cfg.insecure is not None else specs is not None
    creds: runtime.Credentials | None = None
    creds_file: Path | None = None
    generated = False
    if not insecure:
        try:
            creds, creds_file, generated = run_credentials(cfg, run_id, robot_ids, ap_ids)
        except (runtime.CredentialsError, OSError) as exc:
            out(f"darwin up: {exc}")
            return UpResult(2, run_id, "", error=str(exc))
    if cfg.connect:
        endpoint = cfg.connect[0]
        # someone else's router: the launcher runs the clock, so it authenticates as the clock
        login = {"user": "clock", "password": creds.password("clock")} if creds is not None else {}
        opts = runtime.ZenohOptions(
            mode="client", connect=tuple(cfg.connect), config_file=cfg.zenoh_config, **login
        )
    else:
        endpoint = _router_endpoint(cfg, out)
        opts = runtime.ZenohOptions(
            mode="router", connect=(), listen=(endpoint,), config_file=cfg.zenoh_config, acl=creds
        )
    if insecure:
        out(
            "darwin up: --insecure: no authentication and no access control; any client that "
            f"reaches {endpoint} can drive the robots, stop the clock and edit the layout"
        )
    else:
        out(f"darwin up: roles enforced by the router; credentials (mode 0600) in {creds_file}")
    stop = runtime.stop_on_signals() if install_signals else None
    summary = RunSummary(run_id, sc.name, robot_ids, sc.dt_s)
    log_dir = cfg.log_dir or Path("runs") / run_id / "logs"
    try:
        session_cm = runtime.open_session(opts)
        session = session_cm.__enter__()
    except Exception as exc:  # noqa: BLE001 - zenoh's own error type: port taken, router unreachable
        where = f"join the router at {endpoint}" if cfg.connect else f"open a router on {endpoint}"
        if cfg.connect and creds is not None:
            where += " as user 'clock' (is it a router for this run's credentials?)"
        out(f"darwin up: cannot {where}: {exc}")
        _forget_credentials(creds_file, generated)
        return UpResult(2, run_id, endpoint, error=str(exc))
    launcher: Launcher | None = None
    transport: ZenohClockTransport | None = None
    result = UpResult(0, run_id, endpoint, summary=summary)
    try:
        extra = [keys.all_links(run_id), keys.edge_event(run_id), keys.world(run_id), *hooks.extra_keys]
        transport = ZenohClockTransport(session, run_id, extra, wake_on_acks=cfg.rtf is None)
        roles = child_settings(cfg, sc, scenario_path, run_id, endpoint, credentials=creds_file)
        try:
            config_file = runtime.write_run_config(run_config_path(cfg, run_id), run_id, roles)
        except OSError as exc:
            raise LaunchError(f"cannot write the run config {run_config_path(cfg, run_id)}: {exc}") from None
        child_specs = specs if specs is not None else build_specs(cfg, sc, run_id)
        if cfg.record is not None and not any(s.role == "sink" for s in child_specs):
            out("darwin up: no Rerun sink (scenarios/rerun_sink.py is missing): nothing is recorded")
        if creds is not None:
            for rid in cfg.remote_robots:  # only its own entry goes to the robot's host
                user = acl.user_for("robot", rid)
                one = runtime.write_credentials(
                    creds_file.with_name(f"credentials-{user}.json"), creds, [user]
                )
                out(f"darwin up: credentials for remote robot {rid} (copy to its host, --credentials): {one}")
        expected = parties if parties is not None else parties_for(robot_ids, ap_ids)
        launcher = Launcher(
            child_specs,
            factory or PopenFactory(log_dir=log_dir, cwd=REPO),
            grace_s=cfg.grace_s,
            out=out,
            echo_lines=cfg.echo_children,
        )
        mode = f"real time x{cfg.rtf:g}" if cfg.rtf else "lockstep"
        out(
            f"darwin up: run {run_id} ({sc.name}, {len(robot_ids)} robot(s), {mode}) on {endpoint}; logs in {log_dir}"
        )
        out(f"darwin up: the children's settings are in {config_file}")
        launcher.start(cfg.ready_timeout_s, should_abort=lambda: stop is not None and stop.is_set())
        if cfg.remote_robots:
            remote = [Party("robot", r) for r in cfg.remote_robots]
            out(f"darwin up: waiting for remote robot(s) {', '.join(cfg.remote_robots)} to join {endpoint}")
            missing = _wait_alive(session, run_id, remote, timeout_s=cfg.ready_timeout_s)
            if missing:
                raise LaunchError(
                    f"remote robot(s) {', '.join(p.ident for p in missing)} did not join within "
                    f"{cfg.ready_timeout_s:g} s (start them with --run {run_id} --connect {endpoint}"
                    + (" --credentials FILE" if creds is not None else "")
                    + ")"
                )
        missing = _wait_alive(session, run_id, expected, timeout_s=5.0)
        if missing:
            out(f"darwin up: no liveliness token yet from {', '.join(map(str, missing))}; starting anyway")
        _seed_layout(session, run_id, summary, transport.layouts)
        out(
            f"darwin up: all {len(child_specs)} children ready; `darwin obstacle list --run {run_id} --connect {endpoint}"
            + (f" --credentials {creds_file}" if creds is not None and cfg.credentials is not None else "")
            + "`"
        )
        if hooks.on_ready is not None:
            hooks.on_ready(launcher, endpoint, run_id)

        def on_message(msg: Message) -> None:
            summary.feed(msg)
            if hooks.on_message is not None:
                hooks.on_message(msg)

        runner: ClockRunner

        def hook() -> None:
            for death in launcher.poll():
                tick = runner.lockstep.tick
                summary.record_death(death.spec.role, death.spec.ident, death.returncode, tick)
                last = "; ".join(line for line in death.tail[-3:] if line)
                out(f"darwin up: {death.describe()} at tick {tick}" + (f": {last}" if last else ""))
                if death.spec.role == "robot":
                    runner.drop(Party("robot", death.spec.ident))
                    summary.mark_lost(death.spec.ident, death.describe())
                    out(f"darwin up: robot {death.spec.ident} marked lost; the run goes on")
                elif death.spec.critical:
                    result.exit_code = 1
                    result.error = death.describe()
                    runner.request_stop(f"{death.describe()}: run stopped")
                else:
                    out(f"darwin up: {death.spec.name} is gone; the run goes on without it")
            if stop is not None and stop.is_set():
                runner.request_stop("interrupted (SIGINT/SIGTERM)")
            if hooks.stop_when is not None and (why := hooks.stop_when()):
                runner.request_stop(why)

        runner = ClockRunner(clock_cfg, expected, robot_ids, transport, on_message=on_message, hook=hook)
        cpu0 = time.process_time()
        result.clock = runner.run()
        summary.record_clock(result.clock.ticks, result.clock.reason, result.clock.wall_s, result.clock.lost)
        summary.clock["launcher_cpu_s"] = round(time.process_time() - cpu0, 3)  # router + clock + summary
        if runner.relay is not None:  # ticks relayed without a robot (its timeout), truths relayed late
            relay = runner.relay
            summary.clock["truth_relay"] = {
                "partial": relay.partial,
                "late": relay.late,
                "duplicates": relay.duplicates,
            }
        out(f"darwin up: stopped after {result.clock.ticks} ticks: {result.clock.reason}")
    except LaunchError as exc:
        out(f"darwin up: {exc}")
        result.exit_code, result.error = 1, str(exc)
    finally:
        if launcher is not None:
            # Children leave on Clock(stop); give them the grace period before TERM and KILL.
            result.returncodes = launcher.stop_all(natural_exit_s=cfg.grace_s)
            for death in launcher.poll():
                out(f"darwin up: {death.describe()} while stopping")
        if transport is not None:
            for msg in transport.poll():  # the last truths and events still in flight
                summary.feed(msg)
            summary.malformed = dict(transport.malformed.counts)
            summary.record_rejects("launcher", transport.rejects.as_dict())
            transport.close()
        if launcher is not None:
            for name, counts in launcher.rejects.items():
                summary.record_rejects(name, counts)
        session_cm.__exit__(None, None, None)
        _forget_credentials(creds_file, generated and cfg.credentials is None)
    if cfg.summary is not None:
        out(f"darwin up: summary written to {summary.write_json(cfg.summary)}")
    out(summary.table())
    return result


def _run_of(cfg: UpConfig) -> str | None:
    """The run id an existing `--credentials` file is for (several hosts: the file names the run)."""
    if cfg.insecure or cfg.credentials is None or not Path(cfg.credentials).is_file():
        return None
    try:
        return runtime.load_credentials(Path(cfg.credentials)).run
    except runtime.CredentialsError:
        return None  # reported with its cause by run_credentials


def _forget_credentials(path: Path | None, remove: bool) -> None:
    """Per-run credentials die with the run: remove the generated file (and its folder if empty)."""
    if path is None or not remove:
        return
    for p in [path, *path.parent.glob("credentials-*.json")]:
        p.unlink(missing_ok=True)
    try:
        path.parent.rmdir()
    except OSError:
        pass  # logs or a summary live there too


def _seed_layout(session, run_id: str, summary: RunSummary, revisions: LayoutRevisions) -> None:
    """Ask the keeper for the current layout (late join): the first revision of the history."""
    try:
        for reply in session.get(keys.world(run_id), timeout=2.0):
            if reply.ok is not None:
                layout = decode(WorldLayout, reply.ok.payload.to_bytes())
                if revisions.accept(layout, answered=True) is None:
                    summary.on_layout(layout)
    except ProtoError:
        pass


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="darwin up", description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", nargs="?", default="s2", help="scenario file or shipped name (default s2)")
    p.add_argument("--robots", type=int, metavar="K", help="robot count (extra robots on free floor)")
    p.add_argument("--seed", type=int, help="seed of the random streams, passed to every process")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="wait for every ack each tick (default)")
    mode.add_argument("--rtf", type=float, metavar="X", help="real time at X times wall speed; no waiting")
    p.add_argument("--steps", type=int, metavar="N", help="ticks to run (default: until all robots are done)")
    p.add_argument("--policy", metavar="CKPT", help="policy checkpoint, or `none` (default: the shipped one)")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--viewer", action="store_true", help="open the Rerun viewer")
    view.add_argument("--headless", action="store_true", help="no viewer (default)")
    p.add_argument("--record", type=Path, metavar="OUT.rrd", help="save the Rerun recording")
    p.add_argument("--summary", type=Path, metavar="OUT.json", help="write the run summary JSON")
    p.add_argument("--run-id", metavar="ID", help="run id, the key namespace (default up<pid>)")
    p.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="join this router instead of opening one"
    )
    p.add_argument("--listen", metavar="ENDPOINT", help="the router's endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument(
        "--insecure",
        action="store_true",
        help="no authentication or access control: any client on the network can drive the run",
    )
    p.add_argument(
        "--credentials",
        type=Path,
        metavar="FILE",
        help="the run's credentials: used if it exists (several hosts), else written there (mode 0600); "
        "default runs/<run-id>/credentials.json, removed when the run ends",
    )
    p.add_argument(
        "--zenoh-config", type=Path, metavar="FILE", help="JSON5 config of the launcher's own session"
    )
    p.add_argument(
        "--ack-timeout", type=float, default=DEFAULT_ACK_TIMEOUT_S, help="lockstep ack timeout (s)"
    )
    p.add_argument("--ready-timeout", type=float, default=90.0, help="seconds to wait for the children")
    p.add_argument("--log-dir", type=Path, help="child logs (default runs/<run-id>/logs)")
    p.add_argument(
        "--run-config",
        type=Path,
        metavar="FILE",
        help="where to write the children's settings (default runs/<run-id>/run.json)",
    )
    p.add_argument("--no-sink", action="store_true", help="do not start the Rerun sink")
    p.add_argument(
        "--keep-going", action="store_true", help="keep ticking after every robot is done (until --steps)"
    )
    p.add_argument("--verbose", action="store_true", help="echo every child's output")
    p.add_argument(
        "--remote-robot",
        action="append",
        default=[],
        metavar="RID",
        help="a robot started on another host: awaited at the router, not started (repeatable)",
    )
    p.add_argument(
        "--edge-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="extra argument for the edge, repeatable (e.g. --edge-arg=--no-retrain)",
    )
    return p


def config_from_argv(argv: list[str]) -> UpConfig:
    """`darwin up` flags -> UpConfig (argparse exits 2 with a usage message on bad flags; UpConfig
    raises ValueError naming a bad value)."""
    args = build_parser().parse_args(argv)
    runtime.setup_logging("WARNING" if not args.verbose else "INFO", "up")
    return UpConfig(
        scenario=args.scenario,
        robots=args.robots,
        seed=args.seed,
        rtf=args.rtf,
        steps=args.steps,
        policy=args.policy,
        viewer=args.viewer,
        record=args.record,
        summary=args.summary,
        run_id=args.run_id,
        connect=tuple(args.connect or ()),
        listen=args.listen,
        insecure=True if args.insecure else None,
        credentials=args.credentials,
        zenoh_config=args.zenoh_config,
        ack_timeout_s=args.ack_timeout,
        ready_timeout_s=args.ready_timeout,
        log_dir=args.log_dir,
        run_config=args.run_config,
        sink=not args.no_sink,
        echo_children=args.verbose,
        edge_args=tuple(args.edge_arg),
        remote_robots=tuple(args.remote_robot),
        stop_when_done=not args.keep_going,
    )


def main(argv: list[str]) -> int:
    try:
        cfg = config_from_argv(argv)
    except ValueError as exc:
        print(f"darwin up: {exc}", file=sys.stderr)
        return 2
    return run_up(cfg, out=lambda s: print(s, flush=True)).exit_code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
