"""Soak: a real-time `darwin up` for N minutes, with and without a fuzzing client, in one session.

    python benchmarks/bench_soak.py [--minutes 30] [--robots 4] [--scenario s2] [--fuzz-rate 100]

Each half runs `darwin up SCENARIO --robots K --rtf 1 --keep-going` in its default mode (roles
enforced by the router) for `--minutes`, with an obstacle edit every 30 s (`darwin obstacle move`
through the CLI's user, alternating between two places). The second half adds a fuzz client: a
separate process that sends `--fuzz-rate` malformed frames a second on every key of the run, each
with the credentials of that key's owner (so the frames pass the router's roles and reach every
decoder and header rule), plus one 10 MB frame every 10 s (Zenoh's size bound drops it) and a few
puts with a role that may not publish there (the router drops them). Frames: random bytes, empty,
msgpack of the wrong shape, schema versions 1, 99 and 2^64 - 1, NaN and inf, wrong types, lying
lengths, deep nesting, and well-formed headers with boot 2^63 - 1, tick 2^62, seq 2^63 - 1 or
layout revision 2^63 - 1.

Prints, per half: deaths, lost ticks (the clock's, per party), every process's rejects by kind and
reason, obstacle edits applied / refused, and every child's RSS (MB) every minute with its change
after the first minute (goal: within +-10 %); then the lost ticks with fuzz against without.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import msgspec  # noqa: E402

from proto import keys, runtime  # noqa: E402
from proto.codec import encode  # noqa: E402
from proto.messages import (  # noqa: E402
    SCHEMA_VERSION,
    Clock,
    Command,
    Header,
    Obstacle,
    RobotTruth,
    WorldLayout,
    WorldOp,
)

EDIT_EVERY_S = 30.0
BIG = 2**63 - 1


# -- the fuzz client (a separate process: `bench_soak.py --fuzz-client ...`) ---------------------


def _hdr(run: str, sender: str, tick: int = 1, boot: int = 1, seq: int = 1, v: int = SCHEMA_VERSION) -> dict:
    return {"v": v, "run": run, "sender": sender, "boot": boot, "tick": tick, "seq": seq}


def malformed_frames(run: str, rng: random.Random) -> list[bytes]:
    """One of each kind of bad frame (the msgpack is built by hand: the codec would refuse it)."""
    enc = msgspec.msgpack.encode
    h = _hdr(run, "fuzz")
    return [
        bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))),
        b"",
        enc([1, 2, 3]),
        enc({"msg": "cmd", "h": _hdr(run, "edge", v=1)}),
        enc({"msg": "clock", "h": _hdr(run, "clock", v=99), "dt_s": 0.1}),
        b"\x82\xa3msg\xa5clock\xa1h\x86\xa1v\xcf" + b"\xff" * 8,  # v = 2^64 - 1, then cut off
        enc({"msg": "clock", "h": h, "dt_s": float("nan")}),
        enc({"msg": "truth", "h": h, "robot_id": "r0", "x_m": float("inf")}),
        enc({"msg": "cmd", "h": h, "robot_id": 7, "lv_mps": "fast"}),
        b"\xdd\xff\xff\xff\xf0",  # an array claiming 4 billion items
        b"\xc6\x7f\xff\xff\xff\x00",  # a bin claiming 2 GB
        b"\x91" * 200_000 + b"\xc0",  # 200k-deep nesting: [[[...[nil]...]]]
        enc({"msg": "links", "h": h, "ap_id": "ap1", "links": list(range(5000))}),
    ]


def forged_frames(run: str, robots: list[str]) -> list[tuple[str, str, bytes]]:
    """(user, key, frame): well-formed frames whose header would lock a receiver out if trusted."""
    r0 = robots[0]
    now = time.time_ns()
    cmd = Command(h=Header(**_hdr(run, "edge", boot=BIG)), robot_id=r0, lv_mps=0.2, av_radps=2.8,
                  ap_id="ap1", for_tick=1)  # fmt: skip
    cmd_seq = Command(h=Header(**_hdr(run, "edge", boot=1, seq=BIG)), robot_id=r0, lv_mps=0.2,
                      av_radps=2.8, ap_id="ap1", for_tick=1)  # fmt: skip
    clock = Clock(h=Header(**_hdr(run, "clock", tick=2**62, boot=now)), dt_s=0.1)
    truth = RobotTruth(h=Header(**_hdr(run, r0, tick=2**62, boot=now)), robot_id=r0, x_m=0.0, y_m=0.0,
                       yaw_rad=0.0, lv_mps=0.0, av_radps=0.0, collided=False, reached=False)  # fmt: skip
    wall = Obstacle(id="phantom", cx_m=1.0, cy_m=0.0, w_m=0.5, h_m=0.5)
    layout = WorldLayout(h=Header(**_hdr(run, "world", boot=now)), revision=BIG, obstacles=[wall])
    return [
        ("edge", keys.cmd(run, r0), encode(cmd)),
        ("edge", keys.cmd(run, r0), encode(cmd_seq)),
        ("clock", keys.clock(run), encode(clock)),
        (f"robot.{r0}", keys.truth(run, r0), encode(truth)),
        ("world", keys.world(run), encode(layout)),
    ]


def fuzz_client(
    endpoint: str, run: str, creds_path: str, rate: float, robots: list[str], aps: list[str]
) -> int:
    """Send `rate` bad frames a second until SIGTERM; print what was sent on exit."""
    import zenoh

    creds = runtime.load_credentials(Path(creds_path))
    owners = {
        keys.clock(run): "clock",
        keys.truths(run): "clock",
        keys.world(run): "world",
        keys.edge_event(run): "edge",
        **{keys.cmd(run, r): "edge" for r in robots},
        **{keys.truth(run, r): f"robot.{r}" for r in robots},
        **{keys.uplink(run, r): f"robot.{r}" for r in robots},
        **{keys.ack(run, "robot", r): f"robot.{r}" for r in robots},
        **{keys.links(run, a): f"ap.{a}" for a in aps},
        **{keys.ack(run, "ap", a): f"ap.{a}" for a in aps},
        keys.ack(run, "edge", "edge"): "edge",
    }
    stop = runtime.stop_on_signals()
    sessions = {}
    for user in sorted(set(owners.values()) | {"cli", "sink"}):
        opts = runtime.ZenohOptions(connect=(endpoint,), user=user, password=creds.password(user))
        sessions[user] = zenoh.open(runtime.zenoh_config(opts))
    rng = random.Random(1)
    sent = {"malformed": 0, "forged": 0, "no_role": 0, "oversize": 0}
    key_list = sorted(owners)
    forged = forged_frames(run, robots)
    frames = malformed_frames(run, rng)  # built once: the fuzzer's own CPU competes with the run
    big = b"\x00" * (10 << 20)
    print("fuzz ready", flush=True)
    period_s, t0, n = 1.0 / rate, time.monotonic(), 0
    try:
        while not stop.is_set():
            n += 1
            if n % int(10 * rate) == 0:  # a 10 MB frame every 10 s: Zenoh's size bound drops it
                sessions[owners[keys.cmd(run, robots[0])]].put(keys.cmd(run, robots[0]), big)
                sent["oversize"] += 1
            elif n % 50 == 0:  # a forged header
                user, key, frame = forged[(n // 50) % len(forged)]
                sessions[user].put(key, frame)
                sent["forged"] += 1
            elif n % 25 == 0:  # a put by a role that may not publish there: the router drops it
                sessions[rng.choice(["cli", "sink"])].put(rng.choice(key_list), b"\x00")
                sent["no_role"] += 1
            else:
                key = rng.choice(key_list)
                i = rng.randrange(len(frames))
                # the random bytes (frames[0]) are new every time
                frame = rng.randbytes(rng.randint(1, 300)) if i == 0 else frames[i]
                sessions[owners[key]].put(key, frame)
                sent["malformed"] += 1
            wait = t0 + n * period_s - time.monotonic()
            if wait > 0:
                stop.wait(wait)
    finally:
        for s in sessions.values():
            s.close()
    print("fuzz sent " + json.dumps(sent), flush=True)
    return 0


# -- the soak ------------------------------------------------------------------------------------


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class Soak:
    def __init__(self, minutes: float, fuzz: bool, rate: float) -> None:
        self.minutes, self.fuzz, self.rate = minutes, fuzz, rate
        self.rss: list[tuple[float, dict[str, float]]] = []  # (minute, {process: MB})
        self.edits = {"applied": 0, "refused": 0, "failed": 0}
        self.stop = threading.Event()
        self.fuzz_proc: subprocess.Popen | None = None
        self.fuzz_out = ""

    def on_ready(self, launcher, endpoint: str, run_id: str, cfg, sc) -> None:
        from scenarios.cmd_up import credentials_path

        creds_path = credentials_path(cfg, run_id)
        creds = runtime.load_credentials(creds_path)
        pids = {name: c.handle.pid for name, c in launcher.children.items()}
        pids["launcher (router)"] = os.getpid()
        threading.Thread(target=self._sample, args=(pids,), daemon=True).start()
        threading.Thread(target=self._edit, args=(endpoint, run_id, creds), daemon=True).start()
        if self.fuzz:
            self.fuzz_proc = subprocess.Popen(
                [sys.executable, __file__, "--fuzz-client", endpoint, run_id, str(creds_path), str(self.rate),
                 ",".join(r.id for r in sc.robots), ",".join(a.id for a in sc.aps)],
                cwd=REPO, stdout=subprocess.PIPE, text=True, start_new_session=True,
            )  # fmt: skip
            line = self.fuzz_proc.stdout.readline() if self.fuzz_proc.stdout else ""
            if "fuzz ready" not in line:
                raise RuntimeError(f"the fuzz client did not start: {line!r}")

    def _sample(self, pids: dict[str, int]) -> None:
        t0 = time.monotonic()
        minute = 0
        while not self.stop.is_set():
            self.rss.append((minute, {n: v for n, p in pids.items() if (v := rss_mb(p)) is not None}))
            minute += 1
            self.stop.wait(max(0.0, t0 + 60 * minute - time.monotonic()))

    def _edit(self, endpoint: str, run_id: str, creds) -> None:
        from scenarios.cmd_obstacle import request

        opts = runtime.ZenohOptions(connect=(endpoint,), user="cli", password=creds.password("cli"))
        places = [(1.0, 0.6), (1.5, -1.0)]
        i = 0
        with runtime.open_session(opts) as session:
            while not self.stop.wait(EDIT_EVERY_S):
                x, y = places[i % 2]
                i += 1
                op = WorldOp(h=Header(**_hdr(run_id, "cli", 0)), op="move", obstacle_id="D", cx_m=x, cy_m=y)
                try:
                    reply = request(session, run_id, op, 3.0)
                except Exception:  # noqa: BLE001 - a benchmark counts it
                    reply = None
                key = "failed" if reply is None else ("applied" if reply.ok else "refused")
                self.edits[key] += 1

    def finish(self) -> None:
        self.stop.set()
        if self.fuzz_proc is not None:
            self.fuzz_proc.terminate()
            try:
                out, _ = self.fuzz_proc.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                self.fuzz_proc.kill()
                out, _ = self.fuzz_proc.communicate()
            self.fuzz_out = out.strip().splitlines()[-1] if out.strip() else ""


def run_half(args, fuzz: bool, tmp: Path) -> dict:
    from scenarios.cmd_up import Hooks, UpConfig, resolve, run_up
    from scenarios.launcher import PopenFactory

    run_id = f"soak{os.getpid()}{'f' if fuzz else 'q'}"
    steps = int(args.minutes * 60 / 0.1)
    cfg = UpConfig(
        scenario=args.scenario, robots=args.robots, rtf=1.0, steps=steps, stop_when_done=False,
        policy=args.policy, run_id=run_id, listen=f"tcp/127.0.0.1:{runtime.free_tcp_port()}",
        summary=tmp / f"{run_id}.json", log_dir=tmp / f"{run_id}_logs", grace_s=5.0,
        # not runs/<run-id>/: the benchmark leaves nothing in the checkout
        run_config=tmp / f"{run_id}.run.json", credentials=tmp / f"{run_id}.credentials.json",
    )  # fmt: skip
    sc, _ = resolve(cfg)
    soak = Soak(args.minutes, fuzz, args.fuzz_rate)
    try:
        result = run_up(
            cfg,
            factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO),
            hooks=Hooks(on_ready=lambda launcher, ep, run: soak.on_ready(launcher, ep, run, cfg, sc)),
            out=lambda s: None,
            install_signals=False,
        )
    finally:
        soak.finish()
    summary = json.loads(cfg.summary.read_text()) if cfg.summary.exists() else {}
    lost = result.clock.lost if result.clock else {}
    return {
        "fuzz": fuzz,
        "exit_code": result.exit_code,
        "error": result.error,
        "ticks": summary.get("clock", {}).get("ticks"),
        "deaths": summary.get("deaths", []),
        "lost": {p: len(t) for p, t in lost.items()},
        "lost_total": sum(len(t) for t in lost.values()),
        "rejects": summary.get("rejects_total", {}),
        "edits": soak.edits,
        "revisions": len(summary.get("world_revisions", [])),
        "rss": soak.rss,
        "fuzz_sent": soak.fuzz_out,
        "logs": str(cfg.log_dir),
    }


def report(half: dict) -> None:
    name = "with fuzz" if half["fuzz"] else "without fuzz"
    print(
        f"\n== {name}: exit {half['exit_code']} {half['error']}; {half['ticks']} ticks; logs {half['logs']}"
    )
    if half["fuzz_sent"]:
        print(f"   {half['fuzz_sent']}")
    print(f"   deaths: {half['deaths'] or 'none'}")
    print(f"   lost ticks: {half['lost_total']} {half['lost'] or ''}")
    print(f"   obstacle edits: {half['edits']} ({half['revisions']} layout revisions in the summary)")
    print("   rejects (every process, by kind/reason):")
    for k, n in half["rejects"].items():
        print(f"     {k:<36}{n:>8}")
    if not half["rss"]:
        return
    names = sorted(half["rss"][0][1])
    print("   RSS (MB) by minute:")
    print("     " + f"{'process':<22}" + "".join(f"{m:>8}" for m, _ in half["rss"]) + "  after min 1")
    for n in names:
        row = [snap.get(n) for _, snap in half["rss"]]
        base = row[1] if len(row) > 1 and row[1] else None
        later = [v for v in row[1:] if v is not None]
        change = (
            f"{100 * (max(later) - base) / base:+.1f}% / {100 * (min(later) - base) / base:+.1f}%"
            if base and later
            else "-"
        )
        print("     " + f"{n:<22}" + "".join(f"{v:>8.1f}" if v else f"{'-':>8}" for v in row) + f"  {change}")


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--fuzz-client":
        ep, run, creds, rate, robots, aps = sys.argv[2:8]
        return fuzz_client(ep, run, creds, float(rate), robots.split(","), aps.split(","))
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0, help="length of each half (default 30)")
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--scenario", default="s2")
    p.add_argument("--policy", default="none", help="the edge's policy (default none: go-to-target)")
    p.add_argument("--fuzz-rate", type=float, default=100.0, help="bad frames a second (default 100)")
    p.add_argument("--only", choices=("fuzz", "quiet"), help="run one half only")
    args = p.parse_args()
    load = os.getloadavg()
    print(f"bench_soak: {args.scenario} K={args.robots} real time, {args.minutes:g} min per half, "
          f"edit every {EDIT_EVERY_S:g} s, fuzz {args.fuzz_rate:g}/s; load {load[0]:.1f}")  # fmt: skip
    halves = []
    out_dir = REPO / "runs" / f"soak{os.getpid()}"  # logs and summaries stay for a look afterwards
    for fuzz in (False, True):
        if args.only and args.only != ("fuzz" if fuzz else "quiet"):
            continue
        half = run_half(args, fuzz, out_dir)
        report(half)
        halves.append(half)
        sys.stdout.flush()
    if len(halves) == 2:
        q, f = halves
        print(f"\nlost ticks: {f['lost_total']} with fuzz vs {q['lost_total']} without "
              f"(goal: no more with fuzz); deaths {len(f['deaths'])} vs {len(q['deaths'])}; "
              f"load now {os.getloadavg()[0]:.1f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
