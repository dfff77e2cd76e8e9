"""`python -m edge --scenario F --run R [--robots K] [--policy CKPT|none] [--strategy S] ...`

The edge process (docs/edge.md). It prints "edge ready" on stdout once subscribed, serves until
`Clock(stop=True)`, SIGINT or SIGTERM, then closes its session and prints a summary.
`--config FILE` (what `darwin up` passes) reads the `edge` section of a run config file as the
flags' defaults; flags given override it (docs/running.md). `EdgeSettings` checks every value.
Exit codes: 0 done, 2 bad arguments (scenario, policy, strategy), 1 cannot reach the router.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from proto import runtime


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m edge", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="s2", help="scenario file or shipped name (default s2)")
    p.add_argument(
        "--robots", type=int, metavar="K", help="run with K robots (twin.scenario.with_robot_count)"
    )
    p.add_argument(
        "--policy",
        metavar="CKPT",
        help="policy checkpoint; default scenarios/policies/<scenario>.pt or s2.pt; 'none' = go-to-target "
        "controller (tests)",
    )
    p.add_argument(
        "--strategy", choices=("best", "closest", "learned"), help="AP strategy (default: the policy's)"
    )
    p.add_argument("--seed", type=int, help="retraining seed (default: the scenario seed)")
    p.add_argument(
        "--no-retrain", action="store_true", help="never retrain (trigger and safety stop only report)"
    )
    p.add_argument("--tick-timeout", type=float, default=1.0, metavar="S", help="lockstep wait per tick (s)")
    p.add_argument("--retrain-max-steps", type=int, metavar="N", help="steps per retraining trial")
    p.add_argument("--detect", choices=("improved", "paper"), default="improved", help="Module 1 method")
    p.add_argument(
        "--retrain-steps",
        type=int,
        metavar="N",
        help="env steps of RL fine-tuning in the twin after a trigger (default 2000; a safety stop: 1.5 x)",
    )
    p.add_argument(
        "--retrain-hold-ticks",
        type=int,
        metavar="N",
        help="model a retraining as taking N ticks: the tick N after its start waits for it and runs on "
        "the new weights (reproducible lockstep runs with retraining; default: wall-clock background)",
    )
    p.add_argument(
        "--hold-while-retraining",
        action="store_true",
        help="hold every robot (lv = av = 0) from a retraining request until its policy is swapped in "
        "(darwin demo: the story then does not depend on how fast the machine trains)",
    )
    p.add_argument(
        "--stall-retrain-ticks",
        type=int,
        metavar="N",
        default=None,
        help="retrain from where a robot stands when it came no closer than 0.1 m to its target in N ticks "
        "(not held, not arrived, no retraining running or waiting; default 300; 0: off)",
    )
    p.add_argument(
        "--batch-inference",
        action="store_true",
        help="serve a tick's robots together with one batched actor pass (default: each robot as soon as "
        "its frame is in, one pass each, bit-identical to single-robot inference)",
    )
    runtime.add_run_args(p)
    runtime.add_zenoh_args(p)
    runtime.add_config_arg(p)
    return p


def settings_from_args(args: argparse.Namespace, sc, policy_path: Path | None):
    """The flags as `EdgeSettings`, which checks them (EdgeConfigError names the field). Without
    --strategy, the scenario's stands in until the policy is loaded (`main` then takes its own)."""
    from edge.records import EdgeSettings

    budgets = {}
    if args.retrain_steps is not None:  # a safety stop retrains 1.5 x as long (Sec. 4.2)
        budgets = {
            "trigger_budget_steps": args.retrain_steps,
            "safety_budget_steps": max(1, round(1.5 * args.retrain_steps)),
        }
    return EdgeSettings(
        run=args.run,
        scenario=sc,
        strategy=args.strategy or sc.ap_strategy,
        policy_path=policy_path,
        seed=sc.seed if args.seed is None else args.seed,
        retrain=not args.no_retrain,
        tick_timeout_s=args.tick_timeout,
        detect_method=args.detect,
        retrain_max_steps=args.retrain_max_steps,
        batch_inference=args.batch_inference,
        retrain_hold_ticks=args.retrain_hold_ticks,
        hold_while_retraining=args.hold_while_retraining,
        **({} if args.stall_retrain_ticks is None else {"stall_retrain_ticks": args.stall_retrain_ticks}),
        **budgets,
    )


def main(argv: list[str] | None = None) -> int:
    args = runtime.parse_with_config(build_parser(), argv, "edge")
    log = runtime.setup_logging(args.log_level, "edge")
    from twin.scenario import ScenarioError, load_scenario, with_robot_count

    try:
        sc = load_scenario(args.scenario)
        if args.robots is not None:
            sc = with_robot_count(sc, args.robots)
        if args.policy is None:
            from edge.records import default_policy_path  # torch-free: a bad flag fails fast

            policy_path = default_policy_path(sc)
            if policy_path is None:
                raise ValueError(
                    "no policy: neither scenarios/policies/s2.pt nor s2_best.pt exists yet; pass --policy CKPT "
                    "(see darwin train) or --policy none for the go-to-target test controller"
                )
        else:
            policy_path = None if args.policy.lower() == "none" else Path(args.policy)
        settings = settings_from_args(args, sc, policy_path)
    except (ScenarioError, OSError, ValueError) as exc:
        print(f"edge: {exc}", file=sys.stderr)
        return 2
    import dataclasses

    import torch

    from edge.retrain import Retrainer
    from edge.service import EdgeCore, EdgeService, load_policy

    torch.set_num_threads(1)  # 2 shared cores: inference and retraining one thread each
    try:
        policy = load_policy(policy_path)
        if args.strategy is None and policy is not None:
            settings = dataclasses.replace(settings, strategy=policy.strategy)
        strategy = settings.strategy
        retrainer = None
        if settings.retrain and policy_path is not None:
            retrainer = Retrainer(
                sc,
                policy_path,
                seed=settings.seed,
                strategy=strategy,
            )
            retrainer.warm()  # load the trainable agent now, not after the first trigger
        core = EdgeCore(settings, policy=policy, boot=time.time_ns(), retrainer=retrainer)
    except ValueError as exc:  # EdgeConfigError: the policy does not fit the scenario
        print(f"edge: {exc}", file=sys.stderr)
        return 2
    log.info(
        "scenario %s, %d robot(s), %d AP(s), policy %s, strategy %s, retrain %s",
        sc.name,
        len(sc.robots),
        len(sc.aps),
        policy_path or "none (go-to-target)",
        strategy,
        "on" if retrainer else "off",
    )
    stop = runtime.stop_on_signals()
    try:
        opts = runtime.options_from_args(args, user="edge")  # proto.acl: the edge's Zenoh user
    except ValueError as exc:
        print(f"edge: {exc}", file=sys.stderr)
        return 2
    try:
        session_cm = runtime.open_session(opts)
        session = session_cm.__enter__()
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
        print(f"edge: cannot open a zenoh session ({', '.join(opts.connect)}): {exc}", file=sys.stderr)
        if retrainer is not None:
            retrainer.close()
        return 1
    if retrainer is not None:
        # the retraining thread holds the GIL in long stretches; a 1 ms switch interval (default
        # 5 ms) lets the serving loop answer a tick promptly while a retrain runs
        sys.setswitchinterval(0.001)
    try:
        return EdgeService(session, core, stop, out=lambda s: print(s, flush=True)).serve()
    finally:
        session_cm.__exit__(None, None, None)


if __name__ == "__main__":
    sys.exit(main())
