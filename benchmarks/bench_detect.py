"""Module 1 and 2 timings per robot frame: detection (laser, camera 1920 columns, fused), tracker, trigger.

The paper reports ~1 ms of detection per frame (Sec. 5.3); our target is <= 0.2 ms for laser plus
camera. The baseline, measured in the same run on the same frames, is a straightforward per-point
Python version of the paper's laser algorithm (Eq. 1 per ray, a distance test per point and wall,
consecutive-gap grouping, min/max per object); the script checks that it finds the same objects
before timing it, and prints the ratio. Frames come from poses along the fig9 trajectory in S2
with the default sensor noise; detection runs as the edge calls it (`params_for(scenario)`).

The machine is shared, so two figures are printed for the fused frame: the best of 3 passes over
all frames (CPU time), and the mean over frames of each frame's fastest of 30 runs (wall time),
which stays close to the idle figure under load. The load average is printed beside them.

`--part paths` times the two implementations of the box merge (`twin.detect.merge`: a Python
sweep and a numpy version, switching at 48 pieces) side by side, on every call that the golden
record's 309 frozen frames (S1-S4 and the warehouse, 0-3 cm noise, as the edge calls Module 1)
make. Per bin of pieces: each call's fastest of 5 with both, and what one alone would cost per
frame; then the fused frame along fig9 (as above) with the switch as shipped or moved to one
side. Both give identical results on every call (checked), so the choice is speed alone. (At
commit e818bd3 it timed the improved box's two face finders too; twin/detect/boxes_improved.py
gives those figures and why one was kept.)

    .venv/bin/python benchmarks/bench_detect.py [--part timings|paths|all] [--frames N] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from machine import print_machine

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scenarios.experiments.fig9 import fig9_trajectory  # noqa: E402
from twin.detect import (  # noqa: E402
    StaticMap,
    detect_camera,
    detect_frame,
    detect_laser,
    grouping,
    merge,
    params_for,
    walls_array,
)
from twin.geometry import scene_segments  # noqa: E402
from twin.scenario import load_scenario  # noqa: E402
from twin.sensors import LASER_MAX_M, PreparedSegments, SensorRig, scan  # noqa: E402
from twin.similarity import Trigger, similarity  # noqa: E402
from twin.twin_instance import RobotFrame, TwinInstance, observe, update  # noqa: E402

PAPER_MS = 1.0  # Sec. 5.3: ~1 ms per frame
TARGET_MS = 0.2  # our goal: a fifth of the paper's figure, so K robots fit one tick


def python_paper_laser(x: float, y: float, yaw: float, ranges: list[float], walls: list[tuple], tol: float):
    """The paper's laser method written plainly: one ray, one point, one wall at a time."""
    pts = []
    for k, r in enumerate(ranges):
        if r >= LASER_MAX_M - 1e-9:
            continue
        a = yaw + math.radians(k)
        px, py = x + r * math.cos(a), y + r * math.sin(a)  # Eq. 1
        on_wall = False
        for x1, y1, x2, y2 in walls:
            ex, ey = x2 - x1, y2 - y1
            ee = ex * ex + ey * ey
            u = 0.0 if ee == 0 else max(0.0, min(1.0, ((px - x1) * ex + (py - y1) * ey) / ee))
            if math.hypot(px - x1 - u * ex, py - y1 - u * ey) < tol:
                on_wall = True
                break
        if not on_wall:
            pts.append((k, px, py))
    groups: list[list[tuple[int, float, float]]] = []
    for p in pts:
        if (
            groups
            and p[0] - groups[-1][-1][0] == 1
            and math.hypot(p[1] - groups[-1][-1][1], p[2] - groups[-1][-1][2]) < 0.12
        ):
            groups[-1].append(p)
        else:
            groups.append([p])
    if len(groups) > 1 and groups[0][0][0] == 0 and groups[-1][-1][0] == 359:
        last = groups.pop()
        groups[0] = last + groups[0]
    out = []
    for g in groups:
        if len(g) < 3:
            continue
        xs, ys = [p[1] for p in g], [p[2] for p in g]
        out.append(((max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2, max(xs) - min(xs), max(ys) - min(ys)))
    return out


def per_call_ms(fn: Callable[[int], object], n: int, repeat: int = 3) -> float:
    """Best of `repeat` passes over n calls, ms of this process's CPU time per call.

    CPU time, not wall time: the machine is shared, and waiting for a core is not detection cost.
    """
    best = math.inf
    for _ in range(repeat):
        t0 = time.process_time()
        for i in range(n):
            fn(i)
        best = min(best, time.process_time() - t0)
    return 1000.0 * best / n


def per_frame_min_ms(fn: Callable[[int], object], n: int, repeat: int = 30) -> float:
    """Mean over the n frames of each frame's fastest of `repeat` calls, ms (wall time).

    Interference from other processes only ever adds time, so each frame's minimum is close to
    its cost on an idle core; a whole pass (per_call_ms) is rarely free of interference.
    """
    best = [math.inf] * n
    for _ in range(repeat):
        for i in range(n):
            t0 = time.perf_counter()
            fn(i)
            best[i] = min(best[i], time.perf_counter() - t0)
    return 1000.0 * sum(best) / n


def fig9_frames(n_frames: int):
    """S2's scene, Module 1's inputs as the edge has them, and n_frames noisy frames along fig9.

    Returns (scene segments, params_for(S2), walls (N, 4), StaticMap, poses, (laser, camera) frames).
    """
    sc = load_scenario("s2")
    params = params_for(sc)  # as the edge calls Module 1
    walls_np = walls_array(sc.map.all_walls())
    segs = PreparedSegments(scene_segments(sc.map.all_walls(), sc.obstacles))
    rig = SensorRig(1920)
    rng = np.random.default_rng(0)
    traj = fig9_trajectory(0.05)
    poses = [traj[int(i * (len(traj) - 1) / max(n_frames - 1, 1))] for i in range(n_frames)]
    frames = [scan(*p, segs, None, rig, laser_noise_m=0.01, camera_noise_m=0.01, rng=rng) for p in poses]
    return segs, params, walls_np, StaticMap(walls_np), poses, frames


def call_min_us(fn: Callable[..., object], args: tuple, repeat: int = 5) -> float:
    """The fastest of `repeat` calls fn(*args), microseconds of wall time."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best


def _record_golden_calls() -> tuple[int, float, list[tuple]]:
    """Run detect_frame on the golden record's frames; the arguments of every merge call.

    Returns (frames, mean fused frame us (each frame's fastest of 5), merge calls).
    """
    from tests.test_detect_golden import frozen_cases

    cases = frozen_cases()
    maps = {}
    for c in cases:
        if c.scenario not in maps:
            sc = load_scenario(c.scenario)
            maps[c.scenario] = (StaticMap(walls_array(sc.map.all_walls())), params_for(sc))

    def frame(c) -> object:
        walls, params = maps[c.scenario]
        kw = {"params": params, "exclude_circles": c.circles, "angles_rad": c.angles_rad}
        return detect_frame(c.x_m, c.y_m, c.yaw_rad, c.laser_m, c.camera_m, walls, **kw)

    frame_us = sum(call_min_us(frame, (c,)) for c in cases) / len(cases)
    merges: list[tuple] = []
    merge_fn = grouping._merge_boxes

    def recorded(*a: object) -> object:
        merges.append(a)
        return merge_fn(*a)

    grouping._merge_boxes = recorded
    try:
        for c in cases:
            frame(c)
    finally:
        grouping._merge_boxes = merge_fn
    return len(cases), frame_us, merges


def _side_by_side(
    title: str,
    calls: list[tuple],
    size_of: Callable[[tuple], int],
    bins: list[tuple[int, int]],
    impls: dict[str, Callable[..., object]],
    shipped: Callable[[int], str],
    n_frames: int,
    frame_us: float,
) -> dict[str, object]:
    """Time every implementation on every call, per bin of sizes; print one row per bin."""
    names = list(impls)
    for a in calls:  # identical results, so keeping one could not change an output
        first = impls[names[0]](*a)
        for nm in names[1:]:
            other = impls[nm](*a)
            assert repr(other) == repr(first), (title, nm, size_of(a))
    us = {nm: [call_min_us(fn, a) for a in calls] for nm, fn in impls.items()}
    print(f"{title}: {len(calls)} calls on {n_frames} frames; us per call, each call's fastest of 5")
    print(f"  {'size':>9} {'calls':>6} " + " ".join(f"{nm:>10}" for nm in names) + "   faster")
    rows = []
    for lo, hi in bins:
        sel = [i for i, a in enumerate(calls) if lo <= size_of(a) <= hi]
        if not sel:
            continue
        mean = {nm: sum(us[nm][i] for i in sel) / len(sel) for nm in names}
        best = min(names, key=lambda nm: mean[nm])
        worst = max(names, key=lambda nm: mean[nm])
        ratio = mean[worst] / mean[best]
        label = f"{lo}-{hi}" if hi != lo else f"{lo}"
        print(
            f"  {label:>9} {len(sel):>6} "
            + " ".join(f"{mean[nm]:10.1f}" for nm in names)
            + f"   {best} {ratio:.1f}x"
        )
        rows.append({"size": label, "calls": len(sel), **{f"{nm}_us": round(mean[nm], 2) for nm in names}})
    total = {nm: sum(v) / n_frames for nm, v in us.items()}
    total["shipped"] = sum(us[shipped(size_of(a))][i] for i, a in enumerate(calls)) / n_frames
    print(
        f"  per frame (mean fused frame {frame_us:.0f} us): "
        + ", ".join(f"{nm} alone {total[nm]:.0f} us" for nm in names)
        + f", shipped switch {total['shipped']:.0f} us"
    )
    return {"rows": rows, "per_frame_us": {k: round(v, 1) for k, v in total.items()}}


def _fused_with_each_switch(n_frames: int) -> dict[str, float]:
    """The fused frame along fig9 (as `timings`), with the merge's switch as shipped or moved to one side.

    Each frame's fastest of 30 runs per variant, the variants interleaved run by run, so that load
    falls on all of them alike. Moving a switch changes no output, only which implementation runs.
    """
    _, params, _, walls, poses, frames = fig9_frames(n_frames)
    # numpy from this many pieces (2 pieces are always one direct test)
    variants = {"shipped": merge._MERGE_NUMPY_MIN, "merge numpy from 3": 3, "merge sweep only": 10**9}
    best = {v: [math.inf] * n_frames for v in variants}
    shipped = variants["shipped"]
    try:
        for _ in range(30):
            for v, merge_min in variants.items():
                merge._MERGE_NUMPY_MIN = merge_min
                for i in range(n_frames):
                    t0 = time.perf_counter()
                    detect_frame(*poses[i], frames[i][0], frames[i][1], walls, params=params)
                    best[v][i] = min(best[v][i], time.perf_counter() - t0)
    finally:
        merge._MERGE_NUMPY_MIN = shipped
    out = {v: 1e6 * sum(b) / n_frames for v, b in best.items()}
    print(f"fused frame along fig9 ({n_frames} frames, 1 cm noise), us, each frame's fastest of 30:")
    print("  " + ", ".join(f"{v} {us:.0f}" for v, us in out.items()))
    return {v: round(us, 1) for v, us in out.items()}


def paths(n_frames: int) -> dict[str, object]:
    """The two implementations of the merge, side by side (module docstring)."""
    n_frames_golden, frame_us, merges = _record_golden_calls()
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"The merge's two implementations, on the golden record's frames; load average {load}")
    out: dict[str, object] = {"frames": n_frames_golden, "frame_fused_us": round(frame_us, 1)}
    out["merge"] = _side_by_side(
        "box merge (twin.detect.merge), size = pieces",
        merges,
        lambda a: len(a[0]),
        [(2, 2), (3, 4), (5, 8), (9, 16), (17, 32), (33, 47), (48, 99), (100, 199), (200, 399), (400, 10**9)],
        {"sweep": merge._merge_boxes_sweep, "numpy": merge._merge_boxes_numpy},
        lambda n: "numpy" if n >= merge._MERGE_NUMPY_MIN else "sweep",
        n_frames_golden,
        frame_us,
    )
    out["fused_fig9_us"] = _fused_with_each_switch(n_frames)
    return out


def main(argv: list[str] | None = None) -> int:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    ap = argparse.ArgumentParser(description="Module 1/2 timings per frame")
    ap.add_argument("--part", choices=("timings", "paths", "all"), default="all")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.frames < 1:
        print("bench_detect: --frames must be >= 1", file=sys.stderr)
        return 2
    result: dict[str, object] = {}
    if args.part in ("timings", "all"):
        result.update(timings(args.frames))
    if args.part in ("paths", "all"):
        result["paths"] = paths(args.frames)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1), encoding="utf-8")
    return 0


def timings(n_frames: int) -> dict[str, float]:
    """Module 1/2 per frame along the fig9 trajectory (module docstring)."""
    segs, params, walls_np, walls, poses, frames = fig9_frames(n_frames)
    laser_lists = [f[0].tolist() for f in frames]
    wall_rows = [tuple(map(float, w)) for w in walls_np]

    # The plain version finds the same objects: every box it returns lies inside one of the
    # vectorised paper method's boxes (it splits a grazing face where the adaptive gap does not).
    for p in poses[:: max(1, len(poses) // 20)]:
        clean = scan(*p, segs, None, SensorRig(1920))[0]
        vec = detect_laser(*p, clean, walls, method="paper")
        for cx, cy, w, h in python_paper_laser(*p, clean.tolist(), wall_rows, 0.05):
            assert any(
                abs(cx - d.cx_m) <= (d.w_m - w) / 2 + 0.02 and abs(cy - d.cy_m) <= (d.h_m - h) / 2 + 0.02
                for d in vec
            ), (p, (cx, cy, w, h), vec)

    n = len(poses)
    res: dict[str, float] = {}
    res["python_paper_laser_ms"] = per_call_ms(
        lambda i: python_paper_laser(*poses[i], laser_lists[i], wall_rows, 0.05), n
    )
    res["laser_paper_ms"] = per_call_ms(
        lambda i: detect_laser(*poses[i], frames[i][0], walls, method="paper", params=params), n
    )
    res["laser_improved_ms"] = per_call_ms(
        lambda i: detect_laser(*poses[i], frames[i][0], walls, params=params), n
    )
    res["camera_paper_1920_ms"] = per_call_ms(
        lambda i: detect_camera(*poses[i], frames[i][1], walls, method="paper", params=params), n
    )
    res["camera_improved_1920_ms"] = per_call_ms(
        lambda i: detect_camera(*poses[i], frames[i][1], walls, params=params), n
    )

    def fused(i: int) -> object:
        return detect_frame(*poses[i], frames[i][0], frames[i][1], walls, params=params)

    res["frame_fused_ms"] = per_call_ms(fused, n)
    res["frame_fused_min_ms"] = per_frame_min_ms(fused, n)

    dets = [fused(i) for i in range(n)]
    state = {"inst": TwinInstance()}

    def track(i: int) -> None:
        state["inst"] = update(state["inst"], dets[i], i)

    res["tracker_update_ms"] = per_call_ms(track, n, repeat=1)
    state["inst"] = TwinInstance()

    def obs(i: int) -> None:
        f = RobotFrame("r0", *poses[i], frames[i][0], frames[i][1])
        state["inst"] = observe(state["inst"], [f], i, walls, detect_params=params)[0]

    res["observe_frame_ms"] = per_call_ms(obs, n, repeat=1)
    conf = state["inst"].confirmed()
    res["similarity_ms"] = per_call_ms(lambda i: similarity(conf, conf), n)
    trig = Trigger()
    res["trigger_update_ms"] = per_call_ms(lambda i: trig.update(state["inst"]), n)

    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(
        f"Module 1/2 timings, S2, {n} frames along the fig9 trajectory (best of 3; CPU ms per frame; "
        f"frame_fused_min: per-frame fastest of 30, wall ms); load average {load}"
    )
    for k, v in res.items():
        print(f"  {k:<28} {v:8.4f} ms")
    ratio = res["python_paper_laser_ms"] / res["laser_paper_ms"]
    print(f"  vectorised paper laser vs per-point Python: {ratio:.1f}x faster")
    fused_ms = min(res["frame_fused_ms"], res["frame_fused_min_ms"])
    print(
        f"  fused laser + camera frame: {fused_ms:.3f} ms = {PAPER_MS / fused_ms:.1f}x "
        f"the paper's ~{PAPER_MS} ms; target <= {TARGET_MS} ms: "
        + ("met" if fused_ms <= TARGET_MS else "NOT met")
    )
    return {**res, "speedup_vs_python": ratio}


if __name__ == "__main__":
    sys.exit(main())
