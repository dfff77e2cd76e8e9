"""`darwin experiment baselines`: a learned policy against a greedy controller and the A* oracle.

Reaching random targets is a weak test on these floors: a greedy turn-to-target controller (turn
towards the target, drive when roughly facing it; `greedy_command`) reaches most of them, since
most straight lines from the start are free. So each floor is judged on two target sets:

- `spread`: the `darwin eval` targets from the scenario's start (edge.training.eval_targets, seed
  1000), trial for trial;
- `detour`: free-floor start and target pairs whose straight line passes through a shelf grown by
  the planner's clearance (edge.training.detour_trials, `darwin eval --targets detour`): a
  controller that does not plan around shelves parks at the safety stop. (From the scenario's
  start no free-floor target needs a detour on S1-S4: the shelves stand in the corners.)

Three controllers drive each trial through the same twin env (the policy's AP strategy, link rule
and safety stop; odometry as the edge sees it): the shipped policy (or `--policy`), `greedy`, and
`oracle`: pure pursuit along the retrainer's warm-start A* (edge.retrain_plan.LayoutPlanner: 10 cm
more room around shelves than the safety clearance, pure pursuit cuts corners into the safety
stop otherwise, and a cost on floor where the likely AP is in outage). The bound of a trial is
the shortest A* path at the safety clearance (edge.planner.Planner). Reported per set:
success, collisions, timeouts, mean steps (a timeout counts its cap), steps against the A* bound
on the trials it finished, and the network terms: outage ratio and handovers.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.experiments.common import ArgError, check_range, text_table, write_json

CONTROLLERS = ("policy", "greedy", "oracle")
TARGET_SETS = ("spread", "detour")


def greedy_command(
    x_m: float, y_m: float, yaw_rad: float, target: Any, lv_max_mps: float, av_max_radps: float
) -> tuple[float, float]:
    """Turn-to-target: edge.planner's pure pursuit with the target as the only waypoint."""
    from edge.planner import pursuit_command

    lv, av, _ = pursuit_command(
        np.array([[target.x_m, target.y_m]]), 0, x_m, y_m, yaw_rad, lv_max_mps, av_max_radps
    )
    return lv, av


def _act_fn(kind: str, core: Any, policy: Any, rid: str, planner: Any, roomy: Any) -> Any:
    """An act(obs batch) for `run_trial`; greedy and oracle read the robot's odometry and target."""
    from edge.policy import encode_action

    if kind == "policy":
        return policy.raw
    state: dict[str, Any] = {"path": None, "idx": 0}  # one act per trial: planned at its first step

    def act(obs: np.ndarray) -> np.ndarray:
        from edge.planner import pursuit_command

        r = core.robot(rid)
        p = r.odom_pose
        if kind == "greedy":
            lv, av = greedy_command(p.x_m, p.y_m, p.yaw_rad, r.target, core.lv_max_mps, core.av_max_radps)
        else:
            if state["path"] is None:
                path = roomy.plan(p, r.target)  # None: no path with the extra room
                state["path"] = path if path is not None else planner.plan(p, r.target)[0]
            lv, av, state["idx"] = pursuit_command(
                state["path"], state["idx"], p.x_m, p.y_m, p.yaw_rad, core.lv_max_mps, core.av_max_radps
            )
        ap = int(np.argmax(r.snr_db))
        return encode_action(lv, av, ap, core.n_aps, core.lv_max_mps, core.av_max_radps)[None].astype(
            np.float32
        )

    return act


def run_scenario(name: str, policy_path: Path, n_trials: int, seed: int) -> dict[str, Any]:
    from edge.planner import Planner
    from edge.policy import Policy
    from edge.retrain import RetrainSettings
    from edge.retrain_plan import LayoutPlanner
    from edge.training import detour_trials, eval_targets, make_env, run_trial
    from twin.scenario import load_scenario

    sc = load_scenario(name)
    policy = Policy.load(policy_path)
    m = policy.meta
    env = make_env(
        sc,
        strategy=policy.strategy,
        omega=m.get("omega"),
        kappa=m.get("kappa"),
        outage_db=m.get("outage_db"),
        ap_rule=policy.ap_rule,
        state_assoc=policy.state_assoc,
    )
    core = env.core
    if core.obs_dim != policy.obs_dim or core.n_aps != policy.n_aps:
        raise ArgError(
            f"{policy_path}: policy expects {policy.obs_dim} state values / {policy.n_aps} APs, "
            f"scenario {sc.name} gives {core.obs_dim} / {core.n_aps}"
        )
    rid = sc.robots[0].id
    planner = Planner(core)  # the bound: the shortest path at the safety clearance
    roomy = LayoutPlanner(core, RetrainSettings())  # what the oracle drives (module docstring)
    lv_step = sc.robot_model.lv_max_mps * sc.dt_s
    sets = {
        "spread": [
            {"starts": {rid: o["starts"][rid]}, "targets": {rid: o["targets"][rid]}}
            for o in eval_targets(core, n_trials, seed)
        ],
        "detour": detour_trials(core, n_trials, seed),
    }
    out: dict[str, Any] = {"scenario": sc.name, "policy": str(policy_path), "strategy": core.strategy}
    from tqdm import tqdm

    bar = tqdm(
        total=sum(len(v) for v in sets.values()) * len(CONTROLLERS), desc=sc.name, unit="trial", leave=False
    )
    for set_name, opts in sets.items():
        trials = []
        for k, o in enumerate(opts):
            start, target = o["starts"][rid], o["targets"][rid]
            _, path_m = planner.plan(start, target)
            row: dict[str, Any] = {
                "target": [target.x_m, target.y_m],
                "straight_m": math.hypot(target.x_m - start.x_m, target.y_m - start.y_m),
                "path_m": path_m,
                "bound_steps": math.ceil(max(path_m - sc.robot_model.target_radius_m, 0.0) / lv_step),
            }
            for kind in CONTROLLERS:
                act = _act_fn(kind, core, policy, rid, planner, roomy)
                stats = run_trial(core, act, seed=seed + k, options=o)
                row[kind] = stats[rid].as_dict()
                bar.update()
            trials.append(row)
        out[set_name] = {"trials": trials, "summary": summarise(trials)}
    bar.close()
    return out


