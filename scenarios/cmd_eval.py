"""`darwin eval`: evaluate a policy checkpoint in the twin of a scenario.

    darwin eval --scenario s2 --policy scenarios/policies/s2_best.pt --trials 20 --json out.json

Each trial starts from the scenario's start pose with a target on the free floor: drawn at random
(seeded, the default), or with `--targets cover` spread evenly over the floor as training's
selection trials are (corners and wall edges included, a stricter test). `--targets detour` draws
the start too, so that the straight line to the target passes a shelf (edge.training.needs_detour).
Prints a short table and writes JSON: success rate, collisions, average steps, average reward,
share of time on each AP, outage ratio, handovers per trial.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from scenarios.cmd_train import add_env_args
from scenarios.experiments.common import ArgError, check_range, fail


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="darwin eval", description="evaluate a policy in the twin")
    p.add_argument("--scenario", required=True, help="scenario file or shipped name (s1..s4)")
    p.add_argument("--policy", required=True, help="checkpoint written by darwin train")
    p.add_argument("--trials", type=int, default=5)
    p.add_argument("--seed", type=int, default=1000, help="seed of the evaluation targets")
    add_env_args(p, strategy_default="the policy's")
    p.add_argument(
        "--targets",
        default="random",
        help="random (default: drawn with --seed) | cover (spread evenly over the floor, corners and wall "
        "edges included: what darwin train selects its best actor on) | detour (start and target both "
        "drawn, their straight line passing a shelf: a planner's test; none on a floor without shelves)",
    )
    p.add_argument("--fixed-target", action="store_true", help="use the scenario's own target every trial")
    p.add_argument(
        "--move-shelf",
        nargs=3,
        action="append",
        default=[],
        metavar=("ID", "X", "Y"),
        help="evaluate with shelf ID moved to (X, Y) m, as `darwin obstacle move` does live (repeatable)",
    )
    p.add_argument("--json", default=None, help="write the result here")
    p.add_argument(
        "--sidecar",
        default=None,
        help="write the policy's provenance (training command, seed, versions) and this result here",
    )
    return p


def sidecar(args: argparse.Namespace, res: dict[str, Any]) -> dict[str, Any]:
    """What a shipped policy carries next to it: how it was trained and how it evaluates."""
    import hashlib
    import sys

    from edge.ddpg import load_checkpoint
    from scenarios.experiments.common import versions

    ck = load_checkpoint(args.policy)
    meta = dict(ck.get("meta", {}))
    ts = ck.get("train_state", {})
    return {
        "policy": Path(args.policy).name,
        "sha256": hashlib.sha256(Path(args.policy).read_bytes()).hexdigest(),
        "train_command": meta.get("command"),
        "train_seed": meta.get("seed"),
        "train_versions": meta.get("versions"),
        "train_wall_s": meta.get("wall_s"),
        "trained": {k: ts.get(k) for k in ("env_steps", "updates", "trials")},
        "network": ck["config"],
        "learner": ck.get("learner"),
        "env": {k: meta.get(k) for k in ("scenario", "strategy", "omega", "kappa", "outage_db", "dt_s")},
        "eval_command": "darwin eval " + " ".join(sys.argv[2:] if len(sys.argv) > 2 else []),
        "eval_versions": versions(),
        "eval": res["summary"],
        "eval_config": res["config"],
    }


def moved_layout(scenario: Any, moves: list[list[str]]) -> tuple[Any, ...] | None:
    """The scenario's boxes after each `[id, x, y]` of `moves`, by the live world keeper's rules
    (twin.layout.apply_op: on the map, off the walls, the other boxes and the robots' starts);
    None: no move."""
    if not moves:
        return None
    from twin.layout import LayoutError, apply_op, initial_layout

    layout = initial_layout(scenario)
    starts = {r.id: (r.start.x_m, r.start.y_m) for r in scenario.robots}
    for sid, x, y in moves:
        try:
            cx, cy = float(x), float(y)
        except ValueError:
            raise ArgError(f"--move-shelf {sid} {x} {y}: X and Y must be numbers in metres") from None
        try:
            layout = apply_op(layout, "move", scenario, starts, obstacle_id=sid, cx_m=cx, cy_m=cy)
        except LayoutError as exc:
            raise ArgError(f"--move-shelf {sid} {x} {y}: {exc}") from None
    return layout.obstacles


def run(args: argparse.Namespace) -> dict[str, Any]:
    check_range("--trials", args.trials, 1, 100_000)
    check_range("--seed", args.seed, 0, 2**63 - 1)
    check_range("--omega", args.omega, 0.0, 100.0)
    check_range("--kappa", args.kappa, 0.0, 100.0)
    check_range("--outage-db", args.outage_db, -50.0, 100.0)
    from edge.training import TARGET_SETS

    if args.targets not in TARGET_SETS:
        raise ArgError(f"--targets {args.targets!r} is not one of {', '.join(TARGET_SETS)}")
    if args.fixed_target and args.targets != "random":
        raise ArgError("--fixed-target and --targets cover both name the targets: give one")
    from twin.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    layout = moved_layout(scenario, args.move_shelf)
    from edge.policy import Policy
    from edge.training import evaluate, make_env, set_torch_threads, target_trials

    set_torch_threads(1)
    policy = Policy.load(args.policy)
    m = policy.meta
    env = make_env(
        scenario,
        layout,
        strategy=args.strategy or policy.strategy,
        omega=args.omega if args.omega is not None else m.get("omega"),
        kappa=args.kappa if args.kappa is not None else m.get("kappa"),
        outage_db=args.outage_db if args.outage_db is not None else m.get("outage_db"),
        initial_ap=args.initial_ap,
        assoc_control=args.assoc_control,
        ap_rule=policy.ap_rule,  # the learned strategy's handover rule it was trained with (None: argmax)
        state_assoc=policy.state_assoc,  # the state the actor was trained on, whatever --strategy is
    )
    if env.observation_space.shape[0] != policy.obs_dim or env.core.n_aps != policy.n_aps:
        raise ArgError(
            f"{args.policy}: policy expects {policy.obs_dim} state values / {policy.n_aps} APs, "
            f"scenario {scenario.name} gives {env.observation_space.shape[0]} / {env.core.n_aps}"
        )
    opts = None
    if args.fixed_target:
        opts = [{"random_starts": False, "random_targets": False}] * args.trials
    elif args.targets != "random":
        opts = target_trials(args.targets, env.core, args.trials, args.seed)
        if not opts:
            raise ArgError(
                f"--targets {args.targets}: no start / target pair needs a detour on {scenario.name}"
            )
    res = evaluate(policy, env, args.trials, seed=args.seed, options_list=opts)
    res["config"] = {
        "scenario": scenario.name,
        "policy": str(args.policy),
        "trials": args.trials,
        "seed": args.seed,
        "targets": "fixed" if args.fixed_target else args.targets,
        "strategy": env.core.strategy,
        "omega": env.core.omega,
        "kappa": env.core.kappa,
        "outage_db": env.core.outage_db,
        "initial_ap": args.initial_ap,
        "assoc_control": args.assoc_control,
        "max_steps": env.core.max_steps,
        "moved_shelves": {sid: [float(x), float(y)] for sid, x, y in args.move_shelf},
    }
    return res


def table(res: dict[str, Any], ap_ids: list[str]) -> str:
    s = res["summary"]
    rows = [
        ("success rate", f"{s['success_rate']:.2f}"),
        ("collisions", f"{s['collisions']}"),
        ("timeouts", f"{s['timeouts']}"),
        ("avg steps", f"{s['avg_steps']:.1f}"),
        ("avg reward / trial", f"{s['avg_return']:.1f}"),
        ("avg reward / step", f"{s['avg_step_reward']:.2f}"),
        ("avg reward / step (dB)", f"{s['avg_step_reward_db']:.2f}"),
        *[(f"share on {a}", f"{v:.2f}") for a, v in zip(ap_ids, s["ap_share"], strict=False)],
        ("outage ratio", f"{s['outage_ratio']:.3f}"),
        ("handovers / trial", f"{s['handovers_per_trial']:.2f}"),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        res = run(args)
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(res, indent=1), encoding="utf-8")
        if args.sidecar:
            Path(args.sidecar).parent.mkdir(parents=True, exist_ok=True)
            Path(args.sidecar).write_text(json.dumps(sidecar(args, res), indent=1), encoding="utf-8")
    except Exception as exc:  # noqa: BLE001 - every failure becomes one line and exit 2
        return fail("darwin eval", exc)
    from twin.scenario import load_scenario

    ap_ids = [a.id for a in load_scenario(args.scenario).aps]
    print(f"{res['config']['scenario']}  strategy={res['config']['strategy']}  trials={args.trials}")
    print(table(res, ap_ids))
    stuck = sum(1 for t in res["trials"] if t["outage_ratio"] >= 1.0)
    if stuck and args.initial_ap == "closest" and args.assoc_control == "robot":
        print(
            f"note: {stuck} trial(s) spent every step in outage: the start is in the closest AP's outage, "
            "so no command ever reaches the robot (docs/module3.md); --initial-ap best or "
            "--assoc-control edge starts it connected",
            file=sys.stderr,
        )
    return 0
