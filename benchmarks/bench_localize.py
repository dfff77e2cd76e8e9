"""Localization at the edge and Module 2 over long runs, side by side in one run.

    .venv/bin/python benchmarks/bench_localize.py [--robots 4] [--ticks 6000] [--edits 60] [--quick]

Everything runs in process, in lockstep (`tests/inproc_edge.py`: robot cores, AP cores and the
edge core exchanging the messages the processes would), on S2 with the shipped policy, the
scenario's gyro bias (0.0005 rad/s) and wheel noise (1 %), roaming on, no layout edit unless said:

1. localization cost per robot frame: `twin.localize.Localizer.update` replayed on the frames of a
   4-robot run, each frame's fastest of 15 replays (wall time, which stays near the idle figure
   under load), and the edge's own mean (`EdgeCore.times.loc_s`, under whatever load there is);
2. pose error against the truth, p50 / p99, of the corrected pose and of the odometry, over
   `--ticks` ticks (6000 = 10 minutes of sim time);
3. false triggers per hour with and without localization over the same runs (no edit: every
   trigger is false), and the 300-tick `darwin up s2 --robots 4 --lockstep` case with each fix
   turned off in turn (which cause fires how often);
4. an edit campaign: `--edits` random moves (0.2-0.5 m), adds and removes, one every 40 ticks;
   an edit counts as caught when it triggers exactly once, within 5 ticks of the first robot
   whose frame shows it.
Prints figures; asserts nothing. `--quick`: 1200 ticks, 12 edits.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from machine import print_machine

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _run(sc, policy, path, ticks: int, **kw):
    from tests.inproc_edge import InProcessRun

    run = InProcessRun(sc, policy=policy, policy_path=path, **kw)
    t0 = time.perf_counter()
    run.run_ticks(ticks)
    return run, time.perf_counter() - t0


def _pct(errs, which: int, q: float, deg: bool = False) -> float:
    a = np.array([e[which] for e in errs]) if errs else np.zeros(1)
    v = float(np.percentile(a, q))
    return math.degrees(v) if deg else 100.0 * v


def cost_per_frame(sc, policy, path, ticks: int = 200, repeats: int = 15) -> dict[str, float]:
    """Replay the (odometry, laser) frames of a run through fresh localizers, `repeats` times."""
    from tests.inproc_edge import InProcessRun
    from twin.localize import Localizer

    run = InProcessRun(sc, policy=policy, policy_path=path)
    frames: dict[str, list] = {rid: [] for rid in run.rids}
    for _ in range(ticks):
        run.step()
        for up in run.uplinks:
            frames[up.robot_id].append(((up.odom_x_m, up.odom_y_m, up.odom_yaw_rad), up.laser_m()))
    lmap = run.edge.loc_map
    best: dict[tuple[str, int], float] = {}
    for _ in range(repeats):
        for rid, fr in frames.items():
            loc = Localizer(fr[0][0])
            for i, (odom, ranges) in enumerate(fr):
                t0 = time.perf_counter()
                loc.update(odom, ranges, lmap)
                dt = time.perf_counter() - t0
                key = (rid, i)
                best[key] = min(best.get(key, math.inf), dt)
    v = np.array(list(best.values()))
    return {
        "mean_ms": 1e3 * float(v.mean()),
        "p50_ms": 1e3 * float(np.median(v)),
        "p99_ms": 1e3 * float(np.percentile(v, 99)),
    }


def main(argv: list[str] | None = None) -> int:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--ticks", type=int, default=6000)
    ap.add_argument("--edits", type=int, default=60)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        args.ticks, args.edits = 1200, 12

    from edge.policy import Policy
    from edge.service import default_policy_path
    from tests.inproc_edge import edit_campaign
    from twin.scenario import load_scenario, with_robot_count

    sc = with_robot_count(load_scenario("s2"), args.robots)
    path = default_policy_path(sc)
    policy = Policy.load(path)
    hours = args.ticks * sc.dt_s / 3600.0
    print(f"S2, {args.robots} robots, lockstep in process, shipped policy {path.name}, roaming on")

    c = cost_per_frame(sc, policy, path)
    print(
        f"\n1. localization per robot frame (each frame's fastest of 15): mean {c['mean_ms']:.3f} ms, "
        f"p50 {c['p50_ms']:.3f}, p99 {c['p99_ms']:.3f} (goal <= 0.5 ms)"
    )

    print(f"\n2-3. {args.ticks} ticks ({args.ticks * sc.dt_s / 60:.0f} min of sim time), no edit")
    print(
        "| edge | pose error p50 / p99 (cm) | yaw error p50 / p99 (deg) | false triggers | per hour | loc ms/frame (edge) | wall s |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, kw in (("with localization", {}), ("without (odometry pose)", {"localize": False})):
        run, wall = _run(sc, policy, path, args.ticks, **kw)
        errs = run.poses.errors("corrected" if kw == {} else "odom")
        t = run.edge.times
        loc_ms = 1e3 * t.loc_s / t.loc_frames if t.loc_frames else float("nan")
        n = len(run.triggers)
        print(
            f"| {name} | {_pct(errs, 0, 50):.2f} / {_pct(errs, 0, 99):.2f} | "
            f"{_pct(errs, 1, 50, True):.3f} / {_pct(errs, 1, 99, True):.3f} | {n} | {n / hours:.1f} | "
            f"{loc_ms:.3f} | {wall:.0f} |"
        )
        if kw == {}:
            print(f"   statuses: {run.edge.summary()['localization']}")

    print("\n3b. causes: 300 ticks, each fix off in turn (the `darwin up s2 --robots 4 --lockstep` case)")
    print("| localization | stale-robot mask | reference follows in cooldown | triggers |")
    print("|---|---|---|---|")
    for loc, grow, follow in (
        (False, False, False),
        (False, True, True),
        (True, False, True),
        (True, True, False),
        (True, True, True),
    ):
        run, _ = _run(
            sc, policy, path, 300, localize=loc, mask_grow_stale=grow, trigger_follow_in_cooldown=follow
        )
        print(
            f"| {'on' if loc else 'off'} | {'on' if grow else 'off'} | {'on' if follow else 'off'} | {len(run.triggers)} |"
        )

    print(f"\n4. edit campaign: {args.edits} edits, one every 40 ticks")
    for name, kw in (("with localization", {}), ("without", {"localize": False})):
        from tests.inproc_edge import InProcessRun

        run = InProcessRun(sc, policy=policy, policy_path=path, **kw)
        records, early = edit_campaign(run, args.edits, 40, seed=11)
        seen = [r for r in records if r.seen_tick is not None]
        caught = [r for r in seen if r.caught]
        delays = [r.triggers[0] - r.seen_tick for r in caught]
        kinds = {k: sum(r.what.startswith(k) for r in records) for k in ("move", "add", "remove")}
        print(
            f"{name}: {kinds}; seen by a robot {len(seen)}/{len(records)}; caught {len(caught)}/{len(seen)} "
            f"({100.0 * len(caught) / max(len(seen), 1):.1f} %); delay from first seen (ticks) "
            f"{dict(sorted((d, delays.count(d)) for d in set(delays)))}; triggers before any edit {early}"
        )
        for r in seen:
            if not r.caught:
                print(
                    f"   missed: tick {r.tick} {r.what}: seen {r.seen_tick} by {r.seen_by}, triggers {r.triggers}"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
