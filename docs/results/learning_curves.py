"""Learning curves of `darwin train` runs: success and return against env steps, mean and band
(min..max) over seeds, one column per scenario; plus a JSON and a text table.

    python docs/results/learning_curves.py --runs docs/results/train_runs/ou-40k --algo td3 --scenarios s1,s2,s3,s4 \
        --seeds 0,1,2 --out docs/results/learning_curves --oracle docs/results/oracle20.json

Reads `<runs>/<scenario>-<algo>-seed<S>.ckpt.evals.jsonl` (one JSON line per evaluation, written by
`darwin train`) and, where present, `<runs>/<scenario>-<algo>-seed<S>.eval.json` (`darwin eval
--trials 20 --json`, the held-out result). Missing runs are skipped and listed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default="runs")
    p.add_argument("--algo", default="td3")
    p.add_argument("--scenarios", default="s1,s2,s3,s4")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--out", default="docs/results/learning_curves")
    p.add_argument(
        "--oracle",
        default=None,
        help="`darwin experiment oracle --eval-trials 20 --json` output: adds the geometric bound of "
        "the same 20 trials (plain A*) and steps / bound",
    )
    args = p.parse_args()
    runs = Path(args.runs)
    scen = args.scenarios.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    data: dict[str, dict[int, list[dict]]] = {}
    evals: dict[str, dict[int, dict]] = {}
    missing = []
    for s in scen:
        for seed in seeds:
            stem = runs / f"{s}-{args.algo}-seed{seed}"
            f = Path(str(stem) + ".ckpt.evals.jsonl")
            if not f.is_file():
                missing.append(f.name)
                continue
            data.setdefault(s, {})[seed] = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
            e = Path(str(stem) + ".eval.json")
            if e.is_file():
                evals.setdefault(s, {})[seed] = json.loads(e.read_text())["summary"]

    bounds: dict[str, float] = {}
    if args.oracle:
        for r in json.loads(Path(args.oracle).read_text())["results"]:
            bounds[r["scenario"].lower()] = r["plain"]["spread"]["bound_steps"]

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(scen), figsize=(4 * len(scen), 6), squeeze=False, sharex=True)
    summary: dict[str, dict] = {}
    for j, s in enumerate(scen):
        runs_s = data.get(s, {})
        if not runs_s:
            continue
        steps = sorted({r["env_steps"] for rows in runs_s.values() for r in rows})
        for i, key in enumerate(("success_rate", "avg_return")):
            # carry each run's last value forward so that early-stopped runs keep their final level
            mat = []
            for rows in runs_s.values():
                by = {r["env_steps"]: r[key] for r in rows}
                last, col = np.nan, []
                for st in steps:
                    last = by.get(st, last)
                    col.append(last)
                mat.append(col)
            m = np.array(mat, dtype=float)
            ax = axes[i][j]
            ax.plot(steps, np.nanmean(m, axis=0), label=f"mean of {len(runs_s)} seeds")
            ax.fill_between(steps, np.nanmin(m, axis=0), np.nanmax(m, axis=0), alpha=0.25, label="min..max")
            ax.set_title(f"{s.upper()} {args.algo}" if i == 0 else "")
            ax.set_ylabel("eval success" if key == "success_rate" else "eval return / trial")
            if i == 1:
                ax.set_xlabel("env steps")
            ax.grid(alpha=0.3)
        axes[0][j].legend(fontsize=7)
        summary[s] = {
            str(seed): {
                "best_env_steps": next(
                    (
                        r["env_steps"]
                        for r in rows
                        if r.get("best")
                        and r
                        == max(rows, key=lambda x: (x["success_rate"], -x["collisions"], -x["avg_steps"]))
                    ),
                    None,
                ),
                "first_95_env_steps": next(
                    (r["env_steps"] for r in rows if r["success_rate"] >= 0.95 and r["collisions"] == 0), None
                ),
                "env_steps": rows[-1]["env_steps"],
                "wall_s": rows[-1]["wall_s"],
                "eval": evals.get(s, {}).get(seed),
            }
            for seed, rows in runs_s.items()
        }
    fig.suptitle("darwin train from scratch (held-out selection trials, seed 500)")
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out.with_suffix(".png"), dpi=110)
    Path(str(out) + ".json").write_text(
        json.dumps(
            {"algo": args.algo, "runs": summary, "oracle_bound_steps": bounds, "missing": missing}, indent=1
        )
    )
    lines = [
        f"{'scenario':<8} {'seed':>4} {'95% at':>7} {'steps':>6} {'wall s':>7} {'eval ok':>7} {'coll':>4} "
        f"{'avg steps':>9} {'bound':>6} {'/ bound':>7}"
    ]
    for s, by_seed in summary.items():
        for seed, r in by_seed.items():
            e = r["eval"] or {}
            lines.append(
                f"{s:<8} {seed:>4} {r['first_95_env_steps'] or '-':>7} {r['env_steps']:>6} {r['wall_s']:>7.0f} "
                f"{e.get('success_rate', float('nan')):>7.2f} {e.get('collisions', '-'):>4} "
                f"{e.get('avg_steps', float('nan')):>9.1f} {bounds.get(s, float('nan')):>6.1f} "
                f"{e.get('avg_steps', float('nan')) / bounds.get(s, float('nan')):>7.2f}"
            )
    if missing:
        lines.append("missing: " + ", ".join(missing))
    Path(str(out) + ".txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
