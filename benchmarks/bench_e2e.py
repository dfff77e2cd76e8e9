"""End-to-end throughput and latency of the live system. Prints, never asserts.

1. Lockstep ticks per second of `darwin up` (world keeper, APs, K robot processes, the edge; no
   Rerun sink) for K = 1, 4 and 16 robots (S2; K = 16 does not fit on S2's 5 m x 3 m floor and
   runs on the warehouse), and the ratio to the in-process run of the same
   scenario and K (`edge.env.DarwinParallelEnv`, the same twin code in one process), measured in
   the same run. Both drive the robots with the same small untrained actor (inference included).
   Target: K = 4 at >= 200 ticks/s.
2. Real time at 10 Hz (`--rtf 1`) with K = 16: uplink-to-command latency, from the arrival of a
   robot's `Uplink(tick=t)` to the arrival of the edge's `Command(for_tick=t+1)` for that robot,
   both seen by one extra client session on the launcher's router (callback subscribers that
   only stamp arrival times). p50 and p99. Floor: one Zenoh round trip between Python processes,
   about 0.2 ms p50 here (measured below on the same router). Target: p99 <= 10 ms.
3. Real-time capacity: the largest K that holds 10 Hz (`--rtf 1`) for 300 ticks with zero lost
   ticks (no Rerun sink), over K = 1, 2, 4, 8, 16 (S2 up to 8, the warehouse beyond). Lost
   ticks are counted per K over every party (robots, APs, edge), in all and after the first 5
   ticks (tick 0 pays every process's first-call costs), with the robots' share of them; a
   second capacity is printed on the ticks after those 5.

"launcher floor" is the same launcher, router, clock and number of processes, where every party
only acks (and robots send truth): the tick rate the launcher allows before any physics,
sensing, RF or policy work.

Ticks/s exclude process start-up (the clock's own wall time from tick 0 to the stop). The machine
is shared (the load average is printed), so compare the ratios, not the absolute figures, across
runs.

    .venv/bin/python benchmarks/bench_e2e.py [--steps 300] [--ks 1,4,16] [--rt-ticks 100]
        [--rt-variants now,plain,robots5,express,settle] [--rt-repeats N] [--no-rt-sink]
        [--capacity-ks 1,2,4,8,16] [--capacity-ticks 300]

`--rt-variants` compares run-time settings in one run, alternating: `now` is the
defaults (the world keeper's and the sink's priorities lowered), `plain` lowers none,
`robots5` lowers the robots too (nice 5), `express` adds express puts, `settle` starts the clock
2 s after every child is ready (and prints the CPU they spent meanwhile). See docs/running.md, "Process priorities".
The lockstep part runs every variant too (same rounds).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import msgpack
import numpy as np
from machine import print_machine

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from proto import keys, runtime  # noqa: E402
from scenarios.cmd_up import Hooks, UpConfig, run_up  # noqa: E402
from scenarios.launcher import PopenFactory  # noqa: E402

WARM_UP_TICKS = 5


def scenario_for(k: int) -> str:
    """S2 (the paper's floor, 5 m x 3 m) holds up to 8 robots; more go to the 50 m x 30 m warehouse."""
    return "s2" if k <= 8 else "warehouse"


def tiny_policy(scenario: str, tmp: Path) -> Path:
    from edge.env import DarwinEnv
    from edge.training import untrained_policy
    from twin.scenario import load_scenario

    path = tmp / f"tiny_{scenario}.pt"
    if not path.exists():
        env = DarwinEnv(load_scenario(scenario))
        untrained_policy(env, seed=0).save(path)
    return path


def in_process_ticks_per_s(scenario: str, k: int, steps: int, policy_path: Path) -> float:
    from edge.env import DarwinParallelEnv, EnvConfig
    from edge.policy import Policy
    from twin.scenario import load_scenario, with_robot_count

    sc = with_robot_count(load_scenario(scenario), k)
    policy = Policy.load(policy_path)
    env = DarwinParallelEnv(sc, config=EnvConfig(random_starts=False, random_targets=False, max_steps=10**6))
    obs, _ = env.reset(seed=sc.seed)
    step_s, n = 0.0, 0
    for _ in range(steps):
        if not env.agents:  # every robot arrived or collided: a new trial (reset time not counted)
            obs, _ = env.reset(seed=sc.seed)
        t0 = time.perf_counter()
        batch = np.stack([obs[r] for r in env.agents])
        actions = policy.raw(batch)  # one batched pass, as the edge does
        obs, *_ = env.step(dict(zip(env.agents, actions, strict=True)))
        step_s += time.perf_counter() - t0
        n += 1
    return n / step_s


class CpuSampler:
    """CPU seconds of every child, by role, read from /proc/<pid>/stat every 0.1 s while the run
    goes; `at(t)` is the last sample taken by monotonic time t (the clock's end: the children's
    start-up and shut-down are not counted). Linux only; elsewhere it reports nothing."""

    def __init__(self) -> None:
        self.cpu_s: dict[str, float] = {}
        self.history: list[tuple[float, dict[str, float]]] = []
        self.roles: dict[str, str] = {}
        self.nice: dict[str, int] = {}  # by role, as the children run
        self._pids: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tick_s = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01

    def attach(self, launcher) -> None:
        for name, child in launcher.children.items():
            self._pids[name] = child.handle.pid
            self.roles[name] = child.spec.role
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for name, pid in self._pids.items():
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            self.cpu_s[name] = (int(fields[11]) + int(fields[12])) * self._tick_s  # utime + stime
            self.nice[self.roles[name]] = int(fields[16])  # field 19 of stat, the main thread's nice
        self.history.append((time.monotonic(), dict(self.cpu_s)))

    def _loop(self) -> None:
        while not self._stop.wait(0.1):
            self._read()

    def mark(self) -> dict[str, float]:
        self._read()
        return dict(self.cpu_s)

    def at(self, t: float) -> dict[str, float]:
        before = [cpu for when, cpu in self.history if when <= t]
        return before[-1] if before else dict(self.cpu_s)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def by_role(self, start: dict[str, float], end: dict[str, float]) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, t in end.items():
            role = self.roles[name]
            out[role] = out.get(role, 0.0) + t - start.get(name, 0.0)
        return out


def live_run(
    scenario: str,
    k: int,
    steps: int,
    policy_path: Path,
    tmp: Path,
    rtf: float | None = None,
    on_ready=None,
    sink: bool = False,
    settle_s: float = 0.0,
    insecure: bool | None = None,
    edge_acks: bool | None = None,
    truth_relay: bool | None = None,
) -> dict:
    """`insecure`: darwin up's open mode (no Zenoh users or access control); the runs whose probes
    open their own sessions use it (the probes have no credentials). `edge_acks`, `truth_relay`:
    `UpConfig`'s protocol switches (None: as `darwin up` ships them)."""
    endpoint = f"tcp/127.0.0.1:{runtime.free_tcp_port()}"
    cfg = UpConfig(
        insecure=insecure,
        scenario=scenario,
        robots=k,
        steps=steps,
        rtf=rtf,
        policy=str(policy_path),
        sink=sink,
        # the sink writes a recording (no gRPC server: no port to collide with another run's)
        record=tmp / f"k{k}.rrd" if sink else None,
        listen=endpoint,
        run_id=f"bench{os.getpid()}k{k}{'rt' if rtf else ''}",
        log_dir=tmp / f"logs_k{k}",
        # not runs/<run-id>/: the benchmark leaves nothing in the checkout
        run_config=tmp / f"k{k}.run.json",
        credentials=tmp / f"k{k}.credentials.json",
        edge_args=("--no-retrain",),
        stop_when_done=False,
        grace_s=5.0,
        edge_acks=edge_acks,
        truth_relay=truth_relay,
    )
    cpu = CpuSampler()
    marks: dict[str, dict[str, float]] = {}

    def ready(launcher, endpoint: str, run_id: str) -> None:
        if on_ready is not None:
            on_ready(launcher, endpoint, run_id)
        cpu.attach(launcher)
        if settle_s > 0:  # the clock starts when this hook returns
            before = cpu.mark()
            time.sleep(settle_s)
            marks["settle"] = cpu.by_role(before, cpu.mark())
        marks["start"] = cpu.mark()
        marks["t0"] = {"s": time.monotonic()}

    try:
        result = run_up(
            cfg,
            factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO),
            hooks=Hooks(on_ready=ready),
            out=lambda s: None,
            install_signals=False,
        )
    finally:
        cpu.close()
    if result.exit_code != 0 or result.clock is None:
        raise RuntimeError(f"K={k}: darwin up failed: {result.error} (logs in {cfg.log_dir})")
    lost = sum(len(t) for t in result.clock.lost.values())
    lost_warm = sum(1 for t in result.clock.lost.values() for tick in t if tick >= WARM_UP_TICKS)
    lost_robot = sum(len(t) for party, t in result.clock.lost.items() if party.startswith("robot"))
    # CPU per tick by role while the clock ran (the clock starts right after on_ready)
    end = cpu.at(marks["t0"]["s"] + result.clock.wall_s) if "t0" in marks else cpu.cpu_s
    by_role = cpu.by_role(marks.get("start", {}), end)
    by_role["launcher"] = float(result.summary.clock.get("launcher_cpu_s", 0.0)) if result.summary else 0.0
    ticks = max(result.clock.ticks, 1)
    cpu_ms = {role: 1e3 * t / ticks for role, t in sorted(by_role.items())}
    return {
        "ticks_per_s": result.clock.ticks_per_s,
        "ticks": result.clock.ticks,
        "lost": lost,
        "lost_after_warm_up": lost_warm,
        "lost_robot_ticks": lost_robot,
        "cpu_ms_per_tick": cpu_ms,
        "nice": dict(sorted(cpu.nice.items())),
        "settle_cpu_ms": {role: 1e3 * t for role, t in sorted(marks.get("settle", {}).items())},
    }


