"""`darwin experiment table6`: S2 with outage threshold lambda = 5, 10, 15 dB (Table 6), with
learned policies (one trained from scratch per lambda and seed). The paper's claim: the outage
ratio grows with lambda (0 / 0.027 / 0.599)."""

from __future__ import annotations

from typing import Any

from scenarios.experiments.common import (
    REASONS,
    experiment_parser,
    mean_of,
    ms,
    plot_vs_paper,
    resolve_budget,
    run_grid,
    text_table,
    write_json,
    write_text,
)

PAPER = {5.0: (852.82, 37.02, 0.0), 10.0: (1099.88, 34.18, 0.027), 15.0: (6833.0, 27.47, 0.599)}


def main(argv: list[str]) -> int:
    p = experiment_parser("darwin experiment table6", __doc__ or "")
    p.add_argument("--lambdas", type=float, nargs="+", default=list(PAPER), help="outage thresholds (dB)")
    args = p.parse_args(argv)
    budget = resolve_budget(args)
    from twin.scenario import load_scenario

    sc = load_scenario("s2")
    kw = {"assoc_control": args.assoc_control, "strategy": "best", "omega": 1.0, "kappa": 1.0}
    grid = {f"{lam:g}dB": (sc, {**kw, "outage_db": lam}) for lam in args.lambdas}
    results = run_grid(grid, budget)
    for lam in args.lambdas:
        if lam in PAPER:
            results[f"{lam:g}dB"]["paper"] = dict(zip(("steps", "reward", "outage"), PAPER[lam], strict=True))
    text, claim = report(results, budget)
    print(text)
    write_text(args.json, text)
    write_json(
        args.json,
        {
            "experiment": "table6",
            "budget": budget.__dict__,
            "assoc_control": args.assoc_control,
            "results": results,
            "claim": claim,
        },
    )
    if args.plot:
        plot(results, args.plot)
    return 0


def report(results: dict[str, Any], budget: Any) -> tuple[str, dict[str, Any]]:
    rows = []
    for name, res in results.items():
        st = res["stats"]
        if "paper" in res:
            p = res["paper"]
            rows.append([name, "paper", p["steps"], p["reward"], p["outage"], ""])
        for part, label in (
            ("train", "ours, training trials"),
            ("eval", "ours, eval (spread)"),
            ("eval_paper_run", "ours, eval (paper run)"),
        ):
            rows.append(
                [
                    name,
                    label,
                    ms(st, part, "avg_steps"),
                    ms(st, part, "avg_step_reward_db", "{:.2f}"),
                    ms(st, part, "outage_ratio", "{:.3f}"),
                    ms(st, part, "success_rate", "{:.2f}"),
                ]
            )
    claim: dict[str, Any] = {"paper": [PAPER[k][2] for k in sorted(PAPER)]}
    lines = [
        f"Table 6 (S2, best AP), learned policies ({budget.algo}, <= {budget.steps} env steps, seeds "
        f"{list(budget.seeds)}; mean ± std over seeds)",
        text_table(["lambda", "", "steps", "reward/step dB", "outage", "success"], rows),
    ]
    for part in ("train", "eval"):
        vals = [mean_of(r["stats"], part, "outage_ratio") for r in results.values()]
        claim[part] = vals
        ok = all(v is not None for v in vals) and all(b >= a for a, b in zip(vals, vals[1:], strict=False))
        strict = ok and vals[-1] > vals[0]
        claim[f"{part}_grows"] = bool(strict)
        lines.append(
            f"outage grows with lambda ({part}): {' / '.join('-' if v is None else f'{v:.3f}' for v in vals)} vs "
            f"paper 0 / 0.027 / 0.599: {'reproduces' if strict else 'does NOT reproduce'}"
        )
    lines.append(REASONS)
    return "\n".join(lines), claim


def plot(results: dict[str, Any], path: str) -> None:
    plot_vs_paper(results, "Table 6: lambda sweep on S2 (mean ± std over seeds)", path, log_steps=True)
