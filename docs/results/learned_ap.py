"""The learned AP choice beside best-SNR and closest on the floors with dead zones (S2, S4).

    python docs/results/learned_ap.py --policies s2:best=runs/lap/s2-best-seed0.pt \
        s2:learned=runs/lap/s2-learned-seed0.pt s4:best=... s4:learned=... \
        --json docs/results/learned_ap.json --text docs/results/learned_ap.txt --plot docs/results/learned_ap.png

Each policy was trained by `darwin train --scenario sN --strategy best|learned --seed S --steps
10000` (TD3); `sN@S` names the policies of seed S. Every row is what `darwin eval --trials 20`
(seed 1000: the scenario's start, targets spread over the floor, deterministic actor) gives for:

- best:     the best-trained policy under --strategy best (Eq. 8)
- closest:  the same policy under --strategy closest (its AP outputs are ignored by both)
- learned:  the learned-trained policy under --strategy learned (its handover rule,
            edge.policy.HandoverRule, as recorded in its file)
- learned, offsets 0: the same actor with its AP outputs replaced by 0 (the rule's prior: best-SNR
            with a 2 dB hysteresis), i.e. what the learned offsets add
- learned, argmax: the same actor read by the plain argmax of its AP outputs (the rule before)
- learned, weight 1: a policy trained with the rule but the AP-choice reward at Eq. 6's weight
            (HandoverRule.choice_weight = 1), given as sN:learned_w1=PATH

plus, per row, the share of steps spent on an AP that is not the strongest one (how often the
choice departs from best-SNR).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np


def evaluate_row(
    policy_path: str, scenario: str, strategy: str, variant: str, trials: int, seed: int
) -> dict[str, Any]:
    from edge.policy import HandoverRule, Policy
    from edge.training import eval_targets, make_env, run_trial, summarise
    from twin.scenario import load_scenario

    policy = Policy.load(policy_path)
    m = policy.meta
    rule = policy.ap_rule
    if variant == "argmax":
        rule = None
    elif rule is None and strategy == "learned":
        rule = HandoverRule()
    env = make_env(
        load_scenario(scenario),
        strategy=strategy,
        omega=m.get("omega"),
        kappa=m.get("kappa"),
        outage_db=m.get("outage_db"),
        ap_rule=rule,
    )
    core = env.core
    n_aps = core.n_aps

    def act(obs: np.ndarray) -> np.ndarray:
        a = policy.raw(obs)
        if variant == "offsets0":
            a = np.array(a, copy=True)
            a[..., 2:] = 0.0
        return a

    weaker = [0, 0]  # steps on an AP weaker than the strongest, all steps

    def on_step(info: dict[str, Any]) -> None:
        for i in info.values():
            snr = i["snr_db"]
            weaker[0] += int(snr[i["assoc"]] < max(snr))
            weaker[1] += 1

    rows: list[dict[str, Any]] = []
    opts = eval_targets(core, trials, seed)
    for k in range(trials):
        stats = run_trial(core, act, seed=seed + k, options=opts[k], on_step=on_step)
        rows.extend({"trial": k, "robot": rid, **s.as_dict()} for rid, s in stats.items())
    s = summarise(rows, n_aps)
    s["weaker_ap_share"] = weaker[0] / max(weaker[1], 1)
    # the pooled outage ratio weighs each trial by its steps (a 2,000-step timeout is half of it);
    # the mean over trials weighs them alike
    s["outage_ratio_trial_mean"] = float(np.mean([t["outage_ratio"] for t in rows]))
    s["policy"] = policy_path
    s["strategy"] = strategy
    s["variant"] = variant
    s["ap_rule"] = None if rule is None else rule.to_json()
    return s


ROWS = (
    ("best", "best", "best", "plain"),
    ("closest", "best", "closest", "plain"),
    ("learned", "learned", "learned", "plain"),
    ("learned, offsets 0", "learned", "learned", "offsets0"),
    ("learned, argmax", "learned", "learned", "argmax"),
    ("learned, weight 1", "learned_w1", "learned", "plain"),
)


def table(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    head = (
        f"{'scenario':<9}{'strategy':<20}{'success':>8}{'coll.':>6}{'steps':>8}{'outage':>8}"
        f"{'(trials)':>9}{'handovers':>10}{'weaker AP':>10}"
    )
    out = [head, "-" * len(head)]
    for sc, rows in results.items():
        for label, r in rows.items():
            out.append(
                f"{sc:<9}{label:<20}{r['success_rate']:>8.2f}{r['collisions']:>6d}{r['avg_steps']:>8.1f}"
                f"{r['outage_ratio']:>8.3f}{r['outage_ratio_trial_mean']:>9.3f}"
                f"{r['handovers_per_trial']:>10.2f}{r['weaker_ap_share']:>10.3f}"
            )
    return "\n".join(out)


def verdicts(results: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    lines = []
    for sc, rows in results.items():
        if "best" not in rows or "learned" not in rows:
            continue
        b, lr = rows["best"], rows["learned"]
        ok_out = lr["outage_ratio"] <= b["outage_ratio"]
        ok_steps = lr["avg_steps"] <= 1.1 * b["avg_steps"]
        lines.append(
            f"{sc}: outage learned {lr['outage_ratio']:.3f} vs best {b['outage_ratio']:.3f} "
            f"({'<=' if ok_out else '>'}: {'meets' if ok_out else 'MISSES'}); steps learned "
            f"{lr['avg_steps']:.1f} vs 1.1 x best {1.1 * b['avg_steps']:.1f} ({'meets' if ok_steps else 'MISSES'})"
        )
    return lines


def plot(results: dict[str, dict[str, dict[str, Any]]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    metrics = (
        ("avg_steps", "mean steps"),
        ("outage_ratio", "outage ratio"),
        ("handovers_per_trial", "handovers / trial"),
    )
    scs = list(results)
    labels = list(next(iter(results.values())))
    w = 0.8 / len(labels)
    for ax, (key, title) in zip(axes, metrics, strict=True):
        for i, lab in enumerate(labels):
            ax.bar(np.arange(len(scs)) + i * w, [results[s][lab][key] for s in scs], w, label=lab)
        ax.set_xticks(np.arange(len(scs)) + w * (len(labels) - 1) / 2, scs)
        ax.set_title(title)
    axes[0].legend(fontsize=7)
    fig.suptitle("AP strategies, 20 eval trials (darwin eval, seed 1000)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument(
        "--policies",
        nargs="+",
        required=True,
        help="sN:best=PATH sN:learned=PATH ... (sN@SEED: a second set)",
    )
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--json", default=None)
    p.add_argument("--text", default=None)
    p.add_argument("--plot", default=None)
    args = p.parse_args()
    from edge.training import set_torch_threads

    set_torch_threads(1)
    paths: dict[str, dict[str, str]] = {}
    for spec in args.policies:
        key, path = spec.split("=", 1)
        sc, kind = key.split(":")
        paths.setdefault(sc, {})[kind] = path
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for sc, pp in paths.items():
        results[sc] = {}
        for label, kind, strategy, variant in ROWS:
            if kind in pp:
                scenario = sc.split("@")[0]  # "s2@1": S2, the seed-1 policies
                results[sc][label] = evaluate_row(
                    pp[kind], scenario, strategy, variant, args.trials, args.seed
                )
                print(
                    sc,
                    label,
                    {
                        k: results[sc][label][k]
                        for k in ("success_rate", "avg_steps", "outage_ratio", "handovers_per_trial")
                    },
                    flush=True,
                )
    text = table(results) + "\n" + "\n".join(verdicts(results)) + "\n"
    print(text)
    if args.json:
        Path(args.json).write_text(
            json.dumps({"trials": args.trials, "seed": args.seed, "results": results}, indent=1)
        )
    if args.text:
        Path(args.text).write_text(text)
    if args.plot:
        plot(results, args.plot)


if __name__ == "__main__":
    main()
