"""`darwin demo`: the paper's whole story, live, in real time (what `make demo` runs).

It checks every shipped scenario, then runs `darwin up` headless in real time on S2 with a demo
route, recording `runs/demo.rrd` and writing `runs/demo.json`, and prints the story step by step:

1. **Dead zone.** r0 drives from (-1, 0) to (2, 0) (S2's robot starts at the origin; the demo's
   route starts further west so that it crosses a dead zone first). Around (-0.5, 0) both APs read below
   lambda = 10 dB: the link is in outage, the edge's gate drops r0's frames and r0 keeps its last
   command (Sec. 4.3.5). The summary counts the outage ticks and the dropped frames.
2. **Shelf D moves** once r0 has passed x = 0 m: `darwin obstacle move D --x 1.0 --y 0.6`, the CLI
   a user would type. D's lower face is then 0.215 m from r0's straight line, inside the 25 cm
   safety distance: the policy trained on S2 drives into the stop; it has to learn to keep off D.
3. **The twin detects it** (Module 1 from r0's laser and camera; Module 2 fires).
4. **The retrainer fine-tunes the serving policy by RL in the detected twin** (`edge.retrain`,
   a budget in env steps, from the actor and critic of the policy file), compares it with the
   serving one in twin rollouts and swaps in the RL candidate unless it is worse. If the guard
   keeps the serving policy, the summary says so and this step is missing.
5. **r0 finishes its route on the new policy.**

Why it does not depend on the machine's speed: the retraining takes a fixed number of env steps,
but its wall time varies 3x between machines of this kind (AMX Xeon vs AVX2 EPYC) and with the
load. In real time the robot would drive on the old policy meanwhile, so on a fast machine the
swap lands before D and on a slow one r0 reaches its target (or D's safety stop) first, with
"0 retrain(s), 0 swap(s)". So the demo runs the edge with
`--hold-while-retraining`: from the trigger until the swap the edge holds every robot (lv = av =
0), then r0 resumes on the new policy. Every step happens, in this order, on any machine; only the
number of ticks r0 waits differs (printed). A longer route alone would not do it (a 2-core machine
under load can take minutes), nor would lockstep (not real time).

The demo exits 0 when every step of the story happened, 1 when one is missing (it says which),
2 on bad arguments. Without a shipped policy the edge drives with its go-to-target controller and
nothing is moved; until the robot, AP and edge processes exist it runs a process-to-process
exchange of every message type instead.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from proto import runtime
from scenarios.cmd_scenario import main as scenario_main
from scenarios.exchange import ping


def exchange_demo() -> int:
    port = runtime.free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    echo = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "scenarios.exchange",
            "echo",
            "--run",
            "demo",
            "--mode",
            "router",
            "--listen",
            endpoint,
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        if "echo ready" not in (echo.stdout.readline() if echo.stdout else ""):
            print("demo: the echo process did not start", file=sys.stderr)
            return 1
        with runtime.open_session(runtime.ZenohOptions(connect=(endpoint,))) as session:
            results = ping(session, "demo")
        print(f"\nprocess-to-process exchange over zenoh ({endpoint}):")
        print(f"  {'message':<14}{'result':<8}{'round trip':>12}")
        for r in results:
            print(f"  {r.kind:<14}{'ok' if r.ok else 'FAILED':<8}{r.rtt_ms:>9.2f} ms")
        return 0 if all(r.ok for r in results) else 1
    finally:
        echo.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        echo.wait(timeout=10)
        print(f"echo process stopped on SIGTERM in {time.monotonic() - t0:.2f} s (exit {echo.returncode})")


LIVE_MODULES = ("robot_agent.__main__", "ap_emulator.__main__", "edge.__main__")
# A tick budget, not the demo's length: the run ends when r0 arrives. 3 m at 0.22 m/s is ~140
# ticks; the rest is room for the hold while the retraining runs (10 min of real time in all).
DEMO_STEPS = 6000
DEMO_ROBOT = "r0"
# x_m, y_m, yaw_rad: 0.25 m west of S2's dead zone around (-0.5, 0), facing it. Measured in the
# twin with a TD3 policy (6 trials each): from here 19-25 outage steps every trial; from (-2, 0)
# 6-16, and live it once went round the zone (no outage at all)
DEMO_START = (-1.0, 0.0, 0.0)
DEMO_TARGET = (2.0, 0.0)  # S2's own target
MOVE_AFTER_X_M = 0.0  # D moves once r0 has passed this x (after the dead zone, before D)
MOVE_LATEST_TICK = 600  # ...or at this tick if r0 never gets there (the story still moves D)
# D's lower face 0.215 m from r0's line y = 0: inside the 25 cm safety distance, so the policy
# trained on S2 meets the safety stop there. Straight across the path (y = 0) D would shadow AP2
# and put the floor in front of it in outage on both APs (checked with the twin's RF map).
MOVE = ("move", "D", "--x", "1.0", "--y", "0.6")


def missing_live_modules() -> list[str]:
    missing = []
    for name in LIVE_MODULES:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            missing.append(name.removesuffix(".__main__"))
    return missing


def demo_scenario(out_dir: Path) -> Path:
    """S2 with the demo route (DEMO_START -> DEMO_TARGET), written to `out_dir`: the paper's
    scenario files stay as they are. Everything but r0's start and target is S2's (checked)."""
    from twin.scenario import SHIPPED_DIR, Point2D, Pose2D, RobotSpec, load_scenario, parse_scenario

    src = SHIPPED_DIR / "s2.toml"
    text = src.read_text(encoding="utf-8")
    x, y, yaw = DEMO_START
    start = f"start = {{ x_m = {x}, y_m = {y}, yaw_rad = {yaw} }}  # darwin demo: west of the dead zone"
    text, n_start = re.subn(r"(?m)^start = \{[^}]*\}.*$", start, text, count=1)
    tx, ty = DEMO_TARGET
    text, n_target = re.subn(
        r"(?m)^target = \{[^}]*\}.*$", f"target = {{ x_m = {tx}, y_m = {ty} }}", text, count=1
    )
    rf = (src.parent / "rf" / "s2.csv").resolve()
    text, n_rf = re.subn(r'(?m)^data = "[^"]*"', f'data = "{rf.as_posix()}"', text, count=1)
    if (n_start, n_target, n_rf) != (1, 1, 1):
        raise ValueError(f"{src}: cannot derive the demo route (robot start/target or rf.data not found)")
    demo = parse_scenario(text, "<demo s2>", src.parent)
    s2 = load_scenario(src)
    want = (RobotSpec(s2.robots[0].id, Pose2D(x, y, yaw), Point2D(tx, ty)),)

    def same(a: Any) -> Any:
        return replace(a, robots=(), source="", rf=replace(a.rf, data=Path(a.rf.data).resolve()))

    if demo.robots != want or same(demo) != same(s2):
        raise ValueError(f"{src}: the demo scenario differs from S2 beyond r0's route")
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "demo_s2.toml"
    path.write_text(
        "# written by `darwin demo`: scenarios/s2.toml with r0's start moved west of the dead zone\n" + text,
        encoding="utf-8",
    )
    return path


# ---------------------------------------------------------------------------------------------
# The story, from the messages the launcher sees (pure: fed messages, prints nothing itself)


@dataclass
class DemoStory:
    """The five steps of the demo, each with its ticks, built from the run's messages."""

    robot_id: str = DEMO_ROBOT
    dt_s: float = 0.1
    outage_ticks: list[int] = field(default_factory=list)
    dropped_ticks: list[int] = field(default_factory=list)
    move_tick: int | None = None
    move_cause: str = ""
    trigger_tick: int | None = None
    trigger_similarity: float | None = None
    retrain_start_tick: int | None = None
    retrain_end: dict[str, float] = field(default_factory=dict)
    retrain_end_tick: int | None = None
    swap_tick: int | None = None
    swap_values: dict[str, float] = field(default_factory=dict)
    swaps: int = 0
    reached_tick: int | None = None
    collisions: int = 0
    last_xy_m: tuple[float, float] | None = None
    _first_revision: int | None = None
    _collided: bool = False

    def feed(self, msg: Any) -> None:
        kind = type(msg).__name__
        if kind == "TruthBatch":
            for t in msg.truths:
                self.feed(t)
        elif kind == "RobotTruth" and msg.robot_id == self.robot_id:
            self.last_xy_m = (msg.x_m, msg.y_m)
            if msg.collided and not self._collided:
                self.collisions += 1
            self._collided = msg.collided
            if msg.reached and self.reached_tick is None:
                self.reached_tick = msg.h.tick
        elif kind == "LinkBatch":
            mine = msg.entry(self.robot_id)
            outage = mine is not None and mine.associated and mine.outage
            if outage and msg.h.tick not in self.outage_ticks[-1:]:
                self.outage_ticks.append(msg.h.tick)
        elif kind == "WorldLayout":
            if self._first_revision is None or msg.revision < self._first_revision:
                self._first_revision = msg.revision if self._first_revision is None else self._first_revision
            if msg.revision > (self._first_revision or 0) and self.move_tick is None and "move" in msg.cause:
                self.move_tick, self.move_cause = msg.h.tick, msg.cause
        elif kind == "EdgeEvent":
            self._event(msg)

    def _event(self, e: Any) -> None:
        tick = e.h.tick
        if e.kind == "frame_dropped" and e.robot_id == self.robot_id:
            self.dropped_ticks += [tick] * int(e.values.get("count", 1) if e.values else 1)
        elif e.kind == "trigger" and self.move_tick is not None and tick >= self.move_tick:
            if self.trigger_tick is None:
                self.trigger_tick, self.trigger_similarity = tick, e.similarity
        elif e.kind == "retrain_start" and self.trigger_tick is not None and self.retrain_start_tick is None:
            self.retrain_start_tick = tick
        elif (
            e.kind == "retrain_end" and self.retrain_start_tick is not None and self.retrain_end_tick is None
        ):
            self.retrain_end_tick, self.retrain_end = tick, dict(e.values)
        elif e.kind == "swap" and self.retrain_end_tick is not None:
            self.swaps += 1
            if self.swap_tick is None:
                self.swap_tick, self.swap_values = tick, dict(e.values)

    # -- the steps ----------------------------------------------------------------------------
    def dead_zone(self) -> tuple[int, int] | None:
        """(first, last) tick of r0's first outage spell before the move, if any."""
        ticks = [t for t in self.outage_ticks if self.move_tick is None or t < self.move_tick]
        if not ticks:
            return None
        first = last = ticks[0]
        for t in ticks[1:]:
            if t > last + 3:  # a spell: outage ticks with gaps of at most 2 ticks
                break
            last = t
        return first, last

    def steps(self, *, moved: bool = True) -> list[tuple[str, bool, str]]:
        """(name, happened, what) for each step of the story, in order."""
        s = self.dt_s
        out: list[tuple[str, bool, str]] = []
        dz = self.dead_zone()
        dropped = len(self.dropped_ticks)
        if dz is None:
            out.append(
                ("dead zone", False, f"{self.robot_id} never was in outage; gate dropped {dropped} frame(s)")
            )
        else:
            a, b = dz
            n_drop = sum(a <= t <= b + 1 for t in self.dropped_ticks)
            out.append(
                (
                    "dead zone",
                    n_drop > 0,
                    f"{self.robot_id} in outage ticks {a}-{b} ({(b - a + 1) * s:.1f} s): it kept its last "
                    f"command; the gate dropped {n_drop} of its frames then ({dropped} in the run)",
                )
            )
        if not moved:
            return out
        out.append(
            (
                "shelf D moves",
                self.move_tick is not None,
                f"tick {self.move_tick} ({self.move_cause})"
                if self.move_tick is not None
                else "no move reached the world",
            )
        )
        if self.trigger_tick is not None and self.move_tick is not None:
            sim = "" if self.trigger_similarity is None else f", S = {self.trigger_similarity:.3f}"
            what = (
                f"tick {self.trigger_tick}, {self.trigger_tick - self.move_tick} tick(s) after the move{sim}"
            )
        else:
            what = "Module 2 did not fire after the move"
        out.append(("twin detects it", self.trigger_tick is not None, what))
        if self.swap_tick is not None and self.trigger_tick is not None:
            v, e = self.swap_values, self.retrain_end
            won = v.get("new_won", 1.0) >= 1.0
            what = (
                f"RL fine-tuning ticks {self.retrain_start_tick}-{self.retrain_end_tick} "
                f"({e.get('env_steps', v.get('env_steps', 0)):.0f} env steps"
                + (f" in {v['attempts']:.0f} attempts" if v.get("attempts", 1) > 1 else "")
                + f", {e.get('updates', 0):.0f} updates, "
                f"{e.get('wall_s', 0.0):.1f} s wall); guard: new {v.get('new_arrived', 0):.0f} vs serving "
                f"{v.get('current_arrived', 0):.0f} arrivals of {v.get('new_rollouts', 0):.0f} twin rollouts"
                + (
                    f" (new from r0's pose and {v['new_own_rollouts'] - 1:.0f} jittered copies: "
                    f"{v.get('new_own_arrived', 0) * v['new_own_rollouts']:.0f} arrive)"
                    if v.get("new_own_rollouts")
                    else ""
                )
                + "; "
                f"{'new policy' if won else 'serving policy kept'} v{v.get('version', 0):.0f} at tick {self.swap_tick}, "
                f"{self.swap_tick - self.trigger_tick} tick(s) after detection"
            )
            if v.get("held_ticks"):
                what += f" (r0 held {v['held_ticks']:.0f} ticks meanwhile)"
            # The story is a new policy (issue 13, item 8): the guard keeping the serving one (the
            # RL candidate was worse in twin rollouts) is a retraining that ran, reported as
            # such, but this step is then missing.
            out.append(("retrainer swaps in a new policy", won, what))
        else:
            won = False
            out.append(("retrainer swaps in a new policy", False, "no retraining after the trigger finished"))
        on_new = (
            self.reached_tick is not None
            and self.swap_tick is not None
            and self.reached_tick > self.swap_tick
        )
        if self.reached_tick is not None:
            what = f"reached at tick {self.reached_tick}" + (
                f", {self.reached_tick - self.swap_tick} ticks on the "
                + ("new policy" if won else "serving policy the guard kept")
                if on_new
                else " before any swap"
            )
        else:
            what = f"not reached (last at {self.last_xy_m})"
        what += f"; {self.collisions} collision(s)"
        out.append(("route finished on the new policy", on_new and won and self.collisions == 0, what))
        return out

    def report(self, *, moved: bool = True) -> tuple[str, bool]:
        lines = ["", "== the story"]
        ok = True
        for k, (name, done, what) in enumerate(self.steps(moved=moved), 1):
            ok &= done
            lines.append(f"  {k}. {name:<34}{'ok  ' if done else 'MISSING'}  {what}")
        lines.append("  the whole story happened" if ok else "  the story is incomplete (see MISSING above)")
        return "\n".join(lines), ok


