"""Env throughput without learning: robot-steps per second on one core (target >= 5,000, with a
margin: >= 5,500 on an idle machine).

    .venv/bin/python benchmarks/bench_env.py [--scenario s2] [--steps 5000] [--robots 1] [--repeats 3]

Random actions; trials restart when they end. Prints figures, asserts nothing. The baseline,
measured in the same run and alternated with the env run (`--repeats` times each, best and median
reported, with the load average: the machine is shared), is the twin alone doing the same work on
the same trajectories: World.step with the commands the env sent, World.sense and the SNR replay
for every robot-step, after the same resets. The ratio env / twin therefore shows what the env adds
(state, reward, link rules, odometry, safety stop, info) independently of how loaded the machine is.

On a loaded machine whole-run times swing by 2x; the "chunk-min" line is steadier: both runs are
timed in chunks of CHUNK ticks (the same ticks in both), and each chunk's fastest repeat is kept,
which drops the time lost to other processes (a best-case figure, close to an idle machine's).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
from machine import print_machine

CHUNK = 10  # ticks per timed chunk (~2 ms: short enough that most chunks run unpreempted)


def main() -> None:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="s2")
    p.add_argument("--steps", type=int, default=5000, help="robot-steps to time")
    p.add_argument("--robots", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5, help="env and twin runs, alternated")
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    from edge.env import DarwinParallelEnv, EnvConfig
    from twin.scenario import load_scenario, with_robot_count

    sc = with_robot_count(load_scenario(args.scenario), args.robots)
    ids = [r.id for r in sc.robots]
    t0 = time.perf_counter()
    env = DarwinParallelEnv(sc, config=EnvConfig(), robot_ids=ids)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    env.reset(seed=0)
    reset_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (args.steps + 16, env.act_dim)).astype(np.float32)
    world, radio = env.world, env.radio

    # what the twin did in the env run: ("reset", {rid: (start pose, target)}) or ("step", commands)
    log: list[tuple[str, dict]] = []
    world_step = world.step

    def logged_step(commands, dt_s):
        log.append(("step", commands))
        return world_step(commands, dt_s)

    def log_reset() -> None:
        log.append(("reset", {rid: (world.robot_pose(rid), world.robot_target(rid)) for rid in ids}))

    pc = time.perf_counter

    def run_env(chunks: list[float]) -> tuple[float, int, int]:
        log.clear()
        world.step = logged_step  # one list append per tick: ~0.1% of a step
        env.reset(seed=0)
        log_reset()
        n = resets = ticks = 0
        t0 = tc = pc()
        while n < args.steps:
            if not env.agents:
                env.reset()
                log_reset()
                resets += 1
            acts = {rid: actions[n + i] for i, rid in enumerate(env.agents)}
            env.step(acts)
            n += len(acts)
            ticks += 1
            if ticks % CHUNK == 0:
                chunks.append(pc() - tc)
                tc = pc()
        dt = pc() - t0
        del world.step
        return dt, n, resets

    def run_twin(chunks: list[float]) -> tuple[float, int]:
        srng, rrng = np.random.default_rng(2), np.random.default_rng(3)
        m = ticks = 0
        t1 = tc = pc()
        for kind, v in log:
            if kind == "reset":
                for rid, (pose, target) in v.items():
                    world.remove_robot(rid)
                    world.add_robot(rid, pose, target=target)
                continue
            res = world.step(v, env.dt_s)
            for rid in v:
                world.sense(rid, srng)
                pose = res[rid].pose
                radio.snr_db(pose.x_m, pose.y_m, rrng)
            m += len(v)
            ticks += 1
            if ticks % CHUNK == 0:
                chunks.append(pc() - tc)
                tc = pc()
        return pc() - t1, m

    env_us, twin_us = [], []
    env_chunks: list[list[float]] = []
    twin_chunks: list[list[float]] = []
    loads = []
    for _ in range(args.repeats):
        loads.append(os.getloadavg()[0])
        env_chunks.append([])
        dt, n, resets = run_env(env_chunks[-1])
        env_us.append(dt / n * 1e6)
        twin_chunks.append([])
        base_dt, m = run_twin(twin_chunks[-1])
        twin_us.append(base_dt / m * 1e6)
    # each chunk's fastest repeat (the chunks hold the same ticks in every repeat and in both runs)
    n_chunks = min(len(c) for c in env_chunks + twin_chunks)
    env_min = sum(min(c[i] for c in env_chunks) for i in range(n_chunks))
    twin_min = sum(min(c[i] for c in twin_chunks) for i in range(n_chunks))
    chunk_steps = n_chunks * CHUNK * args.robots
    ratios = [e / t for e, t in zip(env_us, twin_us, strict=True)]
    med_env, med_twin = statistics.median(env_us), statistics.median(twin_us)
    print(
        f"scenario {sc.name}, {args.robots} robot(s), camera {world.camera_columns} columns: "
        f"build {build_s * 1e3:.1f} ms, reset {reset_s * 1e3:.2f} ms; "
        f"load average {min(loads):.2f}-{max(loads):.2f} (2 cores shared: compare ratios)"
    )
    print(
        f"env:      {n} robot-steps x {args.repeats} (incl. {resets} resets): "
        f"{1e6 / med_env:,.0f} robot-steps/s median, {1e6 / min(env_us):,.0f} best "
        f"({med_env:.0f} us per robot-step median; target >= 5,000/s, 5,500 idle)"
    )
    print(
        f"baseline: twin alone on the env's trajectories (World.step + World.sense + SNR replay): "
        f"{1e6 / med_twin:,.0f} robot-steps/s median ({med_twin:.0f} us); env / twin cost ratio "
        f"{statistics.median(ratios):.2f} median, {min(ratios):.2f} best; env adds "
        f"{med_env - med_twin:.0f} us per robot-step"
    )
    print(
        f"chunk-min ({n_chunks} chunks of {CHUNK} ticks, fastest of {args.repeats}): env "
        f"{chunk_steps / env_min:,.0f} robot-steps/s ({env_min / chunk_steps * 1e6:.0f} us), twin "
        f"{chunk_steps / twin_min:,.0f} ({twin_min / chunk_steps * 1e6:.0f} us); env / twin {env_min / twin_min:.2f}, "
        f"env adds {(env_min - twin_min) / chunk_steps * 1e6:.0f} us per robot-step"
    )


if __name__ == "__main__":
    main()
