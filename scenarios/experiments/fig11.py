"""`darwin experiment fig11`: the bars of Fig. 11a on S2, with learned policies.

`--scenario s4` runs the same bars on another floor (S4 is the other floor with dead zones, where
the learned AP choice is checked too).

Each configuration is trained from scratch by RL (edge.learner, TD3 by default) for every seed,
then evaluated: closest vs best AP (paper: best takes 43% fewer steps), omega = 2 (paper: 12% more
steps than omega = 1), kappa = 2 (paper: 11% more steps than kappa = 1), and the learned (joint) AP
choice. Steps are reported twice: averaged over the training trials (what the paper's step counts
look like: failures and timeouts included) and over the evaluation trials of the best actor.
"""

from __future__ import annotations

from typing import Any

from scenarios.experiments.common import (
    REASONS,
    check_range,
    experiment_parser,
    mean_of,
    ms,
    rel_change,
    resolve_budget,
    run_grid,
    text_table,
    verdict,
    write_json,
    write_text,
)

CONFIGS = {
    "closest": {"strategy": "closest", "omega": 1.0, "kappa": 1.0},
    "best": {"strategy": "best", "omega": 1.0, "kappa": 1.0},
    "best_omega2": {"strategy": "best", "omega": 2.0, "kappa": 1.0},
    "best_kappa2": {"strategy": "best", "omega": 1.0, "kappa": 2.0},
    "learned": {"strategy": "learned", "omega": 1.0, "kappa": 1.0},
}
# (config, reference, paper's relative change in steps of config vs reference, %)
PAPER_RELATIVE = [("best", "closest", -43.0), ("best_omega2", "best", 12.0), ("best_kappa2", "best", 11.0)]
# The learned AP choice's target (Sec. 4.3: the joint choice should cost no outage and few steps):
# outage ratio <= best-SNR's and mean steps <= this factor x best-SNR's, on the same eval trials.
LEARNED_STEPS_FACTOR = 1.1


def _target(outage: list[float], steps: list[float]) -> dict[str, Any]:
    """The target on [learned, best] outage and steps."""
    outage_ok = outage[0] <= outage[1]
    steps_ok = steps[0] <= LEARNED_STEPS_FACTOR * steps[1]
    return {
        "outage": outage,
        "steps": steps,
        "outage_ok": outage_ok,
        "steps_ok": steps_ok,
        "meets": outage_ok and steps_ok,
    }


def learned_vs_best(results: dict[str, Any]) -> dict[str, Any] | None:
    """Per seed, whether the learned AP choice meets its target against best-SNR on the eval
    trials (both trained with that seed), and the same on the means over those seeds; None
    unless both bars ran."""
    if "learned" not in results or "best" not in results:
        return None
    best = {r["key"]["seed"]: r["eval"] for r in results["best"].get("runs", [])}
    seeds = []
    for r in results["learned"].get("runs", []):
        seed, le = r["key"]["seed"], r["eval"]
        be = best.get(seed)
        if be is None:
            continue
        own = r.get("eval_best_snr")  # the learned actor with best-SNR's choice (absent before it)
        seeds.append(
            {
                "seed": seed,
                **_target([le["outage_ratio"], be["outage_ratio"]], [le["avg_steps"], be["avg_steps"]]),
                # [learned actor, its own AP choice; the same actor, best-SNR's choice]: the AP
                # choice's part of the outage difference; the rest is where the actors drive
                "same_actor_outage": [le["outage_ratio"], own["outage_ratio"]] if own else None,
                "handovers": [le.get("handovers_per_trial"), be.get("handovers_per_trial")],
                "success": [le["success_rate"], be["success_rate"]],
            }
        )
    mean = None
    if seeds:
        n = len(seeds)
        avg = [[sum(e[k][i] for e in seeds) / n for i in (0, 1)] for k in ("outage", "steps")]
        mean = _target(avg[0], avg[1])  # both seed-to-seed noisy: the means over the same seeds
    return {"seeds": seeds, "meets": sum(s["meets"] for s in seeds), "of": len(seeds), "mean": mean}


def main(argv: list[str]) -> int:
    p = experiment_parser("darwin experiment fig11", __doc__ or "")
    p.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS), help="which bars")
    p.add_argument("--scenario", default="s2", help="the floor (default s2, the paper's Fig. 11a)")
    p.add_argument(
        "--handover-weight",
        type=float,
        default=None,
        help="the learned bar's reward cost per handover (edge.policy.HandoverRule.handover_weight; "
        "default the scenario's [reward] handover_weight)",
    )
    args = p.parse_args(argv)
    budget = resolve_budget(args)
    check_range("--handover-weight", args.handover_weight, 0.0, 100.0)
    from edge.policy import HandoverRule
    from twin.scenario import load_scenario

    sc = load_scenario(args.scenario)  # an unknown name: one line naming it (cmd_experiment)
    grid = {name: (sc, {"assoc_control": args.assoc_control, **CONFIGS[name]}) for name in args.configs}
    weighted = args.handover_weight is not None and "learned" in grid
    if weighted:
        # only the learned strategy's reward has the term (closest / best ignore the rule)
        grid["learned"][1]["ap_rule"] = HandoverRule(handover_weight=args.handover_weight)
    results = run_grid(grid, budget)
    text, rel = report(results, budget, sc.name)
    if weighted:
        text += f"\nthe learned bar trained with a reward cost of {args.handover_weight:g} per handover"
    print(text)
    write_text(args.json, text)
    write_json(
        args.json,
        {
            "experiment": "fig11",
            "scenario": sc.name,
            "budget": budget.__dict__,
            "assoc_control": args.assoc_control,
            "handover_weight": args.handover_weight,
            "results": results,
            "relative": rel,
            "learned_vs_best": learned_vs_best(results),
        },
    )
    if args.plot:
        plot(results, args.plot, sc.name)
    return 0


