"""Sensor and world cost: vectorised ray casting vs a per-ray pymunk loop, and robot-steps per second.

Prints, all measured in this run on one core:
1. laser (360 rays) + camera (W columns) by `twin.sensors` vs a per-ray `segment_query_first` loop
   over the same geometry in pymunk (the baseline), and the ratio (target >= 20x);
2. laser alone, camera alone and `World.step` per robot step;
3. robot-steps per second in-process (step + laser + camera + odometry) for 1, 8 and 32 robots on
   the paper floor (s2) and the 50 m x 30 m warehouse with 40 shelves (target >= 5,000 on s2).

Run: `nice .venv/bin/python benchmarks/bench_sensors.py [--quick]`.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
import pymunk
from machine import print_machine

from twin.geometry import circle_hits_box
from twin.odometry import Odometry
from twin.scenario import Pose2D, load_scenario
from twin.sensors import LASER_RAYS, SensorRig
from twin.world import World

# CPU time of this process, not wall time: the machine is shared, and "per core" is what the
# targets mean. Best of several repeats, least disturbed by neighbours (cache, frequency).
_clock = time.process_time


def _best_us(fn, repeat: int, number: int) -> float:
    """Best of `repeat` means over `number` calls, in CPU microseconds."""
    best = math.inf
    for _ in range(repeat):
        t0 = _clock()
        for _ in range(number):
            fn()
        best = min(best, (_clock() - t0) / number)
    return best * 1e6


def _pymunk_space(sc) -> pymunk.Space:
    space = pymunk.Space()
    for w in sc.map.all_walls():
        space.add(pymunk.Segment(space.static_body, (w.x1_m, w.y1_m), (w.x2_m, w.y2_m), 0.0))
    for b in sc.obstacles:
        verts = [
            (b.x_min_m, b.y_min_m),
            (b.x_max_m, b.y_min_m),
            (b.x_max_m, b.y_max_m),
            (b.x_min_m, b.y_max_m),
        ]
        space.add(pymunk.Poly(space.static_body, verts))
    return space


def per_ray_loop(space: pymunk.Space, x: float, y: float, yaw: float, rig: SensorRig) -> None:
    """The baseline: one segment_query_first per laser ray and per camera column."""
    flt = pymunk.ShapeFilter()
    for k in range(LASER_RAYS):
        a = yaw + math.radians(k)
        space.segment_query_first((x, y), (x + 3.5 * math.cos(a), y + 3.5 * math.sin(a)), 0.0, flt)
    c, s = math.cos(yaw), math.sin(yaw)
    for tan in rig.tangents:
        end = (x + 100.0 * (c - s * tan), y + 100.0 * (s + c * tan))
        space.segment_query_first((x, y), end, 0.0, flt)


def robot_steps_per_s(sc, k: int, steps: int) -> float:
    world = World(sc)
    odo = {}
    for i, start in enumerate(free_starts(sc, k)):
        world.add_robot(f"r{i}", start)
        odo[f"r{i}"] = Odometry(sc.robot_model, start)
    rng = np.random.default_rng(0)
    # Small circles (radius lv/av = 5 cm) keep every robot moving without touching a neighbour, a
    # wall or a shelf, so every step pays for motion, contact checks and full sensing.
    cmds = {rid: (0.05, 1.0) for rid in world.robot_ids()}
    t0 = _clock()
    for _ in range(steps):
        res = world.step(cmds, sc.dt_s)
        for rid, r in res.items():
            world.sense(rid, rng)
            odo[rid].update(r.pose, sc.dt_s, rng)
    rate = steps * k / (_clock() - t0)
    hit = [rid for rid in world.robot_ids() if world.robot_collided(rid)]
    if hit:
        raise SystemExit(f"{sc.name} K={k}: robots {hit} collided; the benchmark layout is wrong")
    return rate


def sensor_case(name: str, rep: int) -> None:
    sc = load_scenario(name)
    spec = sc.robots[0]
    x, y, yaw = spec.start.x_m, spec.start.y_m, spec.start.yaw_rad
    rig = SensorRig(sc.robot_model.camera_columns)
    space = _pymunk_space(sc)
    world = World(sc)
    world.add_robot(spec.id, spec.start, spec.target)
    rng = np.random.default_rng(0)
    loop_us = _best_us(lambda: per_ray_loop(space, x, y, yaw, rig), rep, 3)
    vec_us = _best_us(lambda: world.sense(spec.id, rng), rep, 50)
    laser_us = _best_us(lambda: world.laser(spec.id, rng), rep, 100)
    cam_us = _best_us(lambda: world.camera(spec.id, rng), rep, 50)
    step_us = _best_us(lambda: world.step({spec.id: (0.0, 0.5)}, sc.dt_s), rep, 200)
    rays = LASER_RAYS + rig.columns
    print(
        f"{name:9s} {rays} rays: per-ray loop {loop_us:9.1f} us | vectorised {vec_us:7.1f} us | "
        f"ratio {loop_us / vec_us:5.1f}x (target >= 20x)"
    )
    print(
        f"{'':9s} laser alone {laser_us:6.1f} us, camera alone {cam_us:6.1f} us, "
        f"World.step (1 robot, turning) {step_us:6.1f} us"
    )


def free_starts(sc, k: int, spacing_m: float = 0.4, clearance_m: float = 0.25) -> list[Pose2D]:
    """k start poses on a grid of free floor (the paper floor is too small for
    with_robot_count's spacing at K = 32)."""
    m = sc.map
    out = []
    for y in np.arange(m.y_min_m + clearance_m + 0.1, m.y_max_m - clearance_m, spacing_m):
        for x in np.arange(m.x_min_m + clearance_m + 0.1, m.x_max_m - clearance_m, spacing_m):
            if any(circle_hits_box(float(x), float(y), clearance_m, b) for b in sc.obstacles):
                continue
            out.append(Pose2D(float(x), float(y), float(len(out))))
    if len(out) < k:
        raise SystemExit(f"{sc.name}: only {len(out)} free grid cells for {k} robots")
    return out[:k]


def main(argv: list[str] | None = None) -> int:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (smoke run)")
    args = ap.parse_args(argv)
    rep = 2 if args.quick else 5
    print(
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; times are CPU time of this process"
    )

    print("== 1. laser + camera per robot: vectorised vs per-ray pymunk segment_query_first ==")
    for name in ("s2", "warehouse"):
        sensor_case(name, rep)

    print("== 2. robot-steps per CPU second in-process (step + laser + camera + odometry), one core ==")
    steps = 60 if args.quick else 200
    for name in ("s2", "warehouse"):
        sc = load_scenario(name)
        for k in (1, 8, 32):
            n = max(5, steps // max(1, k // 4))
            rate = robot_steps_per_s(sc, k, n)
            note = f"  ({rate / 5000:.2f}x the 5,000 target)" if name == "s2" else ""
            print(f"{name:9s} K={k:2d}: {rate:8.0f} robot-steps/s{note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