# ---------------------------------------------------------------------------------------------


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="darwin demo",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--exchange-only", action="store_true", help="skip the live run")
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help=f"tick budget (default {DEMO_STEPS})")
    parser.add_argument("--out-dir", type=Path, default=Path("runs"), help="where demo.rrd and demo.json go")
    parser.add_argument("--no-move", action="store_true", help="do not move an obstacle during the run")
    parser.add_argument(
        "--no-hold",
        action="store_true",
        help="let the robot drive on the old policy while the retraining runs (the paper's Sec. 4.2; "
        "the story then depends on how fast this machine trains)",
    )
    parser.add_argument(
        "--policy", type=Path, default=None, help="policy checkpoint (default: the shipped S2 policy)"
    )
    parser.add_argument(
        "--rtf",
        type=float,
        default=1.0,
        help="real-time factor (default 1; 0: lockstep, as fast as the machine allows)",
    )
    args = parser.parse_args(argv)
    if args.steps < 1 or not args.rtf >= 0:
        print(f"darwin demo: error: --steps {args.steps} / --rtf {args.rtf} out of range", file=sys.stderr)
        return 2
    print("== scenario check")
    if scenario_main(["check"]) != 0:
        return 2
    missing = missing_live_modules()
    if args.exchange_only or missing:
        if missing:
            print(f"\n(live run skipped: not built yet: {', '.join(missing)})")
        print("\n== message exchange")
        return exchange_demo()
    from scenarios import cmd_up

    args.out_dir.mkdir(parents=True, exist_ok=True)
    rrd, summary = args.out_dir / "demo.rrd", args.out_dir / "demo.json"
    scenario = demo_scenario(args.out_dir)
    argv = [
        str(scenario),
        "--headless",
        "--steps",
        str(args.steps),
        "--record",
        str(rrd),
        "--summary",
        str(summary),
    ]
    argv += ["--rtf", str(args.rtf)] if args.rtf > 0 else ["--lockstep"]
    policies = Path(__file__).resolve().parent / "policies"
    policy = args.policy or next(
        (policies / n for n in ("s2.pt", "s2_best.pt") if (policies / n).is_file()), None
    )
    if policy is not None and not policy.is_file():
        print(f"darwin demo: error: --policy {policy}: no such file", file=sys.stderr)
        return 2
    if policy is None:
        print(f"\n(no shipped policy in {policies} yet: the edge drives with its go-to-target controller)")
        argv += ["--policy", "none"]
    else:
        argv += ["--policy", str(policy)]
    # The paper's story (Sec. 4): an obstacle moves, the twin notices, the policy retrains and the
    # robot adapts. Only with a policy that can be retrained; the go-to-target controller cannot.
    move = policy is not None and not args.no_move
    if move and not args.no_hold:
        argv += ["--edge-arg=--hold-while-retraining"]
    print(f"\n== live run: darwin up {' '.join(argv)}")
    print(
        f"   route: {DEMO_ROBOT} from {DEMO_START[:2]} to {DEMO_TARGET}, through the dead zone around (-0.5, 0)"
    )
    if move:
        print(f"   once {DEMO_ROBOT} passes x = {MOVE_AFTER_X_M:g} m: darwin obstacle {' '.join(MOVE)}")
    story = DemoStory()
    mover = _Move(story) if move else None
    hooks = cmd_up.Hooks(
        on_ready=mover.on_ready if mover else None,
        on_message=mover.on_message if mover else story.feed,
    )
    result = cmd_up.run_up(cmd_up.config_from_argv(argv), hooks=hooks, out=lambda s: print(s, flush=True))
    if mover is not None:
        mover.report()
    text, whole = story.report(moved=move)
    print(text)
    if result.exit_code == 0:
        if rrd.exists():
            print(f"\nopen the recording with:  .venv/bin/rerun {rrd}")
        else:
            print(f"\nno recording at {rrd} (the Rerun sink did not run)")
        print(f"summary JSON: {summary}")
    if result.exit_code != 0:
        return result.exit_code
    return 0 if whole else 1