def cpu_line(cpu_ms: dict[str, float]) -> str:
    total = sum(cpu_ms.values())
    parts = ", ".join(f"{role} {ms:.2f}" for role, ms in cpu_ms.items())
    return f"CPU ms per tick (all processes of a role): {parts}; total {total:.2f}"


NULL_PARTY = """
import sys, time
from proto import keys, runtime
from proto.codec import decode, encode
from proto.messages import Ack, Clock, RobotTruth
from proto.stamp import Stamper
role, ident, run, ep = sys.argv[1:5]
stop = runtime.stop_on_signals()
st = Stamper(run, ident, boot=time.time_ns())
with runtime.open_session(runtime.ZenohOptions(connect=(ep,))) as s:
    inbox = runtime.Inbox()  # event-driven, as the real parties are
    clock = inbox.subscribe(s, keys.clock(run))
    ack = runtime.reliable_publisher(s, keys.ack(run, role, ident))
    truth = runtime.reliable_publisher(s, keys.truth(run, ident)) if role == "robot" else None
    token = runtime.declare_alive(s, run, role, ident)
    print(f"{role} {ident} ready", flush=True)
    done = False
    while not stop.is_set() and not done:
        for sample in runtime.drain(clock):
            c = decode(Clock, sample.payload.to_bytes())
            if c.stop:
                done = True
                break
            if truth is not None:
                truth.put(encode(RobotTruth(h=st.header(c.h.tick, "t"), robot_id=ident, x_m=0.0, y_m=0.0,
                    yaw_rad=0.0, lv_mps=0.0, av_radps=0.0, collided=False, reached=False)))
            ack.put(encode(Ack(h=st.header(c.h.tick, "a"), role=role, ident=ident)))
        inbox.wait(0.1)
    token.undeclare()
    inbox.close()
"""