def summarise(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Per controller: `darwin eval`'s summary (edge.training.summarise: success, collisions,
    timeouts, mean steps, outage, handovers, ...) and steps against the A* bound on the trials it
    finished (summed steps over summed bounds, and how many)."""
    from edge.training import summarise as eval_summary

    out: dict[str, Any] = {"trials": len(trials)}
    if not trials:
        return out  # S1 has no shelves: no pair needs a detour
    n_aps = len(trials[0][CONTROLLERS[0]]["ap_share"])
    for c in CONTROLLERS:
        done = [t for t in trials if t[c]["arrived"]]
        bound = sum(t["bound_steps"] for t in done)
        out[c] = {
            **eval_summary([t[c] for t in trials], n_aps),
            "arrived": len(done),
            "steps_vs_bound": (sum(t[c]["steps"] for t in done) / bound) if bound else None,
        }
    return out


def table(results: list[dict[str, Any]]) -> str:
    rows = []
    for r in results:
        for s in TARGET_SETS:
            sm = r[s]["summary"]
            if not sm["trials"]:
                rows.append([r["scenario"], f"{s} (0)", "no pair needs one", *["-"] * 8])
                continue
            for c in CONTROLLERS:
                x = sm[c]
                vb = x["steps_vs_bound"]
                rows.append(
                    [
                        r["scenario"],
                        f"{s} ({sm['trials']})",
                        c,
                        f"{x['success_rate']:.2f}",
                        x["collisions"],
                        x["timeouts"],
                        f"{x['avg_steps']:.1f}",
                        f"{vb:.2f} ({x['arrived']})" if vb is not None else "-",
                        f"{x['outage_ratio']:.3f}",
                        f"{x['handovers_per_trial']:.2f}",
                        f"{x['safety_stops_per_trial']:.1f}",
                    ]
                )
    header = [
        "scen.",
        "targets",
        "controller",
        "success",
        "coll.",
        "timeouts",
        "mean steps",
        "steps/bound (n)",
        "outage",
        "handovers",
        "safety stops",
    ]
    return text_table(header, rows)


def plot(results: list[dict[str, Any]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    parts = [(r, s) for r in results for s in TARGET_SETS if r[s]["summary"]["trials"]]
    labels = [f"{r['scenario']}\n{s}" for r, s in parts]
    x = np.arange(len(labels))
    w = 0.8 / len(CONTROLLERS)
    for i, c in enumerate(CONTROLLERS):
        sm = [r[s]["summary"][c] for r, s in parts]
        off = x + (i - (len(CONTROLLERS) - 1) / 2) * w
        axes[0].bar(off, [v["success_rate"] for v in sm], w, label=c)
        axes[1].bar(off, [v["steps_vs_bound"] or 0.0 for v in sm], w, label=c)
        axes[2].bar(off, [v["outage_ratio"] for v in sm], w, label=c)
    axes[1].axhline(1.1, color="k", lw=0.8, ls="--")
    for ax, title in zip(
        axes, ("success", "steps / A* bound (trials finished)", "outage ratio"), strict=True
    ):
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_title(title, fontsize=10)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(
        prog="darwin experiment baselines", description="a policy against greedy and the A* oracle"
    )
    p.add_argument("--scenarios", nargs="+", default=["s1", "s2", "s3", "s4"])
    p.add_argument(
        "--policy",
        default=None,
        help="policy file (one scenario only; default scenarios/policies/<scenario>.pt)",
    )
    p.add_argument("--trials", type=int, default=20, help="trials per target set")
    p.add_argument("--seed", type=int, default=1000, help="seed of the targets (darwin eval's default)")
    p.add_argument("--quick", action="store_true", help="S2 only, 3 trials per set")
    p.add_argument("--json", default=None, help="write the result JSON here (and the table beside it, .txt)")
    p.add_argument("--plot", default=None, help="write the figure (PNG) here")
    args = p.parse_args(argv)
    check_range("--trials", args.trials, 1, 1000)
    from twin.scenario import SHIPPED_DIR, load_scenario

    names = ["s2"] if args.quick else [s.lower() for s in args.scenarios]
    for name in names:
        load_scenario(name)  # an unknown scenario is named before any trial runs
    n = 3 if args.quick else args.trials
    if args.policy and len(names) != 1:
        raise ArgError(f"--policy names one file for {len(names)} scenarios: give one scenario")
    results = []
    for name in names:
        pol = Path(args.policy) if args.policy else SHIPPED_DIR / "policies" / f"{name}.pt"
        if not pol.is_file():
            raise ArgError(f"no policy file {pol} for scenario {name}")
        results.append(run_scenario(name, pol, n, args.seed))
    text = table(results)
    print("baselines: the policy, greedy turn-to-target and A* + pure pursuit, in the twin env")
    print(text)
    print(
        "steps/bound: summed steps over summed A* bounds on the trials the controller finished (n); "
        "a timeout counts its cap in the mean steps"
    )
    write_json(args.json, {"experiment": "baselines", "results": results})
    if args.json:
        Path(args.json).with_suffix(".txt").write_text(text + "\n", encoding="utf-8")
    if args.plot:
        plot(results, args.plot)
    return 0
