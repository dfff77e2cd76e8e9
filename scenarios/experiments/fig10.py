"""`darwin experiment fig10`: twin/world discrepancy (Fig. 10), with learned policies.

A policy is trained from scratch by RL (edge.learner) on a twin whose obstacle centroids are
shifted by eps in {0.01, 0.05, 0.1, 0.2} m in four directions, or whose obstacles are scaled by rho
in {0.25, 0.5, 1.25, 1.5}, and evaluated in the true layout; the reward per step (the paper's dB
scale) is compared with that of a policy trained on the true twin. The paper reports up to 16.63%
less reward at IoU 0.577. IoU here is Eq. 5's similarity between the twin and the true layout
(twin.similarity). `--twins` picks a subset (the default is every twin; `reduced` is 4 of them:
shift 0.1 +x, shift 0.2 +y, scale 0.5, scale 1.5).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from scenarios.experiments.common import (
    experiment_parser,
    mean_of,
    ms,
    resolve_budget,
    run_grid,
    text_table,
    write_json,
    write_text,
)

EPS_M = (0.01, 0.05, 0.1, 0.2)
DIRECTIONS = {"+x": (1, 0), "-x": (-1, 0), "+y": (0, 1), "-y": (0, -1)}
RHO = (0.25, 0.5, 1.25, 1.5)
REDUCED = ("shift 0.1 +x", "shift 0.2 +y", "scale 0.5", "scale 1.5")
PAPER_MAX_DROP_PCT, PAPER_AT_IOU = 16.63, 0.577


def shifted(layout: tuple[Any, ...], eps_m: float, d: tuple[int, int], sc: Any) -> tuple[Any, ...]:
    out = []
    for b in layout:
        cx = min(max(b.cx_m + d[0] * eps_m, sc.map.x_min_m + b.w_m / 2), sc.map.x_max_m - b.w_m / 2)
        cy = min(max(b.cy_m + d[1] * eps_m, sc.map.y_min_m + b.h_m / 2), sc.map.y_max_m - b.h_m / 2)
        out.append(replace(b, cx_m=cx, cy_m=cy))
    return tuple(out)


def scaled(layout: tuple[Any, ...], rho: float) -> tuple[Any, ...]:
    return tuple(replace(b, w_m=b.w_m * rho, h_m=b.h_m * rho) for b in layout)


def twins(sc: Any) -> dict[str, tuple[Any, ...]]:
    true = tuple(sc.obstacles)
    out = {"true": true}
    for eps in EPS_M:
        for dn, d in DIRECTIONS.items():
            out[f"shift {eps:g} {dn}"] = shifted(true, eps, d, sc)
    for rho in RHO:
        out[f"scale {rho:g}"] = scaled(true, rho)
    return out


def main(argv: list[str]) -> int:
    p = experiment_parser("darwin experiment fig10", __doc__ or "")
    p.add_argument(
        "--twins", nargs="+", default=["all"], help="twin labels, 'all' or 'reduced' (true is always run)"
    )
    args = p.parse_args(argv)
    budget = resolve_budget(args)
    from twin.scenario import load_scenario
    from twin.similarity import similarity

    sc = load_scenario("s2")
    every = twins(sc)
    if args.twins == ["all"]:
        names = list(every)
    else:
        wanted = list(REDUCED) if args.twins == ["reduced"] else args.twins
        unknown = [t for t in wanted if t not in every]
        if unknown:
            raise ValueError(f"--twins: unknown {unknown}; known: {list(every)}")
        names = ["true", *[t for t in wanted if t != "true"]]
    true = every["true"]
    kw = {"assoc_control": args.assoc_control, "strategy": "best", "eval_layout": true}
    grid = {n: (sc, {**kw, "train_layout": every[n]}) for n in names}
    results = run_grid(grid, budget)
    for n, res in results.items():
        res["iou"] = float(similarity(true, every[n]))
    text, claim = report(results, budget)
    print(text)
    write_text(args.json, text)
    write_json(
        args.json,
        {
            "experiment": "fig10",
            "budget": budget.__dict__,
            "assoc_control": args.assoc_control,
            "results": results,
            "claim": claim,
            "paper": {"max_drop_pct": PAPER_MAX_DROP_PCT, "at_iou": PAPER_AT_IOU},
        },
    )
    if args.plot:
        plot(results, args.plot)
    return 0


def report(results: dict[str, Any], budget: Any) -> tuple[str, dict[str, Any]]:
    """Reward drop of each twin's policy in the true layout against the true twin's (per part)."""
    import numpy as np

    rows = []
    claim: dict[str, Any] = {}
    for part in ("train", "eval"):
        base = mean_of(results["true"]["stats"], part, "avg_step_reward_db")
        for res in results.values():
            r = mean_of(res["stats"], part, "avg_step_reward_db")
            res.setdefault("reward_drop_pct", {})[part] = (
                None if r is None or not base else 100.0 * (base - r) / abs(base)
            )
    for name, res in results.items():
        st = res["stats"]
        d = res["reward_drop_pct"]
        rows.append(
            [
                name,
                res["iou"],
                ms(st, "eval", "avg_step_reward_db", "{:.2f}"),
                "-" if d["eval"] is None else f"{d['eval']:+.1f}",
                ms(st, "eval", "avg_steps"),
                ms(st, "eval", "success_rate", "{:.2f}"),
                ms(st, "train", "avg_step_reward_db", "{:.2f}"),
            ]
        )
    others = [(res["iou"], res["reward_drop_pct"]["eval"]) for n, res in results.items() if n != "true"]
    others = [(i, d) for i, d in others if d is not None]
    if len(others) >= 2:
        ious, drops = np.array(others).T
        corr = float(np.corrcoef(ious, drops)[0, 1]) if np.std(ious) > 0 and np.std(drops) > 0 else None
    else:
        corr = None
    worst = max(others, key=lambda x: x[1]) if others else None
    claim.update({"eval_drops": others, "corr_iou_drop": corr, "worst": worst})
    reproduces = worst is not None and worst[1] > 0 and (corr is None or corr < 0)
    lines = [
        f"Fig. 10 (S2, policy trained on a perturbed twin, evaluated in the true layout), learned policies "
        f"({budget.algo}, <= {budget.steps} env steps, seeds {list(budget.seeds)}; mean ± std over seeds)",
        f"paper: up to {PAPER_MAX_DROP_PCT}% less reward at IoU {PAPER_AT_IOU}",
        text_table(
            [
                "twin layout",
                "IoU",
                "eval reward/step dB",
                "drop %",
                "eval steps",
                "success",
                "train reward/step dB",
            ],
            rows,
        ),
        "reward drops with discrepancy (eval): "
        + (
            "no perturbed twin"
            if worst is None
            else f"largest drop {worst[1]:+.1f}% at IoU {worst[0]:.3f}; correlation(IoU, drop) "
            f"{'n/a' if corr is None else f'{corr:+.2f}'} (negative: less similar twins lose more): "
            f"{'reproduces' if reproduces else 'does NOT reproduce'} the paper's direction"
        ),
    ]
    return "\n".join(lines), claim


def plot(results: dict[str, Any], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    base = results["true"]["runs"]
    for name, res in results.items():
        if name == "true":
            continue
        # each seed's drop against the true twin's same seed: the spread over seeds
        drops = []
        for r, b in zip(res["runs"], base, strict=False):
            rb = b["eval"]["avg_step_reward_db"]
            drops.append(100.0 * (rb - r["eval"]["avg_step_reward_db"]) / abs(rb) if rb else 0.0)
        ax.scatter([res["iou"]] * len(drops), drops, s=10, c="gray")
        d = res["reward_drop_pct"]["eval"]
        if d is not None:
            ax.scatter([res["iou"]], [d], s=30, c="C0")
            ax.annotate(name, (res["iou"], d), fontsize=6)
    ax.set_xlabel("IoU (twin vs true, Eq. 5)")
    ax.set_ylabel("reward drop vs the true twin's policy (%)")
    ax.axhline(
        PAPER_MAX_DROP_PCT, ls="--", c="gray", label=f"paper max {PAPER_MAX_DROP_PCT}% @ IoU {PAPER_AT_IOU}"
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
