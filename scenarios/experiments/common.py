"""Helpers shared by `darwin train`, `darwin eval` and the Module 3 experiments (table5, table6, fig10, fig11, oracle)."""

from __future__ import annotations

import importlib.metadata
import platform
import sys
from dataclasses import asdict, dataclass
from typing import Any


class ArgError(ValueError):
    """A command-line value is out of range or inconsistent."""


def check_range(flag: str, value: float | int | None, lo: float, hi: float) -> None:
    if value is None:
        return
    if not (lo <= value <= hi) or value != value:
        raise ArgError(f"{flag} {value!r} out of range [{lo}, {hi}]")


def fail(prog: str, exc: BaseException) -> int:
    """One clear line naming the cause, exit code 2, no traceback."""
    from twin.scenario import ScenarioError

    if isinstance(exc, ScenarioError):
        msg = exc.problems[0] if len(exc.problems) == 1 else "; ".join(exc.problems)
    else:
        msg = str(exc) or type(exc).__name__
    known = (ArgError, ScenarioError, ValueError, OSError, KeyError)
    if not isinstance(exc, known):
        msg = f"{type(exc).__name__}: {msg}"
    print(f"{prog}: error: {msg}", file=sys.stderr)
    return 2


def versions() -> dict[str, Any]:
    out: dict[str, Any] = {"python": platform.python_version()}
    for pkg in ("torch", "numpy", "gymnasium", "pymunk", "darwin-edge"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


# ---------------------------------------------------------------------------------------------
# Experiment runner: train each configuration from scratch with the learner (edge.learner), for
# several seeds, then evaluate the best actor; report the training trials beside the evaluation.

DEFAULT_SEEDS = (0, 1, 2)
# Each configuration trains the way `darwin train` does (TD3, OU exploration noise 0.1), for at most
# DEFAULT_STEPS env steps, with a selection evaluation every EVAL_EVERY on SELECT_TRIALS held-out
# trials; it stops PATIENCE evaluations after the first 100 % with no collision, and the best actor
# is kept. 40 selection trials, not 10 or 20: a policy of true success 0.85 passes 40/40 with
# probability 0.15 %, 20/20 with 3.9 %, 10/10 with 20 % (docs/notes/2026-12-22-noise-sweep.md). The budget
# is 60,000, above darwin train's 40,000: the joint action (M AP outputs besides lv, av) learns
# slower, and with cover selection 2 of 6 learned-AP runs on S2 and S4 had not reached 95 % at 40,000
# (docs/notes/2026-12-22-cover-selection.md), so their comparison with best-SNR measured an unfinished
# policy. A configuration that reaches 100 % early stops there, so the cap costs only the
# configurations that need it.
DEFAULT_STEPS = 60_000
EVAL_EVERY = 2_500
SELECT_TRIALS = 40  # held-out trials of each selection evaluation during training
PATIENCE = 1  # evaluations after the first 100 % best before training stops
SPREAD_EVAL_TRIALS = 20  # after training: from the scenario's start to targets spread over the floor
PAPER_RUN_TRIALS = 3  # after training: the paper's one run (scenario start -> target), noise seeds
SELECT_MAX_STEPS = 800  # cap of a selection trial (edge.learner's default)
EVAL_SEED = 1000  # the evaluation's trials, as darwin eval draws them
EVAL_MAX_STEPS = 800  # cap of an evaluation trial (4x the longest S1-S4 route at full speed)
CACHE_DIR = "runs/experiments-cache"


def experiment_parser(prog: str, description: str) -> Any:
    import argparse

    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--json", default=None, help="write the result JSON here (and the table beside it, .txt)")
    p.add_argument("--plot", default=None, help="write the figure (PNG) here")
    p.add_argument(
        "--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS), help="training seeds (default 0 1 2)"
    )
    p.add_argument(
        "--steps",
        type=int,
        default=DEFAULT_STEPS,
        help=f"env steps of training per configuration and seed, at most (default {DEFAULT_STEPS})",
    )
    p.add_argument(
        "--eval-every", type=int, default=EVAL_EVERY, help="env steps between selection evaluations"
    )
    p.add_argument(
        "--eval-trials", type=int, default=SPREAD_EVAL_TRIALS, help="evaluation trials to spread targets"
    )
    p.add_argument("--algo", default="td3", help="ddpg | td3 | sac (edge.learner; default td3)")
    p.add_argument(
        "--ap-noise",
        type=float,
        default=None,
        help="exploration sigma of the AP outputs (edge.learner's ap_noise; default: the learner's noise)",
    )
    p.add_argument("--quick", action="store_true", help="a small version: 1 seed, 2,000 steps, 3 evaluations")
    p.add_argument(
        "--assoc-control",
        choices=["robot", "edge"],
        default="robot",
        help="who switches the AP: robot (via delivered commands, the live system) or edge (network-side)",
    )
    p.add_argument(
        "--cache",
        default=CACHE_DIR,
        help=f"one JSON per trained configuration and seed, reused across experiments (default {CACHE_DIR}; "
        "'none' to retrain)",
    )
    return p


@dataclass(frozen=True)
class Budget:
    seeds: tuple[int, ...]
    steps: int
    eval_every: int
    eval_trials: int
    algo: str
    cache: str | None
    ap_noise: float | None = None  # LearnerConfig.ap_noise (None: the same sigma as lv and av)


def resolve_budget(args: Any) -> Budget:
    """The run's budget from the shared flags (ArgError on values out of range)."""
    from edge.learner import ALGOS

    if args.algo not in ALGOS:
        raise ArgError(f"--algo {args.algo!r}: allowed {', '.join(ALGOS)}")
    seeds = tuple(args.seeds[:1]) if args.quick else tuple(args.seeds)
    steps = min(args.steps, 2_000) if args.quick else args.steps
    n_eval = min(args.eval_trials, 3) if args.quick else args.eval_trials
    check_range("--steps", steps, 1, 10_000_000)
    check_range("--eval-every", args.eval_every, 1, 10_000_000)
    check_range("--eval-trials", n_eval, 1, 10_000)
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ArgError(f"--seeds {list(args.seeds)}: need distinct seeds >= 0")
    cache = None if str(args.cache).lower() == "none" else str(args.cache)
    check_range("--ap-noise", args.ap_noise, 0.0, 2.0)
    return Budget(seeds, steps, min(args.eval_every, steps), n_eval, args.algo, cache, args.ap_noise)


def add_step(s: Any, reward: float, truncated: bool, info: dict[str, Any]) -> None:
    """Fold one env step's info into an `edge.training.TrialStats`."""
    s.steps += 1
    s.ret += reward
    s.ret_db += info["reward_terms"]["total_db"]
    s.outage_steps += int(info["outage"])
    s.handovers += int(info["handover"])
    s.safety_stops += int(info["safety_stop"])
    s.ap_steps[info["assoc"]] += 1
    s.arrived |= bool(info["arrived"])
    s.collided |= bool(info["collided"])
    s.truncated |= bool(truncated)


def _trial_recorder() -> Any:
    """A DarwinEnv that keeps the statistics of every trial it runs (the training trials)."""
    from edge.env import DarwinEnv
    from edge.training import TrialStats

    class RecordingEnv(DarwinEnv):
        def __init__(self, *a: Any, **kw: Any) -> None:
            super().__init__(*a, **kw)
            self.trials: list[dict[str, Any]] = []
            self._cur: Any = None

        def _close(self) -> None:
            if self._cur is not None and self._cur.steps > 0:
                self._cur.truncated |= not (self._cur.arrived or self._cur.collided)
                self.trials.append(self._cur.as_dict())
            self._cur = None

        def reset(self, **kw: Any) -> Any:
            self._close()
            out = super().reset(**kw)
            self._cur = TrialStats(ap_steps=[0] * self.core.n_aps)
            return out

        def step(self, action: Any) -> Any:
            obs, r, term, trunc, info = super().step(action)
            add_step(self._cur, r, trunc, info)
            if term or trunc:
                self._close()
            return obs, r, term, trunc, info

    return RecordingEnv


def config_key(core: Any, budget: Budget, seed: int) -> dict[str, Any]:
    """What a trained configuration is: the resolved env (not the flags), the learner budget, the seed."""
    from edge.learner import LearnerConfig

    learner = LearnerConfig()  # the exploration run_config trains with (LearnerConfig's defaults)
    key = {
        "scenario": core.scenario.name,
        "layout": [
            [b.id, round(b.cx_m, 6), round(b.cy_m, 6), round(b.w_m, 6), round(b.h_m, 6)] for b in core.layout
        ],
        "strategy": core.strategy,
        "omega": float(core.omega),
        "kappa": float(core.kappa),
        "outage_db": float(core.outage_db),
        # the rest of the env's config (strategy, omega, kappa, lambda resolved above)
        "config": {
            k: v
            for k, v in asdict(core.config).items()
            if k not in ("strategy", "omega", "kappa", "outage_db", "state_assoc")
        },
        "algo": budget.algo,
        "steps": budget.steps,
        "eval_every": budget.eval_every,
        "eval_trials": budget.eval_trials,
        "select_trials": SELECT_TRIALS,
        "select_targets": "cover",  # edge.training.cover_targets (version 2 drew them at random)
        "patience": PATIENCE,
        "noise": learner.noise,
        "noise_kind": learner.noise_kind,
        "ap_noise": budget.ap_noise,
        "seed": int(seed),
        # 5 (the learned strategy only, whose state gained the serving AP): state_assoc below;
        # 4: actor copies stopped drawing from training's RNG (3944eb4), so a seed trains another
        # trajectory than under 3; 3: cover selection targets; 2: random ones
        "version": 4,
    }
    rule = key["config"].get("ap_rule")
    if isinstance(rule, dict) and core.ap_rule is not None:
        rule["handover_weight"] = core.ap_rule.handover_weight  # resolved: the scenario's unless set
    if isinstance(rule, dict) and not rule.get("handover_weight"):
        rule.pop("handover_weight", None)  # off: the keys of before it (learned: version 5)
    if core.strategy != "learned" and isinstance(rule, dict):
        # closest / best ignore the handover rule: its fields added after version 4 stay out, so
        # that their configurations keep their version-4 keys
        rule.pop("outage_weight", None)
        rule.pop("handover_weight", None)
    if core.state_assoc:  # a key of its own (version 5: the serving AP in the state)
        key["state_assoc"] = True
        key["version"] = 5
    return key


def run_config(
    scenario: Any,
    budget: Budget,
    seed: int,
    *,
    train_layout: tuple[Any, ...] | None = None,
    eval_layout: tuple[Any, ...] | None = None,
    log: Any = print,
    **env_kw: Any,
) -> dict[str, Any]:
    """Train from scratch in the twin on `train_layout` under `env_kw` (edge.learner, `budget`),
    keep the best actor by the selection evaluations, then evaluate it on `eval_layout` (default
    the scenario's own): `budget.eval_trials` trials to targets spread over the floor and the paper's
    one run (start -> target). Returns the training trials' summary beside both evaluations.
    Cached by `config_key` under `budget.cache`."""
    import hashlib
    import json
    import time
    from pathlib import Path

    from edge.env import EnvConfig
    from edge.learner import LearnerConfig, make_learner
    from edge.training import evaluate, make_env, set_torch_threads, summarise

    set_torch_threads(1)
    # the paper's robots start connected (Sec. 5.1); with the live rule (closest AP) the S1/S3/S4
    # origin start is in AP1's outage and the robot never moves (docs/module3.md)
    env_kw.setdefault("initial_ap", "best")
    probe = make_env(scenario, train_layout, **env_kw)
    key = config_key(probe.core, budget, seed)
    cached = None
    if budget.cache:
        digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
        cached = Path(budget.cache) / f"{key['scenario'].lower()}-{digest}.json"
        if cached.is_file():
            out = json.loads(cached.read_text(encoding="utf-8"))
            if out.get("key") == key:
                log(f"  (cached: {cached})")
                return out
    rec_cls = _trial_recorder()
    made: list[Any] = []

    def factory() -> Any:
        # the learner's first env is its training env (recorded); later ones evaluate
        e = (
            rec_cls(scenario, train_layout, EnvConfig(**env_kw))
            if not made
            else make_env(scenario, train_layout, **env_kw)
        )
        made.append(e)
        return e

    t0 = time.perf_counter()
    cfg = LearnerConfig(algo=budget.algo, seed=int(seed), device="cpu", ap_noise=budget.ap_noise)
    learner = make_learner(factory, cfg)
    evals = learner.learn(
        budget.steps,
        eval_every=budget.eval_every,
        eval_trials=SELECT_TRIALS,
        eval_seed=500,
        eval_max_steps=SELECT_MAX_STEPS,
        patience=PATIENCE,
    )
    train_s = time.perf_counter() - t0
    policy = learner.export_policy(best=True)
    eval_env = make_env(scenario, eval_layout, **{**env_kw, "max_steps": EVAL_MAX_STEPS})
    spread = evaluate(policy, eval_env, budget.eval_trials, seed=EVAL_SEED)
    opts = [{"random_starts": False, "random_targets": False}] * PAPER_RUN_TRIALS
    paper = evaluate(policy, eval_env, PAPER_RUN_TRIALS, seed=seed + 10_000, options_list=opts)
    best_snr = None
    if eval_env.core.strategy == "learned":
        # the same actor with best-SNR's AP choice on the same trials: the learned choice's own
        # part of the outage, apart from where the actor drives (fig11's learned_vs_best)
        kw = {
            **env_kw,
            "max_steps": EVAL_MAX_STEPS,
            "strategy": "best",
            "state_assoc": eval_env.core.state_assoc,
        }
        best_env = make_env(scenario, eval_layout, **kw)
        best_snr = evaluate(policy, best_env, budget.eval_trials, seed=EVAL_SEED)["summary"]
    trials = made[0].trials
    out = {
        "key": key,
        "train": summarise(trials, eval_env.core.n_aps) if trials else None,
        "train_trials": len(trials),
        "env_steps": learner.env_steps,
        "best_env_steps": (learner.state.best or {}).get("env_steps"),
        "selection": [
            {k: r[k] for k in ("env_steps", "success_rate", "collisions", "avg_steps") if k in r}
            for r in evals
        ],
        "eval": spread["summary"],
        "eval_paper_run": paper["summary"],
        "eval_best_snr": best_snr,
        "train_s": train_s,
        "wall_s": time.perf_counter() - t0,
    }
    if cached is not None:
        cached.parent.mkdir(parents=True, exist_ok=True)
        learner.write_policy(cached.with_suffix(".pt"))  # the best actor, as the edge loads it
        out["policy"] = str(cached.with_suffix(".pt"))
        cached.write_text(json.dumps(out, indent=1, default=float), encoding="utf-8")
    return out


def run_grid(
    configs: dict[str, tuple[Any, dict[str, Any]]], budget: Budget, log: Any = print
) -> dict[str, dict[str, Any]]:
    """`run_config` for every configuration (name -> (scenario, keyword arguments)) and every seed
    of `budget`, seed by seed (so that a cut-short run has every configuration on its first seeds);
    per configuration the runs and their mean / std / min / max."""
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in configs}
    for seed in budget.seeds:
        for name, (scenario, kw) in configs.items():
            log(f"{name}: seed {seed} ...")
            r = run_config(scenario, budget, seed, log=log, **kw)
            train_steps = (r["train"] or {}).get("avg_steps", float("nan"))
            log(
                f"{name}: seed {seed}: eval success {r['eval']['success_rate']:.2f}, steps "
                f"{r['eval']['avg_steps']:.1f}; train trials {r['train_trials']}, steps {train_steps:.1f} "
                f"({r['env_steps']} env steps, {r['wall_s']:.0f} s)"
            )
            runs[name].append(r)
    return {name: {"runs": rs, "stats": aggregate(rs)} for name, rs in runs.items()}