def report(results: dict[str, Any], budget: Any, scenario: str = "S2") -> tuple[str, list[dict[str, Any]]]:
    rows = []
    for name, r in results.items():
        st = r["stats"]
        rows.append(
            [
                name,
                ms(st, "train", "avg_steps"),
                ms(st, "eval", "avg_steps"),
                ms(st, "eval_paper_run", "avg_steps"),
                ms(st, "eval", "success_rate", "{:.2f}"),
                ms(st, "eval", "collisions", "{:.1f}"),
                ms(st, "eval", "avg_step_reward_db", "{:.2f}"),
                ms(st, "eval", "outage_ratio", "{:.3f}"),
                ms(st, "eval", "handovers_per_trial", "{:.2f}"),
            ]
        )
    lines = [
        f"Fig. 11a ({scenario}), learned policies ({budget.algo}, <= {budget.steps} env steps each, seeds "
        f"{list(budget.seeds)}; mean ± std over seeds; eval: {budget.eval_trials} spread targets, "
        "paper run: the scenario's start -> target)",
        text_table(
            [
                "config",
                "train steps",
                "eval steps",
                "paper-run steps",
                "success",
                "collisions",
                "reward/step dB",
                "outage",
                "handovers",
            ],
            rows,
        ),
    ]
    rel = []
    for cfg, ref, paper in PAPER_RELATIVE:
        if cfg not in results or ref not in results:
            continue
        entry: dict[str, Any] = {"config": cfg, "reference": ref, "paper_pct": paper}
        for part in ("train", "eval", "eval_paper_run"):
            a = mean_of(results[cfg]["stats"], part, "avg_steps")
            b = mean_of(results[ref]["stats"], part, "avg_steps")
            entry[f"{part}_pct"] = rel_change(a, b)
        rel.append(entry)
        lines.append(
            f"steps {cfg} vs {ref} (paper {paper:+.0f}%): training trials {verdict(entry['train_pct'], paper)}; "
            f"evaluation, spread targets {verdict(entry['eval_pct'], paper)}; evaluation, the paper's run "
            f"{verdict(entry['eval_paper_run_pct'], paper)}"
        )
    lvb = learned_vs_best(results)
    if lvb is not None:
        lines.append(
            f"learned AP vs best (target: outage <= best's, steps <= {LEARNED_STEPS_FACTOR} x best's): "
            f"met on {lvb['meets']} of {lvb['of']} seeds"
        )
        m = lvb["mean"]
        if m is not None:
            lines.append(
                f"  mean over those seeds: outage {m['outage'][0]:.3f} vs {m['outage'][1]:.3f} "
                f"({'ok' if m['outage_ok'] else 'miss'}), steps {m['steps'][0]:.1f} vs {m['steps'][1]:.1f} "
                f"({'ok' if m['steps_ok'] else 'miss'}): {'met' if m['meets'] else 'not met'}"
            )
        for e in lvb["seeds"]:
            lines.append(
                f"  seed {e['seed']}: outage {e['outage'][0]:.3f} vs {e['outage'][1]:.3f} "
                f"({'ok' if e['outage_ok'] else 'miss'}), steps {e['steps'][0]:.1f} vs {e['steps'][1]:.1f} "
                f"({'ok' if e['steps_ok'] else 'miss'}), handovers {e['handovers'][0]:.2f} vs "
                f"{e['handovers'][1]:.2f}, success {e['success'][0]:.2f} vs {e['success'][1]:.2f}"
                + (
                    f"; the learned actor with best-SNR's choice: outage {e['same_actor_outage'][1]:.3f}"
                    if e.get("same_actor_outage")
                    else ""
                )
            )
    lines.append(REASONS)
    return "\n".join(lines), rel


def plot(results: dict[str, Any], path: str, scenario: str = "S2") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(results)
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, part, title in zip(
        axes,
        ("train", "eval"),
        ("training trials (as the paper counts)", "evaluation (best actor)"),
        strict=True,
    ):
        st = [results[n]["stats"][part].get("avg_steps") for n in names]
        means = [s["mean"] if s else 0.0 for s in st]
        lo = [s["mean"] - s["min"] if s else 0.0 for s in st]
        hi = [s["max"] - s["mean"] if s else 0.0 for s in st]
        ax.bar(x, means, yerr=[lo, hi], capsize=4)
        for run_i in range(max(len(results[n]["runs"]) for n in names)):
            ys = [
                results[n]["runs"][run_i][part]["avg_steps"]
                if run_i < len(results[n]["runs"]) and results[n]["runs"][run_i][part]
                else np.nan
                for n in names
            ]
            ax.plot(x, ys, "k.", ms=4)
        ax.set_xticks(x, names, rotation=20)
        ax.set_ylabel("average steps")
        ax.set_title(title, fontsize=10)
    fig.suptitle(
        f"Fig. 11a on {scenario}: AP strategy and reward weights (bars: mean, whiskers: min-max over seeds)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