def null_party_ticks_per_s(scenario: str, k: int, steps: int, tmp: Path) -> float:
    """The launcher's own floor: the same parties, but each only acks (and robots send truth)."""
    from scenarios.cmd_up import build_specs, resolve
    from scenarios.launcher import ChildSpec

    script = tmp / "null_party.py"
    script.write_text(NULL_PARTY)
    endpoint = f"tcp/127.0.0.1:{runtime.free_tcp_port()}"
    run_id = f"null{os.getpid()}k{k}"
    cfg = UpConfig(scenario=scenario, robots=k, steps=steps, sink=False, listen=endpoint, run_id=run_id,
                   log_dir=tmp / f"null_logs_k{k}", run_config=tmp / f"null_k{k}.run.json",
                   credentials=tmp / f"null_k{k}.credentials.json",
                   stop_when_done=False)  # fmt: skip
    sc, path = resolve(cfg)
    specs = [s if s.role == "world" else ChildSpec(s.role, s.ident, (sys.executable, str(script), s.role, s.ident,
             run_id, endpoint)) for s in build_specs(cfg, sc, run_id)]  # fmt: skip
    result = run_up(cfg, factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO), specs=specs, out=lambda s: None,
                    install_signals=False)  # fmt: skip
    if result.clock is None:
        raise RuntimeError(f"null-party run failed: {result.error}")
    return result.clock.ticks_per_s