SUMMARY_KEYS = (
    "success_rate",
    "collisions",
    "avg_steps",
    "avg_step_reward_db",
    "outage_ratio",
    "handovers_per_trial",
)


def aggregate(runs: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per part (train, eval, eval_paper_run) and quantity: mean, std (population), min, max, n."""
    import numpy as np

    out: dict[str, dict[str, dict[str, float]]] = {}
    for part in ("train", "eval", "eval_paper_run"):
        q: dict[str, dict[str, float]] = {}
        for k in (*SUMMARY_KEYS, "ap_share"):
            if k == "ap_share":
                vals = [r[part][k][0] for r in runs if r.get(part)]
                name = "ap1_share"
            else:
                vals = [float(r[part][k]) for r in runs if r.get(part)]
                name = k
            if vals:
                a = np.asarray(vals, dtype=float)
                q[name] = {
                    "mean": float(a.mean()),
                    "std": float(a.std()),
                    "min": float(a.min()),
                    "max": float(a.max()),
                    "n": len(vals),
                }
        out[part] = q
    return out


def ms(stats: dict[str, Any], part: str, key: str, fmt: str = "{:.1f}") -> str:
    """'mean ± std' of one aggregated quantity, or '-'."""
    s = stats.get(part, {}).get(key)
    if not s:
        return "-"
    return f"{fmt.format(s['mean'])} ± {fmt.format(s['std'])}"


def mean_of(stats: dict[str, Any], part: str, key: str) -> float | None:
    s = stats.get(part, {}).get(key)
    return None if not s else float(s["mean"])


def rel_change(a: float | None, b: float | None) -> float | None:
    """100 (a - b) / |b|, or None."""
    return None if a is None or b is None or b == 0 else 100.0 * (a - b) / abs(b)


def verdict(ours: float | None, paper: float) -> str:
    """Does the paper's direction reproduce, and by how much of its size?"""
    if ours is None:
        return "n/a"
    same = (ours > 0) == (paper > 0) and ours != 0
    return f"{'reproduces' if same else 'does NOT reproduce'} ({ours:+.1f}% vs paper {paper:+.1f}%)"


def write_text(json_path: str | None, text: str) -> None:
    """The printed table beside the JSON (same name, .txt)."""
    if not json_path:
        return
    from pathlib import Path

    p = Path(json_path).with_suffix(".txt")
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text + "\n", encoding="utf-8")


