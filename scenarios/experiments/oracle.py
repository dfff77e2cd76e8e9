"""`darwin experiment oracle`: an RF-aware planner baseline, the lower bound DDPG is measured against.

A* on the twin's occupancy grid (0.05 m cells; a cell is blocked if the robot centre there would be
within the 25 cm safety distance of a wall or shelf, so the path never trips the safety stop), with
a per-metre cost of 1 + beta x [best mean SNR < lambda] + alpha x (1 - SNR_unit(best)): it trades a
longer path for staying out of outage and in strong coverage. Two numbers per scenario:

- `bound_steps`: (path length - arrival radius) / (lv_max x dt), the fewest steps any controller
  can take on it, up to the grid's snapping (a robot that starts and stops off the cell centres
  may beat it by a few steps);
- `executed`: the path driven through the training environment (same link rule, safety stop and
  best-SNR AP allocation) by a pure-pursuit controller: steps, outage ratio and reward.

A plain A* (alpha = beta = 0) is reported beside it. Trials: the scenario's own run (start ->
target), then `--eval-trials` targets spread over the floor from the same start, drawn exactly as
`darwin eval` draws them (edge.training.eval_targets, seed 1000), so a policy's `darwin eval` result
can be set beside these numbers trial for trial.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from scenarios.experiments.common import add_step, experiment_parser, text_table, write_json

_PLANNERS: dict[tuple[int, float, float], Any] = {}


def plan(env: Any, start: Any, target: Any, alpha: float, beta: float) -> tuple[np.ndarray, float]:
    """Waypoints (N, 2) from start to target and the path length in metres (edge.planner.Planner)."""
    from edge.planner import Planner

    key = (id(env.core), alpha, beta)
    if key not in _PLANNERS:
        _PLANNERS[key] = Planner(env.core, alpha=alpha, beta=beta)
    return _PLANNERS[key].plan(start, target)


def drive(
    env: Any, start: Any, target: Any, path: np.ndarray, seed: int, lookahead_m: float = 0.25
) -> dict[str, Any]:
    """Pure pursuit along `path` through the environment (best-SNR AP)."""
    from edge.planner import pursuit_command
    from edge.policy import encode_action
    from edge.training import TrialStats

    core = env.core
    env.reset(seed=seed, options={"start": start, "target": target})
    s = TrialStats(ap_steps=[0] * core.n_aps)
    idx = 0
    while True:
        pose = core.robot(env.robot_id).pose
        lv, av, idx = pursuit_command(
            path, idx, pose.x_m, pose.y_m, pose.yaw_rad, core.lv_max_mps, core.av_max_radps, lookahead_m
        )
        a = encode_action(lv, av, 0, core.n_aps, core.lv_max_mps, core.av_max_radps)
        _, r, term, trunc, info = env.step(a)
        add_step(s, r, trunc, info)
        if term or trunc:
            return s.as_dict()


def run_scenario(name: str, seed: int, n_spread: int) -> dict[str, Any]:
    from edge.training import eval_targets, make_env
    from twin.scenario import load_scenario

    sc = load_scenario(name)
    env = make_env(sc, strategy="best", initial_ap="best")  # the paper: robots start connected
    rob = sc.robots[0]
    out: dict[str, Any] = {"scenario": sc.name}
    lv_step = sc.robot_model.lv_max_mps * sc.dt_s
    r_arrive = sc.robot_model.target_radius_m
    runs = [(rob.start, rob.target)] + [
        (o["starts"][rob.id], o["targets"][rob.id]) for o in eval_targets(env.core, n_spread, 1000)
    ]
    for label, alpha, beta in (("plain", 0.0, 0.0), ("rf_aware", 2.0, 5.0)):
        trials = []
        for k, (start, target) in enumerate(runs):
            path, length = plan(env, start, target, alpha, beta)
            ex = drive(env, start, target, path, seed + k)
            bound = math.ceil(max(length - r_arrive, 0.0) / lv_step)
            trials.append({"path_m": length, "bound_steps": bound, "executed": ex})
        out[label] = {
            "scenario_run": trials[0],
            "spread": {
                "trials": len(trials) - 1,
                "bound_steps": float(np.mean([t["bound_steps"] for t in trials[1:]])) if n_spread else None,
                "executed_steps": float(np.mean([t["executed"]["steps"] for t in trials[1:]]))
                if n_spread
                else None,
                "outage_ratio": float(np.mean([t["executed"]["outage_ratio"] for t in trials[1:]]))
                if n_spread
                else None,
                "success_rate": float(np.mean([t["executed"]["arrived"] for t in trials[1:]]))
                if n_spread
                else None,
            },
            "trials": trials,
        }
    return out


def main(argv: list[str]) -> int:
    p = experiment_parser("darwin experiment oracle", "RF-aware A* planner baseline")
    args = p.parse_args(argv)
    names = ["s1", "s2"] if args.quick else ["s1", "s2", "s3", "s4"]
    n_spread = min(args.eval_trials, 3) if args.quick else args.eval_trials
    results = [run_scenario(n, args.seeds[0], n_spread) for n in names]  # seeds[0] drives the env resets
    rows = []
    for r in results:
        for label in ("plain", "rf_aware"):
            run = r[label]["scenario_run"]
            e = run["executed"]
            sp = r[label]["spread"]
            rows.append(
                [
                    r["scenario"],
                    label,
                    round(run["path_m"], 2),
                    run["bound_steps"],
                    e["steps"],
                    e["outage_ratio"],
                    e["return_db"] / max(e["steps"], 1),
                    e["arrived"],
                    sp["bound_steps"] if sp["bound_steps"] is not None else "-",
                    sp["executed_steps"] if sp["executed_steps"] is not None else "-",
                    sp["success_rate"] if sp["success_rate"] is not None else "-",
                ]
            )
    print("oracle: A* on the twin (plain / RF-aware), driven through the env by pure pursuit")
    print(
        text_table(
            [
                "scenario",
                "planner",
                "path m",
                "bound",
                "steps",
                "outage",
                "reward/step dB",
                "arrived",
                f"spread({n_spread}) bound",
                "spread steps",
                "spread ok",
            ],
            rows,
        )
    )
    print(
        "paper Table 5 averages 657-1100 steps per trial on these floors; the geometric lower bound of "
        "the scenario run is the 'bound' column, so most of the paper's steps are not path length "
        "(docs/module3.md discusses why)."
    )
    write_json(args.json, {"experiment": "oracle", "results": results})
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        labels = [f"{r[0]}\n{r[1]}" for r in rows]
        ax.bar(labels, [r[4] for r in rows], label="executed")
        ax.bar(labels, [r[3] for r in rows], alpha=0.6, label="bound")
        ax.set_ylabel("steps")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
    return 0
