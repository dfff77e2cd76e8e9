"""`darwin train`: train a policy by RL (Module 3) in the in-process twin of a scenario, from scratch.

    darwin train --scenario s2                       # TD3, seed 0, runs/s2-td3-seed0.{ckpt,pt}
    darwin train --scenario s2 --algo ddpg --device cpu --seed 1 --steps 60000
    darwin train --scenario s2 --resume              # continue the checkpoint where it stopped

The learner is `edge.learner` (stable-baselines3 DDPG / TD3 / SAC). Every --eval-every env steps it
evaluates the actor on --eval-trials held-out trials (seed 500; `darwin eval` uses 1000), keeps the
best actor in --policy-out (the file the edge and `darwin up` load) and saves the resumable
checkpoint --out atomically; each evaluation is a row of `<out>.evals.jsonl` (the learning curve).
It stops after --steps, or earlier once the best evaluation is 100 % success with 0 collisions and
--patience later evaluations did not beat it. Ctrl-C stops it without a traceback; the last
checkpoint stays intact and `--resume` continues from it. Bad input prints one line naming the
cause and exits 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from scenarios.experiments.common import ArgError, check_range, fail, versions

# env steps per algorithm (robot-steps, all robots counted) that reach >= 95 % on S1-S4 from
# scratch with the defaults (docs/module3.md, "Learner"); --patience usually stops well before
DEFAULT_STEPS = {"td3": 40_000, "sac": 30_000, "ddpg": 60_000}
SELECT_TARGETS = ("cover", "mixed")  # edge.training.TARGET_SETS that selection may score on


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
    p = argparse.ArgumentParser(prog="darwin train", description="train a policy by RL in the twin")
    p.add_argument("--scenario", required=True, help="scenario file or shipped name (s1..s4)")
    p.add_argument("--algo", default="td3", help="ddpg | td3 | sac (default td3)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda (auto: cuda where torch sees a GPU)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="env steps in all (default: " + ", ".join(f"{a} {n}" for a, n in DEFAULT_STEPS.items()) + ")",
    )
    add_env_args(p, strategy_default="the scenario's")
    p.add_argument(
        "--out", default=None, help="resumable checkpoint (default runs/<scenario>-<algo>-seed<S>.ckpt)"
    )
    p.add_argument(
        "--policy-out", default=None, help="the best actor, as the edge loads it (default <out>.pt)"
    )
    p.add_argument("--resume", action="store_true", help="continue from --out")
    p.add_argument(
        "--net-arch", default=None, help="hidden widths, e.g. 256,256 (td3/sac) or 500,500,500 (ddpg)"
    )
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (td3/sac 1e-3, ddpg 1e-4)")
    p.add_argument("--batch-size", type=int, default=None, help="minibatch (256)")
    p.add_argument("--learning-starts", type=int, default=None, help="random warm-up steps (100)")
    p.add_argument("--train-max-steps", type=int, default=None, help="step cap of a training trial (400)")
    p.add_argument("--noise", type=float, default=None, help="exploration sigma (0.1; not sac)")
    p.add_argument(
        "--noise-kind", default=None, help="exploration process: ou (default, correlated) | normal (not sac)"
    )
    p.add_argument(
        "--ap-noise", type=float, default=None, help="exploration sigma of the AP outputs (default: --noise)"
    )
    p.add_argument("--reward-scale", type=float, default=None, help="critic reward scale (1.0)")
    p.add_argument(
        "--handover-weight",
        type=float,
        default=None,
        help="with --strategy learned: the reward's cost per handover (HandoverRule.handover_weight; default "
        "the scenario's [reward] handover_weight: S4 2, the others 0)",
    )
    p.add_argument("--eval-every", type=int, default=2500, help="env steps between evaluations")
    p.add_argument("--eval-trials", type=int, default=40, help="held-out trials per evaluation")
    p.add_argument(
        "--select-targets",
        default="cover",
        help="the evaluations' trials, on which the best actor is kept: cover (targets spread over the floor "
        "from the scenario's start) or mixed (half of them start / target pairs that need a detour)",
    )
    p.add_argument(
        "--dead-zone-targets",
        type=float,
        default=0.0,
        help="share of the training targets drawn inside dead zones, where no AP reaches the outage "
        "threshold (0..1; default 0: uniform over the free floor)",
    )
    p.add_argument(
        "--layout-jitter",
        type=float,
        default=0.0,
        metavar="M",
        help="move every shelf by up to M metres per axis in each training trial (evaluation keeps the "
        "floor's layout; default 0: a fixed layout)",
    )
    p.add_argument(
        "--patience", type=int, default=2, help="stop this many evaluations after a 100 %% best (0: never)"
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads (1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def learner_config(args: argparse.Namespace) -> Any:
    from edge.learner import LearnerConfig

    changes: dict[str, Any] = {"seed": args.seed, "device": args.device}
    if args.net_arch is not None:
        try:
            changes["net_arch"] = tuple(int(w) for w in args.net_arch.split(","))
        except ValueError:
            raise ArgError(f"--net-arch {args.net_arch!r} is not comma-separated widths") from None
    for flag, key in (
        ("lr", "lr"),
        ("batch_size", "batch_size"),
        ("learning_starts", "learning_starts"),
        ("train_max_steps", "train_max_steps"),
        ("noise", "noise"),
        ("noise_kind", "noise_kind"),
        ("ap_noise", "ap_noise"),
        ("reward_scale", "reward_scale"),
    ):
        v = getattr(args, flag)
        if v is not None:
            changes[key] = v
    if args.algo == "ddpg":
        return LearnerConfig.paper_ddpg(**changes)
    return LearnerConfig(algo=args.algo, **changes)


def run(args: argparse.Namespace) -> dict[str, Any]:
    from edge.learner import ALGOS, resolve_device

    if args.algo not in ALGOS:
        raise ArgError(f"--algo {args.algo!r} is not one of {', '.join(ALGOS)}")
    resolve_device(args.device)  # unknown device or cuda without a GPU: one line, before any work
    check_range("--omega", args.omega, 0.0, 100.0)
    check_range("--kappa", args.kappa, 0.0, 100.0)
    check_range("--outage-db", args.outage_db, -50.0, 100.0)
    check_range("--seed", args.seed, 0, 2**32 - 1)
    check_range("--steps", args.steps, 1, 100_000_000)
    check_range("--eval-every", args.eval_every, 1, 100_000_000)
    check_range("--eval-trials", args.eval_trials, 1, 10_000)
    if args.select_targets not in SELECT_TARGETS:
        raise ArgError(f"--select-targets {args.select_targets!r} is not one of {', '.join(SELECT_TARGETS)}")
    check_range("--patience", args.patience, 0, 1_000_000)
    check_range("--dead-zone-targets", args.dead_zone_targets, 0.0, 1.0)
    check_range("--layout-jitter", args.layout_jitter, 0.0, 100.0)
    check_range("--threads", args.threads, 1, 256)
    check_range("--handover-weight", args.handover_weight, 0.0, 100.0)
    cfg = learner_config(args)  # LearnerConfig validates the rest (ValueError: one line)

    import torch

    from edge.env import DarwinEnv, EnvConfig
    from edge.learner import load_learner, make_learner
    from twin.scenario import load_scenario

    torch.set_num_threads(args.threads)
    scenario = load_scenario(args.scenario)
    from edge.policy import HandoverRule

    rule = (
        {}
        if args.handover_weight is None
        else {"ap_rule": HandoverRule(handover_weight=args.handover_weight)}
    )
    env_cfg = EnvConfig(
        **rule,
        strategy=args.strategy,
        omega=args.omega,
        kappa=args.kappa,
        outage_db=args.outage_db,
        initial_ap=args.initial_ap,
        assoc_control=args.assoc_control,
        dead_zone_targets=args.dead_zone_targets,
        layout_jitter_m=args.layout_jitter,
    )

    def factory() -> DarwinEnv:
        return DarwinEnv(scenario, config=env_cfg)

    dead_zone: dict[str, int] = {}  # the curriculum's pool, printed with the result (S2-S4: 3-4 %)
    if args.dead_zone_targets > 0:
        core = factory().core
        dead_zone = {"dead_cells": len(core.dead_cells()), "free_cells": len(core._spawn_cells)}
        if not dead_zone["dead_cells"]:
            raise ArgError(
                f"--dead-zone-targets {args.dead_zone_targets}: {scenario.name} has no dead zone "
                f"(every free cell reaches lambda on some AP), so the curriculum would draw nothing"
            )

    name = Path(args.scenario).stem.lower()
    out = Path(args.out or f"runs/{name}-{args.algo}-seed{args.seed}.ckpt")
    policy_out = Path(args.policy_out or out.with_suffix(".pt"))
    steps = args.steps or DEFAULT_STEPS[args.algo]
    if args.resume:
        if not out.is_file():
            raise ArgError(f"--resume: {out} does not exist (run without --resume first)")
        learner = load_learner(out, factory, device=args.device)
        if learner.cfg.algo != args.algo:
            raise ArgError(f"--resume: {out} was trained with --algo {learner.cfg.algo}, not {args.algo}")
    else:
        learner = make_learner(factory, cfg)
    meta = {
        "command": "darwin train " + " ".join(sys.argv[2:] if len(sys.argv) > 2 else []),
        "seed": args.seed,
        "versions": versions(),
        "algo": learner.cfg.algo,
        "dead_zone_targets": args.dead_zone_targets,
        "layout_jitter_m": args.layout_jitter,
    }
    log = Path(str(out) + ".evals.jsonl")
    log.parent.mkdir(parents=True, exist_ok=True)
    if not args.resume and log.exists():
        log.unlink()

    def on_eval(row: dict[str, Any]) -> None:
        with log.open("a", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")

    remaining = max(0, steps - learner.env_steps)
    learner.learn(
        remaining,
        eval_every=args.eval_every,
        eval_trials=args.eval_trials,
        select_targets=args.select_targets,
        patience=args.patience or None,
        checkpoint=out,
        policy_out=policy_out,
        meta={**meta, "learner": learner.cfg.to_json()},
        progress=not args.quiet,
        total=steps,
        on_eval=on_eval,
    )
    best = learner.state.best or {}
    return {
        "algo": learner.cfg.algo,
        "device": str(learner.model.device),
        "env_steps": learner.env_steps,
        "updates": learner.updates,
        "wall_s": learner.state.wall_s,
        "best_env_steps": best.get("env_steps"),
        "best_success": best.get("success_rate"),
        "best_collisions": best.get("collisions"),
        "best_avg_steps": best.get("avg_steps"),
        "checkpoint": str(out),
        "policy": str(policy_out),
        "evals": str(log),
        **dead_zone,
    }


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        result = run(args)
    except KeyboardInterrupt:
        out = args.out or f"runs/{Path(args.scenario).stem.lower()}-{args.algo}-seed{args.seed}.ckpt"
        print(
            f"darwin train: interrupted; the last checkpoint {out} is intact (--resume continues)",
            file=sys.stderr,
        )
        return 130
    except Exception as exc:  # noqa: BLE001 - every failure becomes one line and exit 2
        return fail("darwin train", exc)
    print(json.dumps(result, indent=1))
    return 0
