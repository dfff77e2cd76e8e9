"""`darwin experiment table5`: S1-S4 with best-SNR AP allocation, omega = kappa = 1 (Table 5), with
learned policies.

Each scenario's policy is trained from scratch by RL (edge.learner) in that scenario's twin for
every seed, then evaluated. Printed beside the paper, mean ± std over seeds: steps (over the
training trials, and over the evaluation trials of the best actor), reward per step on the paper's
dB scale, share of time on AP1, outage ratio.
"""

from __future__ import annotations

from typing import Any

from scenarios.experiments.common import (
    REASONS,
    experiment_parser,
    mean_of,
    ms,
    pct,
    plot_vs_paper,
    resolve_budget,
    run_grid,
    text_table,
    write_json,
    write_text,
)

# Table 5: steps, reward, AP1 share, AP2 share, outage ratio
PAPER = {
    "S1": (656.96, 36.86, 0.36, 0.64, 0.041),
    "S2": (1099.88, 34.18, 0.58, 0.42, 0.027),
    "S3": (751.34, 35.39, 0.30, 0.70, 0.025),
    "S4": (809.25, 32.69, 0.36, 0.64, 0.025),
}
QUANTITIES = (
    ("steps", "avg_steps"),
    ("reward", "avg_step_reward_db"),
    ("ap1", "ap1_share"),
    ("outage", "outage_ratio"),
)


def main(argv: list[str]) -> int:
    p = experiment_parser("darwin experiment table5", __doc__ or "")
    p.add_argument("--scenarios", nargs="+", default=["s1", "s2", "s3", "s4"], help="which rows")
    args = p.parse_args(argv)
    budget = resolve_budget(args)
    from twin.scenario import load_scenario

    grid = {}
    for name in args.scenarios:
        sc = load_scenario(name)
        grid[sc.name] = (
            sc,
            {"assoc_control": args.assoc_control, "strategy": "best", "omega": 1.0, "kappa": 1.0},
        )
    results = run_grid(grid, budget)
    for name, res in results.items():
        paper = PAPER.get(name)
        if paper is None:
            continue
        res["paper"] = dict(zip(("steps", "reward", "ap1", "ap2", "outage"), paper, strict=True))
        res["diff_pct"] = {
            part: {q: pct(mean_of(res["stats"], part, key) or 0.0, res["paper"][q]) for q, key in QUANTITIES}
            for part in ("train", "eval")
        }
    text = report(results, budget)
    print(text)
    write_text(args.json, text)
    write_json(
        args.json,
        {
            "experiment": "table5",
            "budget": budget.__dict__,
            "assoc_control": args.assoc_control,
            "results": results,
        },
    )
    if args.plot:
        plot(results, args.plot)
    return 0


def report(results: dict[str, Any], budget: Any) -> str:
    rows = []
    for name, res in results.items():
        st = res["stats"]
        if "paper" in res:
            p = res["paper"]
            rows.append([name, "paper", p["steps"], p["reward"], p["ap1"], p["outage"], "", ""])
        for part in ("train", "eval", "eval_paper_run"):
            rows.append(
                [
                    name,
                    {
                        "train": "ours, training trials",
                        "eval": "ours, eval (spread)",
                        "eval_paper_run": "ours, eval (paper run)",
                    }[part],
                    ms(st, part, "avg_steps"),
                    ms(st, part, "avg_step_reward_db", "{:.2f}"),
                    ms(st, part, "ap1_share", "{:.2f}"),
                    ms(st, part, "outage_ratio", "{:.3f}"),
                    ms(st, part, "success_rate", "{:.2f}"),
                    ms(st, part, "collisions", "{:.1f}"),
                ]
            )
    lines = [
        f"Table 5 (best AP, omega = kappa = 1), learned policies ({budget.algo}, <= {budget.steps} env steps, "
        f"seeds {list(budget.seeds)}; mean ± std over seeds)",
        text_table(
            ["scen.", "", "steps", "reward/step dB", "AP1 share", "outage", "success", "collisions"], rows
        ),
    ]
    for name, res in results.items():
        if "diff_pct" in res:
            d = res["diff_pct"]
            lines.append(
                f"{name}: steps vs paper: training trials {d['train']['steps']:+.0f}%, eval {d['eval']['steps']:+.0f}%; "
                f"outage vs paper: training {d['train']['outage']:+.0f}%, eval {d['eval']['outage']:+.0f}%"
            )
    lines.append(REASONS)
    return "\n".join(lines)


def plot(results: dict[str, Any], path: str) -> None:
    plot_vs_paper(results, "Table 5: paper vs ours (mean ± std over seeds)", path)
