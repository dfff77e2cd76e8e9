"""End to end: `darwin up` with the real world keeper, AP, robot and edge processes, lockstep, seeded.

Each test runs the launcher in this process (`scenarios.cmd_up.run_up`, the code `darwin up` runs)
with a tap on every message the launcher polls, and bounded ticks; the launcher reaps every child
and closes its router session before the test returns.

`--policy none` is the edge's deterministic go-to-target controller (edge.service.goto_target):
tests (a), (b) and (e) are about the system (links, gate, deaths), not about the learned policy,
and must not depend on a training run. (c) needs a policy that can be retrained and (d) compares
against the in-process env through the same actor, so both use a small untrained DDPG checkpoint
made here.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
from collections import defaultdict
from dataclasses import dataclass, field

import pytest

from proto import keys
from scenarios.cmd_up import Hooks, UpConfig, run_up
from scenarios.launcher import PopenFactory
from tests.helpers import REPO, free_port


def test_every_process_module_is_there():
    # Everything is built: a missing module fails here by name (and the runs below fail), not skips.
    mods = ("robot_agent.__main__", "ap_emulator.__main__", "edge.__main__", "twin.world", "edge.env")
    assert [m for m in mods if importlib.util.find_spec(m) is None] == []


@dataclass
class Run:
    result: object
    summary: dict
    lines: list[str]
    msgs: list = field(default_factory=list)

    def of(self, kind: str, rid: str | None = None) -> list:
        return [m for m in self.msgs if type(m).__name__ == kind and (rid is None or m.robot_id == rid)]


def live(tmp_path, *, on_message=None, on_ready=None, stop_when=None, cmds: bool = False, **cfg_kw) -> Run:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = f"e2e{os.getpid()}x{free_port()}"
    cfg = UpConfig(
        **{
            "sink": False,
            "listen": endpoint,
            "run_id": run_id,
            "summary": tmp_path / "summary.json",
            "log_dir": tmp_path / "logs",
            "run_config": tmp_path / "run.json",
            "grace_s": 5.0,
            "ack_timeout_s": 3.0,
            **cfg_kw,
        }
    )
    msgs: list = []

    def tap(m):
        msgs.append(m)
        if on_message is not None:
            on_message(m)

    lines: list[str] = []
    extra = (f"{keys.run_prefix(run_id)}/robot/*/cmd",) if cmds else ()
    result = run_up(
        cfg,
        factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO),
        hooks=Hooks(on_message=tap, on_ready=on_ready, extra_keys=extra, stop_when=stop_when),
        out=lines.append,
        install_signals=False,
    )
    summary = json.loads(cfg.summary.read_text()) if cfg.summary.exists() else {}
    return Run(result, summary, lines, msgs)


def _explain(run: Run) -> str:
    return "\n".join(run.lines[-30:])


# (a) ------------------------------------------------------------------------------------------


def _s1_two_lanes(tmp_path):
    """S1's floor, APs and RF campaign with two robots on opposite lanes, r0 west->east at
    y = -0.5 m and r1 east->west at y = +0.5 m, each starting next to its closest AP.

    Not the shipped S1 robot: it starts at the origin, where its initial (closest; a tie, so ap1)
    AP measures 9.7 dB < lambda = 10 dB, so in the live system it is in outage from tick 0 and no
    command can ever reach it (reported to the robot/AP/edge owners). Both lanes stay above
    lambda under best-SNR allocation; the go-to-target controller has no obstacle logic, so the
    lanes keep the robots 1 m apart."""
    text = (REPO / "scenarios" / "s1.toml").read_text()
    swaps = {
        "start = { x_m = 0.0, y_m = 0.0, yaw_rad = 0.0 }": "start = { x_m = -1.5, y_m = -0.5, yaw_rad = 0.0 }",
        "target = { x_m = 2.0, y_m = 0.0 }": (
            'target = { x_m = 1.5, y_m = -0.5 }\n\n[[robots]]\nid = "r1"\n'
            "start = { x_m = 1.5, y_m = 0.5, yaw_rad = 3.141592653589793 }\ntarget = { x_m = -1.5, y_m = 0.5 }"
        ),
        'data = "rf/s1.csv"': f'data = "{REPO / "scenarios" / "rf" / "s1.csv"}"',
    }
    for old, new in swaps.items():
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / "s1_two_lanes.toml"
    path.write_text(text)
    return path


def test_a_two_robots_reach_their_targets_in_s1(tmp_path):
    run = live(tmp_path, scenario=str(_s1_two_lanes(tmp_path)), policy="none", steps=400)
    assert run.result.exit_code == 0, _explain(run)
    assert run.summary["clock"]["stop_reason"].startswith("all robots reached"), _explain(run)
    for rid in ("r0", "r1"):
        r = run.summary["robots"][rid]
        assert r["reached"] and r["collisions"] == 0 and not r["lost"], (rid, r)
    assert run.summary["lost_ticks"] == {}
    assert all(rc == 0 for rc in run.result.returncodes.values()), run.result.returncodes


# (b) ------------------------------------------------------------------------------------------


def _link_ticks(run: Run, rid: str) -> tuple[set[int], set[int], dict[int, object]]:
    outage, handover, by_tick = set(), set(), {}
    for batch in run.of("LinkBatch"):
        e = batch.entry(rid)
        if e is not None and e.associated:
            by_tick[batch.h.tick] = e
            if e.outage:
                outage.add(batch.h.tick)
            elif e.in_handover:
                handover.add(batch.h.tick)
    return outage, handover, by_tick


def _runs(ticks: set[int]) -> list[int]:
    lengths, prev = [], None
    for t in sorted(ticks):
        if prev is not None and t == prev + 1:
            lengths[-1] += 1
        else:
            lengths.append(1)
        prev = t
    return lengths


def _s2_across_the_dead_zone(tmp_path):
    """S2 with r0 driving from (-1.5, 0) to (1.5, 0): through the cell at (-0.5, 0) where both APs
    are below lambda = 10 dB (9.3 / 9.8 dB, Fig. 7's dead zone; outage, Eq. 12), then into cells
    where AP2 is best (a handover). S2's watchdog (5 s) is longer than the 2.3 s of outage, so the
    robot keeps its last command through it (Sec. 4.3.5) instead of stopping inside it."""
    text = (REPO / "scenarios" / "s2.toml").read_text()
    swaps = {
        "start = { x_m = 0.0, y_m = 0.0, yaw_rad = 0.0 }": "start = { x_m = -1.5, y_m = 0.0, yaw_rad = 0.0 }",
        "target = { x_m = 2.0, y_m = 0.0 }": "target = { x_m = 1.5, y_m = 0.0 }",
        'data = "rf/s2.csv"': f'data = "{REPO / "scenarios" / "rf" / "s2.csv"}"',
    }
    for old, new in swaps.items():
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / "s2_dead_zone.toml"
    path.write_text(text)
    return path


def test_b_frames_are_dropped_at_outage_ticks_and_delayed_through_handovers(tmp_path):
    sc_path = _s2_across_the_dead_zone(tmp_path)
    run = live(tmp_path, scenario=str(sc_path), policy="none", steps=250, cmds=True)
    assert run.result.exit_code == 0, _explain(run)
    last = run.summary["clock"]["ticks"] - 1
    outage, handover, by_tick = _link_ticks(run, "r0")
    assert outage and handover, f"the route gave {len(outage)} outage and {len(handover)} handover ticks"
    ev = defaultdict(set)
    for e in run.of("EdgeEvent", "r0"):
        if e.kind in ("frame_dropped", "frame_delayed"):
            ev[(e.kind, e.text)].add(int(e.values["tick"]))
    closed = {t for t in by_tick if t < last}  # the last tick may end before the edge closes it
    assert ev[("frame_dropped", "outage")] == outage & closed
    assert ev[("frame_dropped", "downlink:outage")] == outage & closed
    assert ev[("frame_delayed", "handover")] == handover & closed
    # each handover holds the link for ceil(handover_delay_s / dt_s) ticks (0.2 s / 0.1 s = 2)
    from twin.scenario import load_scenario

    sc = load_scenario(sc_path)
    delay_ticks = {math.ceil(a.handover_delay_s / sc.dt_s - 1e-9) for a in sc.aps}
    assert len(delay_ticks) == 1
    handovers = run.summary["robots"]["r0"]["handovers"]
    assert handovers >= 1 and _runs(handover) == [delay_ticks.pop()] * handovers, _runs(handover)
    # no command was sent for a tick after an unusable one
    sent = {c.for_tick for c in run.of("Command", "r0")}
    assert not sent & {t + 1 for t in outage | handover}
    assert sent & {t + 1 for t in closed - outage - handover}
    s = run.summary["robots"]["r0"]
    assert s["outage_ticks"] == len(outage) and s["frames_delayed"] == len(ev[("frame_delayed", "handover")])


# (c) ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    """An untrained small policy file for S2 (the shipped policy may not exist yet)."""
    from edge.env import DarwinEnv
    from edge.training import untrained_policy
    from twin.scenario import load_scenario

    path = tmp_path_factory.mktemp("policy") / "tiny.pt"
    env = DarwinEnv(load_scenario("s2"))
    untrained_policy(env, seed=0, hidden=(16, 16)).save(path)
    return path


SHIPPED = REPO / "scenarios" / "policies" / "s2.pt"
MOVE_D_ACROSS = ["move", "D", "--x", "1.0", "--y", "0.0"]  # across r0's path (0, 0) -> (2, 0)


def _run_with_move(
    tmp_path, move_at_tick: int, stop_after_swap: bool, scenario: str = "s2", **cfg_kw
) -> tuple[Run, list]:
    endpoint: dict[str, str] = {}
    moved: list[subprocess.CompletedProcess] = []

    def on_ready(launcher, ep, run_id):
        endpoint.update(ep=ep, run=run_id)

    def on_message(m):
        if not moved and type(m).__name__ == "RobotTruth" and m.h.tick >= move_at_tick:
            # the real CLI, as a user would type it while the run goes on
            moved.append(
                subprocess.run(
                    [
                        sys.executable,
                        "-m",
                        "scenarios.cli",
                        "obstacle",
                        *MOVE_D_ACROSS,
                        "--run",
                        endpoint["run"],
                        "--connect",
                        endpoint["ep"],
                    ],
                    capture_output=True,
                    text=True,
                    timeout=30,
                    cwd=REPO,
                )  # fmt: skip
            )

    swapped: list[int] = []

    def tap(m):
        on_message(m)
        if type(m).__name__ == "EdgeEvent" and m.kind == "swap":
            swapped.append(m.h.tick)
        if swapped and type(m).__name__ == "RobotTruth":
            swapped.append(m.h.tick)

    def stop_when():  # 30 ticks after the swap is enough to see the new policy drive
        return "swap seen" if swapped and swapped[-1] >= swapped[0] + 30 else None

    run = live(
        tmp_path,
        scenario=scenario,
        on_ready=on_ready,
        on_message=tap,
        stop_when=stop_when if stop_after_swap else None,
        **cfg_kw,
    )
    return run, moved


def test_c_a_cli_move_is_detected_triggers_once_and_the_retrained_policy_is_swapped_in(tmp_path, tiny_policy):
    # The mechanics, with a small untrained actor (retraining is one short trial in the twin):
    # the move is seen by the world keeper, the edge's twin notices it from the robot's sensors
    # alone, the trigger fires once, the policy retrains in the background and is swapped in.
    # Roaming on (S2's [rf] roam_after_s = 1 s): the untrained actor parks r0 in front of D and turns
    # it slowly, its radio roams to AP1 and its frames pass the gate for the rest of the run. On the
    # odometry pose the gyro bias then turned the far walls and shelf A about r0 and Module 2 fired
    # again (6 triggers for one move); the edge localizes r0 against the map before Module 1
    # (twin.localize, docs/detection.md "Localization"), so the one move fires once.
    run, moved = _run_with_move(
        tmp_path,
        5,
        True,
        scenario="s2",
        policy=str(tiny_policy),
        steps=4000,  # an upper bound: the run ends 30 ticks after the swap
        stop_when_done=False,
        # lockstep outruns an RL job (4,000 ticks in ~30 s): the retraining is modelled as taking
        # 30 ticks, and the clock waits for the held tick
        ack_timeout_s=120.0,
        edge_args=("--retrain-steps", "1250", "--retrain-hold-ticks", "30"),
    )
    assert run.result.exit_code == 0, _explain(run)
    assert moved and moved[0].returncode == 0 and "revision 2: move D ok" in moved[0].stdout, moved
    s = run.summary
    (rev2,) = [r for r in s["world_revisions"] if r["revision"] == 2]
    assert rev2["cause"] == "move D" and rev2["tick"] >= 5
    assert s["edge"]["triggers"] == 1, s["edge"]
    assert s["edge"]["retrains"] == 1 and s["edge"]["swaps"] == 1, s["edge"]
    (adapt,) = s["edge"]["time_to_adapt"]
    assert adapt["change_tick"] <= adapt["detect_tick"] <= adapt["swap_tick"], adapt
    # the twin instance after the trigger has a box where D now stands
    twins = [e for e in run.of("EdgeEvent") if e.kind == "twin_instance" and e.h.tick >= adapt["detect_tick"]]
    assert twins and any(abs(o.cx_m - 1.0) < 0.3 and abs(o.cy_m) < 0.3 for o in twins[0].obstacles), twins[:1]


@pytest.mark.long
@pytest.mark.timeout(1500)
def test_c_with_the_shipped_policy_the_robot_then_reaches_its_target_without_collision(tmp_path):
    # Opt-in (-m long), and failing today: it is the target, not a regression guard. D moves to
    # (1.0, 0.0), across r0's straight run to (2, 0). The shipped S2 policy (TD3 from scratch on
    # S2's own layout: 1.00 success, 63.5 steps on 20 spread targets) has never seen a shelf on
    # that line; in the twin the earlier shipped policy arrived 0 of 5 times from the trigger pose,
    # the RL fine-tuning's best candidate (1,250 env steps) 2 of 5, and more fine-tuning collapsed
    # to 0 of 5 by 1,500 steps (benchmarks/bench_retrain.py --d-at 1.0 0.0). The policy shipped
    # now arrives 2 of 5; fine-tuned from its file's critic, 2 of 5 at the first candidate and 0
    # of 5 after it, so the guard keeps it (docs/notes/2026-12-25-retrain-critic.md); with
    # planner demonstrations in the buffer, or 6,000 steps at a 10x faster actor, no candidate
    # arrives from the robot's own pose (docs/notes/2026-12-25-detours.md). The robot then does not reach its target
    # within 900 ticks. A policy trained on moving shelves steers by its laser instead: with seed 1
    # of `darwin train --scenario s2 --layout-jitter 1.2` as s2.pt this test passed (the serving
    # actor drove round D; docs/notes/2026-12-25-layout-jitter.md), but that seed is 1.17 x the
    # oracle on spread targets and 1 of 4, so it is not the shipped file. The mechanics of a retrain and
    # swap are checked by the test above and by `darwin demo`
    # (tests/test_e2e.py::test_darwin_demo_records_and_says_how_to_open_it).
    # The trigger's retraining is modelled as taking 30 ticks (--retrain-hold-ticks): the robot
    # drives 3 s on the old weights, then on the new ones. The clock waits for the held tick (an RL
    # job of 1,250 env steps takes about a minute on 2 shared cores), hence the long ack timeout.
    run, moved = _run_with_move(
        tmp_path,
        5,
        False,
        steps=900,
        ack_timeout_s=120.0,
        edge_args=("--retrain-steps", "1250", "--retrain-hold-ticks", "30"),
    )
    assert run.result.exit_code == 0, _explain(run)
    assert moved and moved[0].returncode == 0, moved
    s = run.summary
    assert s["edge"]["triggers"] == 1 and s["edge"]["retrains"] >= 1 and s["edge"]["swaps"] >= 1, s["edge"]
    # the trigger's retraining was swapped in because it beat the serving actor in the twin
    edge_log = (tmp_path / "logs" / "edge.log").read_text()
    (kept,) = [line for line in edge_log.splitlines() if "retrain (trigger at tick" in line]
    # the guard compared the RL-trained candidate with the serving policy in twin rollouts (either
    # may win: the shipped policy is RL-trained too)
    assert "actor kept" in kept and "new_rollouts=" in kept, kept
    r0 = s["robots"]["r0"]
    assert r0["reached"] and r0["collisions"] == 0, r0


# (d) ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("k, relay", [(1, None), (2, None), (2, False)])
def test_d_lockstep_processes_reproduce_the_in_process_env_exactly(tmp_path, tiny_policy, k, relay):
    """K = 2 also checks that each robot's sensing sees the other robot where the env has it, once
    through the clock's truth relay (`--truth-relay`, on by default from 2 robots) and once from
    every robot's own truth.

    K = 2 runs on the scenario's own seed: with `--seed N` and extra robots, robot_agent places
    the extra robots from N while the edge, APs, keeper and sink place them from the file's seed
    (reported to the robot owner), so the run would not be one world."""
    import numpy as np

    from edge.env import DarwinParallelEnv, EnvConfig
    from edge.policy import Policy
    from twin.scenario import load_scenario, with_robot_count

    steps = 40
    seed = 5 if k == 1 else load_scenario("s2").seed
    run = live(
        tmp_path,
        scenario="s2",
        robots=k if k > 1 else None,
        policy=str(tiny_policy),
        seed=seed if k == 1 else None,
        steps=steps,
        stop_when_done=False,
        edge_args=("--no-retrain",),
        truth_relay=relay,
    )
    assert run.result.exit_code == 0, _explain(run)
    assert run.summary["lost_ticks"] == {}, run.summary["lost_ticks"]
    if k > 1 and relay is not False:  # relayed
        assert run.summary["clock"]["truth_relay"] == {"partial": 0, "late": 0, "duplicates": 0}
    sc = with_robot_count(load_scenario("s2"), k)
    rids = [r.id for r in sc.robots]
    live_poses = {(t.robot_id, t.h.tick): (t.x_m, t.y_m, t.yaw_rad) for t in run.of("RobotTruth")}
    for rid in rids:
        ticks = sorted(t for r, t in live_poses if r == rid)
        assert ticks == list(range(steps)), (rid, ticks[:5], len(ticks))

    policy = Policy.load(tiny_policy)
    env = DarwinParallelEnv(sc, config=EnvConfig(random_starts=False, random_targets=False), robot_ids=rids)
    obs, info = env.reset(seed=seed, options={"stream_seed": seed})
    env_poses = {(rid, 0): tuple(info[rid]["start"].values()) for rid in rids}
    for _ in range(steps - 1):
        if not env.agents:
            break
        obs, _, _, _, info = env.step({rid: policy.raw(obs[rid]) for rid in env.agents})
        for rid, i in info.items():
            p = i["pose"]
            env_poses[(rid, i["tick"])] = (p["x_m"], p["y_m"], p["yaw_rad"])
    common = sorted(set(env_poses) & set(live_poses))
    assert len(common) >= 10 * k
    for rid in rids:
        start = env_poses[(rid, 0)]
        moved = max(
            abs(env_poses[key][0] - start[0]) + abs(env_poses[key][1] - start[1])
            for key in common
            if key[0] == rid
        )
        assert moved > 0.05, f"{rid} must actually move for the comparison to mean anything"
    mismatches = [
        (key, live_poses[key], env_poses[key]) for key in common if live_poses[key] != env_poses[key]
    ]
    assert not mismatches, (
        f"first mismatch {mismatches[0][0]}: live {mismatches[0][1]} env {mismatches[0][2]}"
    )
    assert np.isfinite(np.array(list(live_poses.values()))).all()


# (e) ------------------------------------------------------------------------------------------


def test_e_a_killed_robot_is_lost_and_the_edge_serves_the_others(tmp_path):
    # The two-lane S1 of test (a); r1 is killed with SIGKILL at tick 6, r0 drives on to its target.
    state: dict = {}

    def on_ready(launcher, ep, run_id):
        state["launcher"] = launcher

    def on_message(m):
        if "killed" not in state and type(m).__name__ == "RobotTruth" and m.h.tick >= 6:
            state["killed"] = m.h.tick
            state["launcher"].children["robot r1"].handle.signal_group(signal.SIGKILL)

    run = live(
        tmp_path,
        scenario=str(_s1_two_lanes(tmp_path)),
        policy="none",
        steps=400,
        cmds=True,
        on_ready=on_ready,
        on_message=on_message,
    )
    assert run.result.exit_code == 0, _explain(run)
    assert any("robot r1 died (killed by SIGKILL)" in line for line in run.lines), _explain(run)
    s = run.summary
    # the lost robot no longer holds the run: it ends when r0, the only robot left, has arrived
    assert s["clock"]["stop_reason"].startswith("all robots reached"), s["clock"]
    assert s["robots"]["r1"]["lost"] and "SIGKILL" in s["robots"]["r1"]["lost_reason"]
    assert [d["id"] for d in s["deaths"]] == ["r1"] and not s["robots"]["r0"]["lost"]
    served = {c.for_tick for c in run.of("Command", "r0")}
    after = {t for t in served if t > state["killed"] + 2}
    assert len(after) >= 50, f"the edge served r0 for only {sorted(after)} after r1 died at {state['killed']}"
    assert s["robots"]["r0"]["reached"] and s["robots"]["r0"]["collisions"] == 0, s["robots"]["r0"]
    assert s["lost_ticks"] == {}  # nobody waited for the dead robot
    assert not [c for c in run.of("Command", "r1") if c.for_tick > state["killed"] + 2]


# SIGTERM ---------------------------------------------------------------------------------------


def _procs_with(needle: str) -> list[int]:
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/cmdline", "rb") as f:
                    if needle.encode() in f.read():
                        pids.append(int(d))
            except OSError:
                pass
    return pids


def test_sigterm_to_darwin_up_stops_every_child_cleanly(tmp_path, children):
    run_id = f"term{os.getpid()}"
    up = children.python(
        "-m", "scenarios.cli", "up", "s2", "--policy", "none", "--no-sink", "--steps", "100000", "--keep-going",
        "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-id", run_id, "--log-dir", str(tmp_path / "logs"),
        "--summary", str(tmp_path / "s.json"), "--run-config", str(tmp_path / f"{run_id}.json"),  # in every argv
    )  # fmt: skip
    children.wait_for_line(up, "children ready", timeout_s=120)
    assert len(_procs_with(run_id)) >= 5  # launcher, keeper, two APs, robot, edge
    up.send_signal(signal.SIGTERM)
    out, err = up.communicate(timeout=60)
    assert up.returncode == 0, err
    assert "interrupted (SIGINT/SIGTERM)" in out
    assert _procs_with(run_id) == [], "children left behind after SIGTERM"
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["clock"]["stop_reason"].startswith("interrupted") and summary["deaths"] == []


def test_darwin_demo_records_and_says_how_to_open_it(tmp_path, children):
    out_dir = tmp_path / "runs"
    demo = children.python("-m", "scenarios.cli", "demo", "--steps", "150", "--out-dir", str(out_dir))
    out, err = demo.communicate(timeout=240)
    # 150 ticks hold the dead zone, the move and its detection; the RL retraining and the final leg
    # (the robot is held until the swap) need longer, so the demo reports its story as incomplete
    # and exits 1 unless a fast machine finished the retraining within the bound.
    for step in ("1. dead zone", "2. shelf D moves", "3. twin detects it"):
        (line,) = [ln for ln in out.splitlines() if ln.strip().startswith(step)]
        assert " ok " in line, out[-2000:] + err[-2000:]
    complete = "the story is incomplete" not in out
    assert demo.returncode == (0 if complete else 1), out[-2000:] + err[-2000:]
    summary = json.loads((out_dir / "demo.json").read_text())
    assert summary["scenario"] == "S2" and summary["clock"]["ticks"] >= 1
    if importlib.util.find_spec("scenarios.rerun_sink") is not None:
        assert (out_dir / "demo.rrd").stat().st_size > 10_000
        assert f"open the recording with:  .venv/bin/rerun {out_dir / 'demo.rrd'}" in out