class _Move:
    """Feeds the story and moves D (in its own CLI process) once r0 has passed MOVE_AFTER_X_M."""

    def __init__(self, story: DemoStory) -> None:
        self.story = story
        self.where: tuple[str, str] | None = None
        self.proc: subprocess.Popen | None = None

    def on_ready(self, launcher, endpoint: str, run_id: str) -> None:
        self.where = (endpoint, run_id)

    def on_message(self, msg) -> None:
        self.story.feed(msg)
        truths = msg.truths if type(msg).__name__ == "TruthBatch" else [msg]
        for t in truths:
            if type(t).__name__ == "RobotTruth" and t.robot_id == DEMO_ROBOT:
                self._maybe_move(t)

    def _maybe_move(self, t) -> None:
        if self.proc is not None or self.where is None:
            return
        if t.x_m < MOVE_AFTER_X_M and t.h.tick < MOVE_LATEST_TICK:
            return
        endpoint, run_id = self.where
        # the CLI a user would type, in its own process; the run is not held up by it
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "scenarios.cli",
                "obstacle",
                *MOVE,
                "--run",
                run_id,
                "--connect",
                endpoint,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )

    def report(self) -> None:
        if self.proc is None:
            print("demo: the run ended before the obstacle move")
            return
        out, _ = self.proc.communicate(timeout=30)
        print(f"demo: darwin obstacle {' '.join(MOVE)} -> {out.strip()} (exit {self.proc.returncode})")