def pct(ours: float, paper: float) -> float | None:
    return None if paper == 0 else 100.0 * (ours - paper) / abs(paper)


def write_json(path: str | None, obj: Any) -> None:
    if not path:
        return
    import json
    from pathlib import Path

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(obj, indent=1, default=float), encoding="utf-8")


def text_table(header: list[str], rows: list[list[Any]]) -> str:
    cells = [[f"{c:.3f}" if isinstance(c, float) else str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(header)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    return "\n".join(
        [line, "-" * len(line)]
        + ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    )


# Why our tables differ from the paper's (docs/module3.md, "Experiments"); printed under each table.
REASONS = (
    "why ours differ: (1) the paper's step counts (657-1100 for a 2 m run, >= 84 steps at 0.22 m/s) "
    "can only be averages over training trials including failures and timeouts; 'ours' are "
    "evaluation trials of a trained policy, 'train' the averages over every training trial "
    "(capped at 400 steps, random starts and targets, exploration on); (2) our RF maps are synthetic campaigns calibrated to Table 4's statistics, not the lab's "
    "measurements, so outage regions differ in shape; (3) our reward/step is f_NV + omega (Omega_dB + "
    "Phi_dB) per step, the paper's scale, while training uses Omega normalised by 25 dB."
)


def diff_line(label: str, ours: dict[str, float], paper: dict[str, float]) -> str:
    """One line: each quantity as ours vs paper and the relative difference."""
    parts = []
    for k, p in paper.items():
        o = ours[k]
        d = pct(o, p)
        parts.append(f"{k} {o:.3g} vs {p:.3g} ({d:+.0f}%)" if d is not None else f"{k} {o:.3g} vs {p:.3g}")
    return f"{label}: " + ", ".join(parts)


PAPER_PANELS = [
    ("steps", "avg_steps", "steps"),
    ("reward", "avg_step_reward_db", "reward / step (dB scale)"),
    ("outage", "outage_ratio", "outage ratio"),
]


def plot_vs_paper(results: dict[str, Any], title: str, path: str, log_steps: bool = False) -> None:
    """Steps, reward and outage panels: per row of `results` that has the paper's numbers, the
    paper's bar beside ours over the training trials and over the evaluation (mean, whiskers: std
    over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [n for n, r in results.items() if "paper" in r]
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, len(PAPER_PANELS), figsize=(12, 3.4))
    for ax, (q, key, label) in zip(axes, PAPER_PANELS, strict=True):
        ax.bar(x - 0.27, [results[n].get("paper", {}).get(q, 0.0) for n in names], 0.27, label="paper")
        for off, part, lab in ((0.0, "train", "ours: training trials"), (0.27, "eval", "ours: eval")):
            st = [results[n]["stats"][part].get(key) for n in names]
            means = [s["mean"] if s else 0.0 for s in st]
            errs = [s["std"] if s else 0.0 for s in st]
            ax.bar(x + off, means, 0.27, yerr=errs, capsize=3, label=lab)
        ax.set_xticks(x, names)
        ax.set_title(label)
        if log_steps and key == "avg_steps":
            ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