COUNT_TICKS = 100  # the separate lockstep run in which every put is counted


class PutCounter:
    """Every put of a run, seen once by one wildcard subscriber on the launcher's router, by key
    kind (clock, truth, truths, uplink, cmd, links, ack, event, ...). Liveliness tokens are not
    puts. It adds one delivery per put, so it runs apart from the timed runs."""

    def __init__(self) -> None:
        self.session = None
        self.counts: dict[str, int] = {}
        self.lock = threading.Lock()

    def attach(self, launcher, endpoint: str, run_id: str) -> None:
        import zenoh

        self.session = zenoh.open(runtime.zenoh_config(runtime.ZenohOptions(connect=(endpoint,))))

        def on_put(sample) -> None:
            try:
                kind = keys.parse(str(sample.key_expr)).kind
            except keys.KeyExprError:
                kind = "other"
            with self.lock:
                self.counts[kind] = self.counts.get(kind, 0) + 1

        self.session.declare_subscriber(f"{keys.run_prefix(run_id)}/**", on_put)
        time.sleep(0.2)  # the subscription reaches the router before tick 0

    def close(self) -> None:
        if self.session is not None:
            self.session.close()

    def line(self, ticks: int) -> str:
        per_tick = {kind: n / max(ticks, 1) for kind, n in sorted(self.counts.items())}
        parts = ", ".join(f"{kind} {n:.1f}" for kind, n in per_tick.items())
        return f"puts per tick ({COUNT_TICKS}-tick run, counted apart): {parts}; total {sum(per_tick.values()):.1f}"


