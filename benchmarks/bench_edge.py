"""Edge processing time per frame, split by stage (gate, Module 1, Module 2, Module 3), for K robots.

    .venv/bin/python benchmarks/bench_edge.py [--scenario warehouse] [--robots 1 4 16] [--ticks 60]
                                              [--policy CKPT]

Runs `edge.service.EdgeCore` in-process (no zenoh: the transport is benchmarked elsewhere) on
frames rendered by `twin.world` for K robots of the scenario (`with_robot_count`; the default is
the 50 m x 30 m warehouse with 40 shelves and 8 APs, because 16 robots do not fit on S2's 5 x 3 m
floor), noisy sensors as the robots send them, every link usable. The policy is `--policy`, else
the shipped policy when it fits the scenario's AP count, else an untrained actor of the paper's size
(3 x 500, Sec. 5.2): the inference cost is the same. Robots stand still (the frames repeat their poses), so the twin is
static and Module 2 never fires: these are steady-state figures, without retraining.

Baselines measured in the same run: the control period (dt = 0.1 s, the budget of one tick at
10 Hz), and decoding the K uplink frames (`proto.codec.decode`, work the edge cannot avoid).

Second table: the edge's D_t slice alone, `twin.twin_instance.update` then Module 2
(`Trigger.step` on the confirmed tracks), on K robots walking from their starts toward their
targets (noisy float32 frames, detections made once beforehand), the code as it is against
`update` as it was before free-space evidence was limited to undetected tracks within view range
(loaded from git at BEFORE_COMMIT), run alternately
tick by tick in the same process; both D_t sequences are compared float for float. During this slice a frame
that arrives waits (docs/architecture.md, step 4).
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import print_machine

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def policy_path(arg: str | None, sc, tmp: Path) -> tuple[Path, str]:
    from edge.env import DarwinEnv
    from edge.service import default_policy_path
    from edge.training import untrained_policy

    if arg:
        return Path(arg), arg
    from edge.policy import Policy

    shipped = default_policy_path(sc)
    if shipped is not None and Policy.load(shipped).n_aps == len(sc.aps):
        return shipped, str(shipped)
    env = DarwinEnv(sc)
    path = tmp / "untrained.pt"
    untrained_policy(env, seed=0).save(path)
    return path, "untrained 3 x 500 actor (same inference cost)"


def bench(
    sc_name: str, k: int, ticks: int, policy_arg: str | None, tmp: Path, batch: bool = False
) -> dict[str, float]:
    from edge.policy import Policy
    from edge.service import EdgeCore, EdgeSettings
    from proto.codec import decode, encode
    from proto.messages import Uplink
    from scenarios.experiments.fig12 import world_frames
    from twin.scenario import load_scenario, with_robot_count

    sc = with_robot_count(load_scenario(sc_name), k)
    path, label = policy_path(policy_arg, sc, tmp)
    policy = Policy.load(path)
    settings = EdgeSettings(
        run="bench", scenario=sc, strategy="best", policy_path=path, retrain=False, batch_inference=batch
    )
    core = EdgeCore(settings, policy=policy, boot=1)
    frames = world_frames(sc, "bench", ticks)
    warm = min(5, ticks // 4)
    decode_s = 0.0
    tick_s = 0.0
    cpu_s = 0.0
    for i, (ups, links) in enumerate(frames):
        if i == warm:  # reset the stage clocks after the warm-up ticks
            core.times.__init__()
            decode_s = tick_s = cpu_s = 0.0
        blobs = [encode(u) for u in ups]
        t0 = time.perf_counter()
        decoded = [decode(Uplink, b) for b in blobs]
        decode_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        c0 = time.thread_time()
        for u in decoded:
            core.on_uplink(u)
        for lb in links:
            core.on_links(lb)
        core.process_tick(i)
        tick_s += time.perf_counter() - t0
        cpu_s += time.thread_time() - c0
    t = core.times
    n = max(t.frames, 1)
    return {
        "policy": label,
        "ticks": t.ticks,
        "frames": t.frames,
        "gate_us": 1e6 * t.gate_s / n,
        "m1_us": 1e6 * t.m1_s / n,
        "loc_us": 1e6 * t.loc_s / max(t.loc_frames, 1),  # localization, before Module 1
        "m2_us": 1e6 * t.m2_s / n,
        "m3_us": 1e6 * t.m3_s / n,
        "frame_us": 1e6 * tick_s / n,
        "frame_cpu_us": 1e6 * cpu_s / n,
        "tick_ms": 1e3 * tick_s / max(t.ticks, 1),
        "decode_us": 1e6 * decode_s / n,
        "obstacles": len(core.instance.confirmed()),
    }


# ---------------------------------------------------------------------------------------------
# The D_t update before that change, to measure against: a slab test of every track against every
# laser view, however far, and one small IoU call per pair of new detections. It is the module
# as committed at BEFORE_COMMIT, loaded from git (the exact old code, not a copy to keep in step).

BEFORE_COMMIT = "84fae42"


def load_module_at(commit: str, path: str, name: str):
    """The module `path` as it was at `commit` (None, with the reason, if git cannot give it)."""
    import subprocess
    import types

    repo = Path(__file__).resolve().parent.parent
    try:
        src = subprocess.run(
            ["git", "-C", str(repo), "show", f"{commit}:{path}"], capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        return None, f"git show {commit}:{path} failed: {getattr(exc, 'stderr', '') or exc}"
    module = types.ModuleType(name)
    module.__file__ = f"{commit}:{path}"
    sys.modules[name] = module  # dataclasses look their module up while the class is built
    exec(compile(src, module.__file__, "exec"), module.__dict__)  # noqa: S102 - our own history
    return module, ""


def walking_detections(sc_name: str, k: int, ticks: int) -> list[tuple[list, list]]:
    """Per tick: every robot's detections (as the edge makes them) and laser views, K robots
    walking 0.05 m a tick from their starts toward their targets, turning 0.05 rad a tick."""
    from twin import twin_instance as tm
    from twin.detect import StaticMap, detect_frame, params_for, walls_array
    from twin.geometry import scene_segments
    from twin.scenario import load_scenario, with_robot_count
    from twin.sensors import PreparedSegments, SensorRig, scan

    sc = with_robot_count(load_scenario(sc_name), k)
    segs = PreparedSegments(scene_segments(sc.map.all_walls(), sc.obstacles))
    rig = SensorRig(sc.robot_model.camera_columns)
    walls, dparams = StaticMap(walls_array(sc.map.all_walls())), params_for(sc)
    rng = np.random.default_rng(0)
    out = []
    for tick in range(ticks):
        poses = []
        for r in sc.robots:
            frac = min(
                1.0, 0.05 * tick / max(1e-9, np.hypot(r.target.x_m - r.start.x_m, r.target.y_m - r.start.y_m))
            )
            poses.append((r.start.x_m + frac * (r.target.x_m - r.start.x_m),
                          r.start.y_m + frac * (r.target.y_m - r.start.y_m), r.start.yaw_rad + 0.05 * tick))  # fmt: skip
        circles = np.array([(x, y, 0.105) for x, y, _ in poses])
        dets, views = [], []
        for i, pose in enumerate(poses):
            others = np.delete(circles, i, axis=0)
            laser, cam = scan(*pose, segs, others, rig, laser_noise_m=0.01, camera_noise_m=0.01, rng=rng)
            laser, cam = (a.astype(np.float32).astype(np.float64) for a in (laser, cam))  # the wire's f32
            dets.extend(detect_frame(*pose, laser, cam, walls, params=dparams, exclude_circles=others))
            views.append(tm.LaserView(*pose, laser))
        out.append((dets, views))
    return out


def _as_rows(inst) -> list[tuple]:
    """Every field of every track, floats as float.hex with their type (np.float64 or float)."""
    rows = [(inst.tick, inst.next_id)]
    for t in inst.tracks:
        rows.append(
            tuple(v.hex() + type(v).__name__ if isinstance(v, float) else v for v in vars(t).values())
        )
    return rows


def bench_twin_slice(sc_name: str, k: int, ticks: int) -> dict[str, float]:
    """The D_t slice (update + Module 2), the code now and the module at BEFORE_COMMIT, alternately."""
    from twin import twin_instance as tm
    from twin.similarity import Trigger

    old, why = load_module_at(BEFORE_COMMIT, "twin/twin_instance.py", "twin_instance_before")
    if old is None:
        return {"skipped": why}
    inputs = walking_detections(sc_name, k, ticks)
    state = {"now": (tm.TwinInstance(), Trigger()), "before": (old.TwinInstance(), Trigger())}
    fns = {"now": tm.update, "before": old.update}
    spent = {"now": [], "before": []}
    identical = True
    for tick, (dets, views) in enumerate(inputs):
        order = ("now", "before") if tick % 2 else ("before", "now")
        for name in order:
            inst, trig = state[name]
            t0 = time.perf_counter()
            inst = fns[name](inst, dets, tick, views=views)
            trig.step(tick, inst.confirmed())
            spent[name].append(time.perf_counter() - t0)
            state[name] = (inst, trig)
        identical &= _as_rows(state["now"][0]) == _as_rows(state["before"][0])
    warm = min(5, ticks // 4)
    res = {f"{n}_ms": 1e3 * float(np.median(v[warm:])) for n, v in spent.items()}
    res.update({f"{n}_tick0_ms": 1e3 * v[0] for n, v in spent.items()})
    res.update({f"{n}_max_ms": 1e3 * max(v[warm:]) for n, v in spent.items()})
    res["identical"] = identical
    res["tracks"] = len(state["now"][0].tracks)
    res["dets"] = float(np.mean([len(d) for d, _ in inputs]))
    return res


def main() -> None:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="warehouse")
    p.add_argument("--robots", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--ticks", type=int, default=60)
    p.add_argument("--policy")
    p.add_argument("--batch", action="store_true", help="one batched actor pass per tick (--batch-inference)")
    p.add_argument("--twin-ticks", type=int, default=40, help="ticks of the D_t slice table (0: skip it)")
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    dt_ms = 100.0
    with tempfile.TemporaryDirectory() as tmp:
        # a throwaway run first: the first torch and numpy calls of a process are slow
        bench(args.scenario, 1, 10, args.policy, Path(tmp), args.batch)
        rows = [bench(args.scenario, k, args.ticks, args.policy, Path(tmp), args.batch) for k in args.robots]
    mode = "one batched actor pass per tick" if args.batch else "one actor pass per robot"
    print(
        f"edge stages per frame, scenario {args.scenario}, policy: {rows[0]['policy']}, 1 torch thread, {mode}"
    )
    print(
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (wall times grow with load; cpu = thread CPU time)"
    )
    head = f"{'K':>3} {'gate':>8} {'loc':>8} {'M1':>8} {'M2':>8} {'M3':>8} {'frame':>8} {'decode':>8} {'cpu':>8} {'tick':>9} {'tick/dt':>8}"
    print(head)
    print(f"{'':>3} {'us':>8} {'us':>8} {'us':>8} {'us':>8} {'us':>8} {'us':>8} {'us':>8} {'ms':>9} {'':>8}")
    for k, r in zip(args.robots, rows, strict=True):
        print(
            f"{k:>3} {r['gate_us']:8.1f} {r['loc_us']:8.1f} {r['m1_us']:8.1f} {r['m2_us']:8.1f} {r['m3_us']:8.1f} "
            f"{r['frame_us']:8.1f} {r['decode_us']:8.1f} {r['frame_cpu_us']:8.1f} {r['tick_ms']:9.3f} {r['tick_ms'] / dt_ms:8.4f}"
        )
    base = rows[0]
    print("ratios (same run):")
    for k, r in zip(args.robots, rows, strict=True):
        print(
            f"  K={k:<3} frame time / K=1 frame time = {r['frame_us'] / base['frame_us']:.2f}; "
            f"edge work / codec decode = {r['frame_us'] / max(r['decode_us'], 1e-9):.1f}x; "
            f"one tick uses {100 * r['tick_ms'] / dt_ms:.2f} % of the 100 ms control period; "
            f"{r['obstacles']} obstacles in the twin"
        )
    print(
        "stages: gate = edge.gate; M1 = twin.detect.detect_frame + twin_instance.update; "
        "M2 = similarity + trigger + events; M3 = array decode + build_state + actor + strategy + "
        "safety stop + commands. Uplink-to-command work is gate + M3: the twin (M1, M2) runs after the ack"
    )
    if args.twin_ticks > 0:
        print(
            f"\nD_t slice (twin_instance.update + Trigger.step), robots walking, {args.twin_ticks} ticks; "
            f"now vs update at {BEFORE_COMMIT}, alternating in this run; load {os.getloadavg()[0]:.1f}"
        )
        print(
            f"{'K':>3} {'dets':>6} {'tracks':>6} {'before':>9} {'now':>9} {'ratio':>7} {'tick0 b/n':>13} {'max b/n':>13} identical"
        )
        print(f"{'':>3} {'/tick':>6} {'':>6} {'ms':>9} {'ms':>9} {'':>7} {'ms':>13} {'ms':>13}")
        for k in args.robots:
            r = bench_twin_slice(args.scenario, k, args.twin_ticks)
            if "skipped" in r:
                print(f"  skipped: {r['skipped']}")
                break
            print(
                f"{k:>3} {r['dets']:6.1f} {r['tracks']:>6} {r['before_ms']:9.3f} {r['now_ms']:9.3f} "
                f"{r['before_ms'] / max(r['now_ms'], 1e-9):6.1f}x {r['before_tick0_ms']:6.2f}/{r['now_tick0_ms']:<6.2f} "
                f"{r['before_max_ms']:6.2f}/{r['now_max_ms']:<6.2f} {'yes' if r['identical'] else 'NO'}"
            )
        print("  (median per tick after the first 5; tick 0 apart: it starts every track)")


if __name__ == "__main__":
    main()
