"""Training from scratch, per algorithm and network size, measured side by side in one run.

    .venv/bin/python benchmarks/bench_train.py [--scenario s2] [--steps 30000] [--seed 0]
    .venv/bin/python benchmarks/bench_train.py --quick     # 2 small variants, 3,000 steps (a smoke run)

For each variant (edge.learner.LearnerConfig: td3 / sac at [256, 256], ddpg at the paper's
3 x 500 and at [256, 256]) it trains from scratch for --steps env steps on the scenario with
`darwin train`'s settings, evaluates on 20 held-out trials every --eval-every steps and prints:

- env steps to reach 95 % success with 0 collisions (the first evaluation that does; "-" if none);
- ms per gradient update, measured alone on a filled buffer (median of 5 blocks of 50);
- wall time of the run and the best evaluation (success, mean steps).

The variants run one after another in the same process (1 torch thread), so they share the
machine's load alike; the load average is printed with every row. The suite never runs this.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from machine import print_machine

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from edge.env import DarwinEnv  # noqa: E402
from edge.learner import LearnerConfig, make_learner  # noqa: E402
from twin.scenario import load_scenario  # noqa: E402

VARIANTS = {
    "td3 256x256": LearnerConfig(algo="td3"),
    "sac 256x256": LearnerConfig(algo="sac"),
    "ddpg 500x500x500 (paper)": LearnerConfig.paper_ddpg(),
    "ddpg 256x256": LearnerConfig(algo="ddpg", noise=0.1),
    "td3 500x500x500": LearnerConfig(algo="td3", net_arch=(500, 500, 500)),
}
QUICK = {
    "td3 64x64": LearnerConfig(algo="td3", net_arch=(64, 64)),
    "ddpg 64x64": LearnerConfig(algo="ddpg", net_arch=(64, 64), noise=0.1),
}


def load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def ms_per_update(learner: object, n: int = 50, blocks: int = 5) -> float:
    """Gradient steps alone on the learner's filled buffer (SB3's train())."""
    model = learner.model  # type: ignore[attr-defined]
    times = []
    for _ in range(blocks):
        t = time.perf_counter()
        model.train(gradient_steps=n, batch_size=model.batch_size)
        times.append((time.perf_counter() - t) / n * 1e3)
    return statistics.median(times)


def main() -> None:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="s2")
    p.add_argument("--steps", type=int, default=30_000, help="env steps per variant")
    p.add_argument("--eval-every", type=int, default=2_500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", default=None, help="comma-separated variant names (default: all)")
    p.add_argument("--quick", action="store_true", help="two small variants, 3,000 steps, eval every 1,000")
    args = p.parse_args()
    torch.set_num_threads(1)
    variants = QUICK if args.quick else VARIANTS
    steps, every = (3_000, 1_000) if args.quick else (args.steps, args.eval_every)
    if args.only:
        names = [n.strip() for n in args.only.split(",")]
        variants = {n: variants[n] for n in names}
    scenario = load_scenario(args.scenario)
    print(
        f"{scenario.name}: {steps} env steps per variant, eval every {every} on 20 held-out trials, seed {args.seed}"
    )
    head = f"{'variant':<26} {'steps to 95%':>12} {'ms/update':>9} {'wall s':>7} {'best ok':>7} {'best steps':>10}  load"
    print(head)
    print("-" * len(head))
    for name, cfg in variants.items():
        from dataclasses import replace

        learner = make_learner(lambda: DarwinEnv(scenario), replace(cfg, seed=args.seed))
        t = time.perf_counter()
        rows = learner.learn(steps, eval_every=every, eval_trials=20)
        wall = time.perf_counter() - t
        hit = next((r["env_steps"] for r in rows if r["success_rate"] >= 0.95 and r["collisions"] == 0), None)
        ms = ms_per_update(learner)
        best = learner.state.best or {}
        print(
            f"{name:<26} {hit if hit is not None else '-':>12} {ms:>9.2f} {wall:>7.0f} "
            f"{best.get('success_rate', 0):>7.2f} {best.get('avg_steps', 0):>10.1f}  {load()}",
            flush=True,
        )


if __name__ == "__main__":
    main()