class LatencyProbe:
    """Arrival times of uplinks and commands at one client session (callbacks only stamp)."""

    def __init__(self) -> None:
        self.session = None
        self.subs: list = []
        self.uplink: dict[tuple[str, int], int] = {}
        self.cmd: dict[tuple[str, int], int] = {}
        self.lock = threading.Lock()
        self.rtt_ms: list[float] = []
        # stage -> tick -> arrival times (ns) of every sample of that stage for that tick
        self.stages: dict[str, dict[int, list[int]]] = {}

    def attach(self, launcher, endpoint: str, run_id: str) -> None:
        import zenoh

        from proto.codec import decode
        from proto.messages import Command, Uplink

        self.session = zenoh.open(runtime.zenoh_config(runtime.ZenohOptions(connect=(endpoint,))))
        self._ping(endpoint)

        def stamp(stage: str, tick: int, now: int) -> None:
            self.stages.setdefault(stage, {}).setdefault(tick, []).append(now)

        def on_uplink(sample) -> None:
            now = time.perf_counter_ns()
            up = decode(Uplink, sample.payload.to_bytes())
            with self.lock:
                self.uplink.setdefault((up.robot_id, up.h.tick), now)
                stamp("uplink", up.h.tick, now)

        def on_cmd(sample) -> None:
            now = time.perf_counter_ns()
            c = decode(Command, sample.payload.to_bytes())
            with self.lock:
                self.cmd.setdefault((c.robot_id, c.for_tick), now)
                stamp("cmd", c.for_tick - 1, now)

        def on_stage(stage: str):
            def cb(sample) -> None:
                now = time.perf_counter_ns()
                try:
                    tick = int(msgpack.unpackb(sample.payload.to_bytes())["h"]["tick"])
                except Exception:  # noqa: BLE001 - a diagnostic: skip what it cannot read
                    return
                with self.lock:
                    stamp(stage, tick, now)

            return cb

        prefix = keys.run_prefix(run_id)
        self.subs = [
            self.session.declare_subscriber(keys.all_uplink(run_id), on_uplink),
            self.session.declare_subscriber(f"{prefix}/robot/*/cmd", on_cmd),
            # where a tick's time goes (clock -> truths -> link states -> uplinks -> commands)
            self.session.declare_subscriber(keys.clock(run_id), on_stage("clock")),
            self.session.declare_subscriber(keys.all_truth(run_id), on_stage("truth")),
            self.session.declare_subscriber(f"{prefix}/ap/**", on_stage("links")),
        ]
        time.sleep(0.2)  # let the subscriptions reach the router before tick 0

    def _ping(self, endpoint: str) -> None:
        """The floor: put/echo round trips between this session and a second Python process."""
        import subprocess

        run = f"ping{os.getpid()}"
        echo = subprocess.Popen(
            [sys.executable, "-m", "scenarios.exchange", "echo", "--run", run, "--connect", endpoint],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
        )
        try:
            echo.stdout.readline()
            from scenarios.exchange import ping

            for _ in range(30):
                # one message a round trip: a burst of every type would queue the Ack behind the rest
                self.rtt_ms += [r.rtt_ms for r in ping(self.session, run, kinds=("Ack",)) if r.ok]
        finally:
            echo.terminate()
            echo.wait(timeout=10)
            echo.stdout.close()

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        if self.session is not None:
            self.session.close()

    def stage_lines(self, warm_up_ticks: int) -> list[str]:
        """For tick 0 and the median later tick: when the last sample of each stage arrived, in ms
        after the clock's tick (first arrival of each stage in brackets)."""
        with self.lock:
            clock = {t: min(v) for t, v in self.stages.get("clock", {}).items()}
            order = [s for s in ("truth", "links", "uplink", "cmd") if s in self.stages]
            rows: dict[str, list[tuple[float, float]]] = {s: [] for s in order}
            first: dict[str, tuple[float, float]] = {}
            for stage in order:
                for t, v in self.stages[stage].items():
                    if t not in clock:
                        continue
                    span = ((min(v) - clock[t]) / 1e6, (max(v) - clock[t]) / 1e6)
                    if t == 0:
                        first[stage] = span
                    elif t >= warm_up_ticks:
                        rows[stage].append(span)
        if not order:
            return []
        out = [
            "  where a tick's time goes, ms after the clock's tick reached the probe: last (first) arrival"
        ]
        out.append(
            "    tick 0: "
            + ", ".join(f"{s} {first[s][1]:.1f} ({first[s][0]:.1f})" for s in order if s in first)
        )
        med = {s: tuple(np.median(np.array(r), axis=0)) for s, r in rows.items() if r}
        out.append(
            f"    median tick >= {warm_up_ticks}: "
            + ", ".join(f"{s} {med[s][1]:.1f} ({med[s][0]:.1f})" for s in med)
        )
        return out

    def latencies_ms(self) -> tuple[np.ndarray, np.ndarray]:
        """(ticks, latency ms) of every uplink whose command arrived."""
        with self.lock:
            pairs = [
                (t, (self.cmd[(r, t + 1)] - t0) / 1e6)
                for (r, t), t0 in self.uplink.items()
                if (r, t + 1) in self.cmd
            ]
        arr = np.array(pairs, dtype=np.float64).reshape(-1, 2)
        return arr[:, 0], arr[:, 1]


# Variants of the run-time settings, as environment variables every process reads:
# the children's priorities by role (scenarios.launcher, DARWIN_NICE) and express puts
# (proto.runtime, DARWIN_ZENOH_EXPRESS). "now" is the defaults as shipped (world keeper and sink
# lowered, no express puts).
VARIANTS = {
    "now": {},
    "plain": {"DARWIN_NICE": "off"},  # every child at the launcher's priority
    "robots5": {"DARWIN_NICE": "robot=5,world=10,sink=10"},  # the robots lowered as well
    # the latency path first: robots well below the APs, the edge and the router
    "robots10": {"DARWIN_NICE": "robot=10,ap=3,world=15,sink=15"},
    "express": {"DARWIN_ZENOH_EXPRESS": "1"},  # as shipped, plus express puts
    "settle": {},  # as shipped, and the clock starts 2 s after every child is ready
    "insecure": {},  # as shipped but `--insecure`: no Zenoh users, no access control (its cost)
}
SETTLE_S = {"settle": 2.0}  # does tick 0 pay for start-up work still running after "ready"?


