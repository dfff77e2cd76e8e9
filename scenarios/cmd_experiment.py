"""`darwin experiment NAME ...`: each experiment is a module `scenarios.experiments.NAME` with `main(argv)`."""

from __future__ import annotations

import importlib
import sys

EXPERIMENTS = {
    "fig9": "IoU of laser and camera detection along a trajectory through S2 (Sec. 5.3)",
    "table5": "S1-S4 with best-SNR AP, omega = kappa = 1 (Table 5)",
    "table6": "S2 with lambda = 5, 10, 15 dB (Table 6)",
    "fig10": "twin/world discrepancy: shifted or scaled obstacles (Fig. 10)",
    "fig11": "closest vs best AP, omega = 2, kappa = 2, learned (Fig. 11a)",
    "fig12": "accuracy against end-to-end overhead (Fig. 12)",
    "oracle": "RF-aware A* planner: the lower bound on steps",
    "baselines": "a policy against greedy turn-to-target and the A* oracle, on spread and detour targets",
}


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        rows = "\n".join(f"  {k:<9} {v}" for k, v in EXPERIMENTS.items())
        print(f"usage: darwin experiment NAME [--json OUT] [--plot PNG] ...\n\nexperiments:\n{rows}")
        return 0
    name = argv[0]
    if name not in EXPERIMENTS:
        print(
            f"darwin experiment: unknown experiment {name!r}; known: {', '.join(EXPERIMENTS)}",
            file=sys.stderr,
        )
        return 2
    try:
        module = importlib.import_module(f"scenarios.experiments.{name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"scenarios.experiments.{name}":
            raise
        print(f"darwin experiment {name}: not built yet", file=sys.stderr)
        return 2
    try:
        return int(module.main(argv[1:]) or 0)
    except SystemExit:
        raise
    except Exception as exc:  # noqa: BLE001 - every failure becomes one line naming the cause, exit 2
        from scenarios.experiments.common import fail

        return fail(f"darwin experiment {name}", exc)
