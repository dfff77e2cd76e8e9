"""`darwin train`: train a DDPG policy (Module 3) in the in-process twin of a scenario.

    darwin train --scenario s2 --strategy best --trials 100 --seed 0 --out runs/s2.pt

Writes the full, resumable checkpoint to --out (atomically, every 10 trials and at the end), a
per-trial log next to it (`<out>.log.csv`) and, with --policy-out, the actor-only file the edge
loads. Bad input prints one line naming the cause and exits 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from scenarios.experiments.common import ArgError, check_range, fail, versions


def add_env_args(p: argparse.ArgumentParser, strategy_default: str) -> None:
    """The environment flags `darwin train` and `darwin eval` share (edge.env.EnvConfig)."""
    p.add_argument(
        "--strategy",
        choices=["closest", "best", "learned"],
        default=None,
        help=f"AP strategy (default: {strategy_default})",
    )
    p.add_argument(
        "--initial-ap",
        choices=["closest", "best"],
        default="best",
        help="association at the start: best (the strongest AP, as the live robot's radio) or closest",
    )
    p.add_argument(
        "--assoc-control",
        choices=["robot", "edge"],
        default="robot",
        help="who switches the AP: robot (via delivered commands, the live system) or edge (network-side)",
    )
    p.add_argument("--omega", type=float, default=None, help="network weight omega, Eq. 6 (0..100)")
    p.add_argument("--kappa", type=float, default=None, help="handover weight kappa, Eq. 10 (0..100)")
    p.add_argument("--outage-db", type=float, default=None, help="outage threshold lambda in dB (-50..100)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="darwin train", description="train a DDPG policy in the twin")
    p.add_argument("--scenario", required=True, help="scenario file or shipped name (s1..s4)")
    add_env_args(p, strategy_default="the scenario's")
    p.add_argument(
        "--trials",
        type=int,
        default=100,
        help="DDPG training trials (Sec. 5.2: 100; 0 with --demos: BC only)",
    )
    p.add_argument("--max-steps", type=int, default=None, help="step limit per trial (default scenario's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="checkpoint path (written atomically)")
    p.add_argument("--policy-out", default=None, help="also write the actor-only policy file here")
    p.add_argument("--resume", action="store_true", help="continue from --out if it exists")
    p.add_argument("--init", default=None, help="start from these weights (fine-tuning)")
    p.add_argument("--learning-starts", type=int, default=None, help="random warm-up steps")
    p.add_argument("--update-every", type=int, default=None, help="env steps per gradient update (1)")
    p.add_argument(
        "--update-dtype",
        choices=["auto", "float32", "bfloat16"],
        default=None,
        help="matmul precision of the DDPG update (auto: bfloat16 where the CPU has AMX-BF16; acting is fp32)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (1; 2 helps an idle 2-core machine only: a busy one stalls at every barrier)",
    )
    p.add_argument(
        "--demos",
        type=int,
        default=0,
        help="warm-start with this many A* + pure-pursuit demonstration trials (behaviour cloning)",
    )
    p.add_argument("--bc-steps", type=int, default=2000, help="behaviour-cloning minibatches after --demos")
    p.add_argument("--critic-warmup", type=int, default=1000, help="critic-only updates after --demos")
    p.add_argument(
        "--bc-weight",
        type=float,
        default=None,
        help="BC term of the actor loss with --demos (0 = plain DDPG)",
    )
    p.add_argument("--noise", type=float, default=None, help="exploration noise sigma in action units (0.2)")
    p.add_argument("--reward-scale", type=float, default=None, help="critic reward scale (1.0)")
    p.add_argument("--log", default=None, help="training log (.csv or .jsonl; default <out>.log.csv)")
    p.add_argument(
        "--snapshots", default=None, help="keep an actor-only policy here every --checkpoint-every trials"
    )
    p.add_argument("--checkpoint-every", type=int, default=10, help="trials between checkpoints")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> dict[str, Any]:
    check_range("--omega", args.omega, 0.0, 100.0)
    check_range("--kappa", args.kappa, 0.0, 100.0)
    check_range("--outage-db", args.outage_db, -50.0, 100.0)
    check_range("--trials", args.trials, 0, 1_000_000)
    if args.trials == 0 and not args.demos:
        raise ArgError("--trials 0 trains nothing; give --demos N (behaviour cloning only) or --trials >= 1")
    check_range("--seed", args.seed, 0, 2**63 - 1)
    check_range("--max-steps", args.max_steps, 1, 10_000_000)
    check_range("--learning-starts", args.learning_starts, 0, 10_000_000)
    check_range("--checkpoint-every", args.checkpoint_every, 1, 1_000_000)
    check_range("--update-every", args.update_every, 1, 1000)
    check_range("--threads", args.threads, 1, 256)
    check_range("--reward-scale", args.reward_scale, 1e-6, 1e6)
    check_range("--demos", args.demos, 0, 100_000)
    check_range("--bc-weight", args.bc_weight, 0.0, 1e6)
    check_range("--noise", args.noise, 0.0, 2.0)
    check_range("--bc-steps", args.bc_steps, 0, 10_000_000)
    check_range("--critic-warmup", args.critic_warmup, 0, 10_000_000)

    from twin.scenario import load_scenario

    scenario = load_scenario(args.scenario)

    from edge.ddpg import DdpgAgent
    from edge.training import make_env, new_agent, policy_meta, set_torch_threads, train_trials

    set_torch_threads(args.threads)
    env = make_env(
        scenario,
        strategy=args.strategy,
        omega=args.omega,
        kappa=args.kappa,
        outage_db=args.outage_db,
        max_steps=args.max_steps,
        initial_ap=args.initial_ap,
        assoc_control=args.assoc_control,
    )
    out = Path(args.out)
    overrides: dict[str, Any] = {}
    if args.learning_starts is not None:
        overrides["learning_starts"] = args.learning_starts
    if args.update_every is not None:
        overrides["update_every"] = args.update_every
    if args.update_dtype is not None:
        overrides["update_dtype"] = args.update_dtype
    if args.reward_scale is not None:
        overrides["reward_scale"] = args.reward_scale
    if args.bc_weight is not None:
        overrides["bc_weight"] = args.bc_weight
    if args.noise is not None:
        overrides["exploration_noise"] = args.noise
    if args.resume and out.is_file():
        agent = DdpgAgent.load(out, **overrides)
    elif args.init:
        agent = DdpgAgent.load(args.init, seed=args.seed, **overrides)
    else:
        agent = new_agent(env, args.seed, **overrides)
    if agent.config.obs_dim != env.observation_space.shape[0]:
        raise ArgError(
            f"checkpoint state size {agent.config.obs_dim} does not fit this scenario "
            f"({env.observation_space.shape[0]})"
        )
    meta = {
        **policy_meta(env),
        "command": "darwin train " + " ".join(sys.argv[2:] if len(sys.argv) > 2 else []),
        "seed": args.seed,
        "versions": versions(),
    }
    log = args.log or str(out) + ".log.csv"
    t0 = time.perf_counter()
    demo_stats = None
    if args.demos:
        from edge.training import demonstrate

        demo_stats = demonstrate(
            agent, env, args.demos, seed=args.seed, bc_steps=args.bc_steps, critic_warmup=args.critic_warmup
        )
        meta["demos"] = demo_stats
    t_trials = time.perf_counter()
    rows = train_trials(
        agent,
        env,
        args.trials,
        seed=args.seed,
        progress=not args.quiet,
        log_path=log,
        checkpoint_path=out,
        checkpoint_every=args.checkpoint_every,
        meta=meta,
        snapshot_dir=args.snapshots,
    )
    wall_s = time.perf_counter() - t0
    trials_s = time.perf_counter() - t_trials
    train_steps = sum(r["steps"] for r in rows)
    if args.policy_out:
        agent.export_policy(args.policy_out, {**meta, "wall_s": wall_s})
    last = rows[-20:]
    return {
        "trials": len(rows),
        "wall_s": wall_s,
        "env_steps": agent.state.env_steps,
        "updates": agent.state.updates,
        "train_steps": train_steps,  # robot-steps of these trials (they end early on arrival/collision)
        "train_steps_per_s": train_steps / max(trials_s, 1e-9),  # env + updates, demos excluded
        "update_dtype": str(agent.update_dtype).removeprefix("torch."),
        "threads": args.threads,
        "last20_success": sum(r["arrived"] for r in last) / max(len(last), 1),
        "last20_return": sum(r["return"] for r in last) / max(len(last), 1),
        "demos": demo_stats,
        "checkpoint": str(out),
        "log": log,
    }


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        result = run(args)
    except Exception as exc:  # noqa: BLE001 - every failure becomes one line and exit 2
        return fail("darwin train", exc)
    print(json.dumps(result, indent=1))
    return 0