@contextmanager
def variant_env(name: str):
    """Set the variant's variables in this process (the router, clock and probe live here) and so
    in every child the launcher starts; restore them after."""
    if name not in VARIANTS:
        raise SystemExit(f"unknown variant {name!r}: allowed {', '.join(VARIANTS)}")
    saved = {k: os.environ.get(k) for k in VARIANTS[name]}
    os.environ.update(VARIANTS[name])
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def real_time_latency(args: argparse.Namespace, tmp: Path, sink: bool, variant: str = "now") -> dict | None:
    """Part 2: K robots at 10 Hz; a user's run has the Rerun sink, so both are measured."""
    sc = scenario_for(args.rt_k)
    print(
        f"\n== real time 10 Hz (--rtf 1), K = {args.rt_k} ({sc}), {args.rt_ticks} ticks, "
        f"{'with the Rerun sink (--record)' if sink else 'no Rerun sink'}, variant {variant}; "
        f"load {os.getloadavg()[0]:.2f}"
    )
    load = os.getloadavg()[0]
    probe = LatencyProbe()
    try:
        with variant_env(variant):
            live = live_run(
                sc,
                args.rt_k,
                args.rt_ticks,
                tiny_policy(sc, tmp),
                tmp,
                rtf=1.0,
                on_ready=probe.attach,
                sink=sink,
                settle_s=SETTLE_S.get(variant, 0.0),
                insecure=True,  # the probe's own sessions have no credentials
            )
        ticks, lat = probe.latencies_ms()
    finally:
        probe.close()
    rtt_p50 = float(np.percentile(probe.rtt_ms, 50)) if len(probe.rtt_ms) else float("nan")
    print(f"  floor: zenoh round trip to another Python process p50 {rtt_p50:.2f} ms")
    if len(lat) == 0:
        print("  no uplink/command pairs observed")
        return None
    p50, p99 = np.percentile(lat, 50), np.percentile(lat, 99)
    print(
        f"  uplink -> command latency over {len(lat)} pairs: p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {lat.max():.2f} ms"
    )
    # the first ticks pay each process's first-call costs (torch, numpy, pymunk): shown apart
    warm = lat[ticks >= WARM_UP_TICKS]
    first = lat[ticks == 0]
    if len(first):
        print(
            f"  tick 0 alone ({len(first)} pairs): p50 {np.percentile(first, 50):.2f} ms, max {first.max():.2f} ms"
        )
    for line in probe.stage_lines(WARM_UP_TICKS):
        print(line)
    if len(warm):
        print(
            f"  after the first {WARM_UP_TICKS} ticks ({len(warm)} pairs): p50 {np.percentile(warm, 50):.2f} ms, "
            f"p99 {np.percentile(warm, 99):.2f} ms; ticks with the 5 worst: "
            f"{sorted({int(t) for t in ticks[np.argsort(lat)[-5:]]})}"
        )
    print(
        f"  target p99 <= 10 ms: {'meets' if p99 <= 10 else 'misses'}; missed deadlines (lost ticks): {live['lost']}"
    )
    print(f"  {cpu_line(live['cpu_ms_per_tick'])}; nice by role {live['nice']}")
    if live["settle_cpu_ms"]:
        spent = ", ".join(f"{role} {ms:.0f}" for role, ms in live["settle_cpu_ms"].items())
        print(
            f"  CPU ms the children spent in the {SETTLE_S[variant]:g} s after 'ready', before tick 0: {spent}"
        )
    return {
        "variant": variant,
        "sink": sink,
        "load": load,
        "pairs": len(lat),
        "p50": float(p50),
        "p99": float(p99),
        "warm_p50": float(np.percentile(warm, 50)) if len(warm) else float("nan"),
        "warm_p99": float(np.percentile(warm, 99)) if len(warm) else float("nan"),
        "tick0_max": float(first.max()) if len(first) else float("nan"),
        "rtt_p50": rtt_p50,
        "lost": live["lost"],
        "cpu": live["cpu_ms_per_tick"],
    }


