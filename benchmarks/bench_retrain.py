"""Time to swap of the live retrainer (edge.retrain) on this machine.

    .venv/bin/python benchmarks/bench_retrain.py [--policy scenarios/policies/s2.pt] [--budgets 500 2000]
        [--repeats 1] [--seed 0] [--critics file new]

The `darwin demo` situation, in-process: S2 with shelf D moved to (1.0, 0.6) (the demo's move, as
the twin detects it), r0 where the trigger finds it (about (0.05, 0), heading east) going to
(2, 0). For each budget (env steps of RL in the twin) one job runs on a fresh `Retrainer` the way
the edge runs it (warmed first, one torch thread), and the benchmark prints: the wall time from
submit to a result in `poll()` (time to swap: the edge swaps between the next two ticks), its
phases (env setup, prediction, candidate scoring, RL), env steps, updates, env steps per second,
and the guard's verdict (arrivals of the new and the serving actor from the job's anchors).
`--critics file new` runs each budget twice, fine-tuning from the critic the policy file keeps and
from a new critic (the same file without it): the baseline the file's critic is measured against.
The budget in env steps fixes what a job does; its wall time is what differs between machines
(and with the machine's load, whose average is printed with each row). No timing is asserted anywhere.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DETECTED = (("T1", -1.5, 1.0, 0.56, 0.77), ("T2", 1.0, 0.6, 0.56, 0.77))  # A, and D after the demo's move
AT_TRIGGER = (0.05, 0.0, 0.0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default=None, help="serving policy (default scenarios/policies/s2.pt)")
    p.add_argument("--budgets", type=int, nargs="+", default=[500, 2000], help="env steps per job")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--d-at",
        type=float,
        nargs=2,
        default=(1.0, 0.6),
        metavar=("X", "Y"),
        help="where D is detected (default the demo's (1.0, 0.6); tests/test_e2e.py (c) moves it to (1.0, 0.0), across the path)",
    )
    p.add_argument(
        "--start",
        type=float,
        nargs=3,
        default=AT_TRIGGER,
        metavar=("X", "Y", "YAW"),
        help=f"r0's pose when the trigger fires (default {AT_TRIGGER}; a demo run once had (0.11, 0.29, -0.07))",
    )
    p.add_argument("--no-early-stop", action="store_true", help="always spend the whole budget")
    p.add_argument(
        "--critics",
        nargs="+",
        choices=("file", "new"),
        default=["file"],
        help="fine-tune from the policy file's critic, a new one, or both side by side (default file)",
    )
    p.add_argument("--critic-warmup", type=int, default=None, help="RetrainSettings.critic_warmup_updates")
    p.add_argument("--actor-lr-scale", type=float, default=None, help="RetrainSettings.actor_lr_scale")
    p.add_argument("--attempts", type=int, default=None, help="RetrainSettings.attempts (fresh fine-tunes)")
    p.add_argument(
        "--planner-demos",
        type=int,
        default=None,
        help="RetrainSettings.planner_demos (A* pure-pursuit demonstrations per anchor in the replay buffer)",
    )
    p.add_argument(
        "--own-copies",
        type=int,
        default=None,
        help="RetrainSettings.own_copies (jittered copies of the robot's pose the job scores besides it)",
    )
    p.add_argument(
        "--jitter-own",
        type=int,
        default=0,
        metavar="N",
        help="also drive the handed actor from N copies of r0's pose jittered by up to 5 cm per axis and "
        "0.1 rad, and print how many arrive (a live robot stands a little off the pose the job scored)",
    )
    args = p.parse_args(argv)
    import torch

    from edge.policy import Policy
    from edge.retrain import Retrainer, RetrainJob, RetrainSettings
    from twin.scenario import SHIPPED_DIR, Box, Point2D, Pose2D, load_scenario

    torch.set_num_threads(1)  # as the edge
    policy = Path(args.policy) if args.policy else SHIPPED_DIR / "policies" / "s2.pt"
    if not policy.is_file():
        print(f"bench_retrain: no policy {policy}", file=sys.stderr)
        return 2
    sc = load_scenario("s2")
    detected = (DETECTED[0], ("T2", args.d_at[0], args.d_at[1], *DETECTED[1][3:]))
    layout = tuple(Box(i, x, y, w, h) for i, x, y, w, h in detected)
    over = {"stop_when_perfect": not args.no_early_stop}
    if args.critic_warmup is not None:
        over["critic_warmup_updates"] = args.critic_warmup
    if args.actor_lr_scale is not None:
        over["actor_lr_scale"] = args.actor_lr_scale
    if args.attempts is not None:
        over["attempts"] = args.attempts
    if args.planner_demos is not None:
        over["planner_demos"] = args.planner_demos
    if args.own_copies is not None:
        over["own_copies"] = args.own_copies
    settings = RetrainSettings(**over)
    print(
        f"policy {policy}; S2 with D detected at ({args.d_at[0]}, {args.d_at[1]}); r0 at {tuple(args.start)} -> (2, 0); cpus {os.cpu_count()}"
    )
    print(
        f"{'critic':>6} {'budget':>7} {'swap s':>7} {'setup':>6} {'predict':>7} {'score':>6} {'RL s':>6} "
        f"{'env steps':>9} {'updates':>7} {'steps/s':>7}  guard (new vs serving arrivals)      load"
    )
    tmp = tempfile.TemporaryDirectory()
    files = {"file": policy}
    if "new" in args.critics:  # the same policy without its critic: fine_tune starts a new one
        bare = Policy.load(policy)
        bare.critic = None
        files["new"] = Path(tmp.name) / "no_critic.pt"
        bare.save(files["new"])
    jittered: list[Pose2D] = []
    if args.jitter_own > 0:
        from edge.env import DarwinEnv, EnvConfig
        from edge.retrain_job import _act_fn, guard_score, jittered_poses

        serving = Policy.load(policy)
        twin = DarwinEnv(
            sc,
            layout,
            EnvConfig(
                strategy=serving.strategy,
                state_assoc=serving.state_assoc,
                max_steps=settings.rollout_max_steps,
            ),
            robot_id="r0",
        )
        jittered = jittered_poses(Pose2D(*args.start), args.jitter_own, args.seed)
    for critic, budget, rep in itertools.product(args.critics, args.budgets, range(args.repeats)):
        rt = Retrainer(sc, files[critic], seed=args.seed + rep, settings=settings)
        rt.warm(block=True)  # the live edge warms its retrainer at start
        job = RetrainJob(
            "trigger",
            100 + rep,
            layout,
            budget_steps=budget,
            robot_id="r0",
            start=Pose2D(*args.start),
            target=Point2D(2.0, 0.0),
        )
        t0 = time.perf_counter()
        try:
            rt.submit(job)
            rt.wait_idle(24 * 3600)
            (res,) = rt.poll()
        finally:
            rt.close()
        swap_s = time.perf_counter() - t0
        if not res.ok:
            print(f"{critic:>6} {budget:>7} failed: {res.error}")
            continue
        g = res.guard
        rl_s = g.get("train_s", 0.0)
        used = "file" if g.get("critic_from_policy") else "new"
        print(
            f"{used:>6} {budget:>7} {swap_s:>7.1f} {g.get('setup_s', 0):>6.2f} {g.get('predict_s', 0):>7.2f} "
            f"{g.get('score_s', 0):>6.1f} {rl_s:>6.1f} {res.env_steps:>9} {res.updates:>7} "
            f"{res.env_steps / max(rl_s, 1e-9):>7.0f}  {res.winner} ({g.get('new_arrived', 0):.0f} vs "
            f"{g.get('current_arrived', 0):.0f} of {g.get('new_rollouts', 0):.0f}; "
            f"{g.get('attempts', 1):.0f} attempt(s))"
            f"{'':>12}{os.getloadavg()[0]:.1f}"
        )
        if jittered and res.actor_state is not None:
            handed = Policy.load(policy)
            handed.actor.load_state_dict(res.actor_state)
            j = guard_score(twin.core, _act_fn(handed.actor), "r0", jittered, Point2D(2.0, 0.0), 100 + rep)
            print(
                f"{'':>16}handed actor from {len(jittered)} jittered copies of r0's pose: {j['arrived']:.0f} arrived"
            )
        for r in res.rows:  # each scored candidate: arrivals from the anchors, distance left
            print(
                f"{'':>16}attempt {r.get('attempt', 0)}: candidate at {r['env_steps']} env steps ({r['updates']} updates): "
                f"{r.get('arrived', 0):.0f}/{r.get('rollouts', 0):.0f} arrived "
                f"(own pose: {r.get('own_arrived', 0) * r.get('own_rollouts', 0):.0f} of {r.get('own_rollouts', 0):.0f}), "
                f"{r.get('collided', 0):.0f} collided, {r.get('left_m', 0):.2f} m left"
            )
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