def real_time_capacity(ks: list[int], ticks: int, tmp: Path) -> int:
    """Part 3: the largest K of `ks` that runs `ticks` ticks at 10 Hz with zero lost ticks (0 if
    none does). Every K runs (each costs its ticks / 10 s of wall time): on a shared machine a
    small K can lose a tick to a neighbour's burst while a larger one does not."""
    print(f"\n== real-time capacity: 10 Hz (--rtf 1), {ticks} ticks per K, no Rerun sink, zero lost ticks")
    print(
        f"  {'K':>3} {'scenario':>10} {'lost':>5} {'lost after 5':>12} {'robot-ticks lost':>16}"
        f" {'edge CPU ms/tick':>17} {'all CPU ms/tick':>16} {'load':>5}"
    )
    best = best_warm = 0
    for k in sorted(ks):
        sc = scenario_for(k)
        live = live_run(sc, k, ticks, tiny_policy(sc, tmp), tmp, rtf=1.0)
        cpu = live["cpu_ms_per_tick"]
        print(
            f"  {k:>3} {sc:>10} {live['lost']:>5} {live['lost_after_warm_up']:>12}"
            f" {live['lost_robot_ticks']:>7} of {k * live['ticks']:<6}"
            f" {cpu.get('edge', 0.0):>17.1f} {sum(cpu.values()):>16.1f} {os.getloadavg()[0]:>5.2f}"
        )
        whole = live["ticks"] >= ticks
        if whole and live["lost"] == 0:
            best = max(best, k)
        if whole and live["lost_after_warm_up"] == 0:
            best_warm = max(best_warm, k)
    print(f"  real-time capacity: K = {best} holds 10 Hz for {ticks} ticks with zero lost ticks")
    print(f"  (K = {best_warm} with zero lost ticks after the first {WARM_UP_TICKS})")
    return best


def print_variant_table(rows: list[dict]) -> None:
    """The real-time runs side by side, in the order they ran (variants alternate)."""
    print("\n== real-time variants, in run order (p50/p99 ms; 'warm' = after the first 5 ticks)")
    roles = sorted({r for row in rows for r in row["cpu"]})
    head = f"  {'variant':>8} {'sink':>4} {'load':>5} {'pairs':>5} {'p50':>7} {'p99':>7} {'warm p50':>8} {'warm p99':>8} {'tick0 max':>9} {'rtt':>5} {'lost':>5}"
    print(head + "".join(f" {r:>6}" for r in roles) + "  (CPU ms/tick by role)")
    for r in rows:
        print(
            f"  {r['variant']:>8} {'on' if r['sink'] else 'off':>4} {r['load']:5.1f} {r['pairs']:5d} {r['p50']:7.2f} "
            f"{r['p99']:7.2f} {r['warm_p50']:8.2f} {r['warm_p99']:8.2f} {r['tick0_max']:9.2f} {r['rtt_p50']:5.2f} {r['lost']:5d}"
            + "".join(f" {r['cpu'].get(role, 0.0):6.1f}" for role in roles)
        )
    for sink in sorted({r["sink"] for r in rows}):
        by = {}
        for r in rows:
            if r["sink"] == sink:
                by.setdefault(r["variant"], []).append(r)
        print(f"  medians over repeats, sink {'on' if sink else 'off'}:")
        for v, rs in by.items():
            keys_ = ("p50", "p99", "warm_p50", "warm_p99", "tick0_max", "load")
            med = {k: float(np.median([x[k] for x in rs])) for k in keys_}
            cpu = {role: float(np.median([x["cpu"].get(role, 0.0) for x in rs])) for role in roles}
            print(
                f"    {v:>8}: p50 {med['p50']:.2f}, p99 {med['p99']:.2f}, warm p50 {med['warm_p50']:.2f}, "
                f"warm p99 {med['warm_p99']:.2f}, tick 0 max {med['tick0_max']:.2f} ms ({len(rs)} runs, load "
                f"{med['load']:.1f}); CPU ms/tick " + ", ".join(f"{r} {c:.1f}" for r, c in cpu.items() if c)
            )


def main(argv: list[str] | None = None) -> int:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=300, help="lockstep ticks per K")
    p.add_argument("--ks", default="1,4,16", help="robot counts for the lockstep figures")
    p.add_argument("--rt-k", type=int, default=16, help="robot count for the real-time latency run")
    p.add_argument("--rt-ticks", type=int, default=100, help="real-time ticks (10 Hz)")
    p.add_argument(
        "--rt-sink", action=argparse.BooleanOptionalAction, default=True,
        help="also measure the real-time run with the Rerun sink (default on)",
    )  # fmt: skip
    p.add_argument(
        "--rt-variants", default="now",
        help=f"comma-separated run-time settings to compare, alternating ({', '.join(VARIANTS)}; now = as shipped)",
    )  # fmt: skip
    p.add_argument("--rt-repeats", type=int, default=1, help="rounds over the variants (real time)")
    p.add_argument(
        "--capacity-ks", default="1,2,4,8,16",
        help="robot counts searched for the real-time capacity, ascending ('' skips it)",
    )  # fmt: skip
    p.add_argument("--capacity-ticks", type=int, default=300, help="ticks at 10 Hz per capacity run")
    args = p.parse_args(argv)
    os.environ.setdefault("CI", "true")
    # lost ticks are counted in the table; the clock's per-tick warnings would bury it
    logging.getLogger("darwin.clock").setLevel(logging.ERROR)
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPU(s)")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        variants = [v.strip() for v in args.rt_variants.split(",") if v.strip()]
        unknown = [v for v in variants if v not in VARIANTS]
        if unknown:
            print(f"unknown variant(s) {unknown}: allowed {', '.join(VARIANTS)}")
            return 2
        print("\n== lockstep, untrained actor, no retraining, no Rerun sink")
        print(
            f"  {'K':>3} {'scenario':>10} {'variant':>8} {'live ticks/s':>13} {'in-process':>11} {'live/in-process':>16}"
            f" {'lost':>5} {'launcher floor':>15}"
        )
        for k in [int(x) for x in args.ks.split(",") if x.strip()]:
            sc = scenario_for(k)
            policy = tiny_policy(sc, tmp)
            env = in_process_ticks_per_s(sc, k, args.steps, policy)
            floor = null_party_ticks_per_s(sc, k, args.steps, tmp)
            for _ in range(max(1, args.rt_repeats)):
                for variant in variants:
                    with variant_env(variant):
                        live = live_run(
                            sc, k, args.steps, policy, tmp, insecure=variant == "insecure" or None
                        )
                    print(
                        f"  {k:>3} {sc:>10} {variant:>8} {live['ticks_per_s']:>13.1f} {env:>11.1f}"
                        f" {live['ticks_per_s'] / env:>15.2f}x {live['lost']:>5} {floor:>15.1f}"
                    )
                    print(f"      {cpu_line(live['cpu_ms_per_tick'])}; load {os.getloadavg()[0]:.1f}")
                    if k == 4:
                        verdict = "meets" if live["ticks_per_s"] >= 200 else "misses"
                        print(f"      K = 4 target >= 200 ticks/s: {verdict} ({live['ticks_per_s']:.0f})")
            counter = PutCounter()
            try:
                counted = live_run(sc, k, COUNT_TICKS, policy, tmp, on_ready=counter.attach, insecure=True)
            finally:
                counter.close()
            print(f"      {counter.line(counted['ticks'])}")
        rows = []
        for _ in range(max(0, args.rt_repeats) if args.rt_k > 0 else 0):
            for sink in [False, True] if args.rt_sink else [False]:
                for variant in variants:
                    row = real_time_latency(args, tmp, sink, variant)
                    if row is None:
                        return 1
                    rows.append(row)
        if len(rows) > 1:
            print_variant_table(rows)
        capacity_ks = [int(x) for x in args.capacity_ks.split(",") if x.strip()]
        if capacity_ks:
            real_time_capacity(capacity_ks, args.capacity_ticks, tmp)
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
