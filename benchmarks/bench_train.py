"""Training throughput (issue #6): DDPG updates/s, env steps/s while training, full-run wall time.

    .venv/bin/python benchmarks/bench_train.py [--rounds 5] [--updates 20] [--trials 1] [--max-steps 200]
    .venv/bin/python benchmarks/bench_train.py --full     # also RUN `darwin train --trials 100` as timed

1. Levers, ms per update of the 3 x 500 actor + critic (batch 128), measured in interleaved rounds
   (one block of each variant per round, median over rounds) so that the other engineers' load
   hits every variant alike. The baseline is the pre-issue-#6 update, kept here verbatim
   (`legacy_update`: fp32, Adam's per-tensor loop, the critic's weight gradients of the actor loss,
   a per-tensor Polyak loop).
2. Training with the real loop (`edge.training.train_trials`, warm-up skipped so every due step
   updates), alternately the old per-step fp32 baseline (legacy update on every env step), the
   new default (DdpgConfig(): bf16 where AMX-BF16 exists, fused Adam, one update per step) and
   the new update every 4 steps (the ratio lever, not the default: docs/module3.md): env
   robot-steps/s and updates/s during training, and the wall time of a full 100-trial x 2,000-step
   run ESTIMATED from them (2,000 random warm-up steps at the env's rate, then the trained rate; the
   worst case: no trial ends early), with the ratio old / new.
3. `--full`: the real `darwin train --scenario s2 --trials 100` run, timed (trials end early on
   arrival or collision, so its step count is the real one).
The load average is printed with every block: the machine has 2 cores shared by several engineers.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from edge.ddpg import DdpgAgent, DdpgConfig, bf16_is_native  # noqa: E402
from edge.training import make_env, train_trials  # noqa: E402
from twin.scenario import load_scenario  # noqa: E402

OBS_DIM, ACT_DIM = 82, 4  # S2: M = 2 APs (docs/module3.md, State)


def load() -> str:
    return "load avg " + " ".join(f"{x:.1f}" for x in os.getloadavg())


def legacy_update(agent: DdpgAgent, opts: tuple[torch.optim.Adam, torch.optim.Adam]) -> dict[str, float]:
    """The update as it was before issue #6 (commit 0d0bf95), the baseline of every ratio."""
    c = agent.config
    actor_opt, critic_opt = opts
    b = agent.buffer
    idx = agent.rng.integers(0, b.size, size=c.batch_size)
    obs, act, rew, nxt, term = (
        torch.from_numpy(a[idx]) for a in (b.obs, b.act, b.rew, b.next_obs, b.terminated)
    )
    with torch.no_grad():
        y = c.reward_scale * rew + c.gamma * (1.0 - term) * agent.critic_target(nxt, agent.actor_target(nxt))
    q = agent.critic(obs, act)
    critic_loss = torch.nn.functional.mse_loss(q, y)
    critic_opt.zero_grad(set_to_none=True)
    critic_loss.backward()
    critic_opt.step()
    actor_loss = -agent.critic(obs, agent.actor(obs)).mean()
    actor_opt.zero_grad(set_to_none=True)
    actor_loss.backward()
    actor_opt.step()
    with torch.no_grad():
        for net, tgt in ((agent.actor, agent.actor_target), (agent.critic, agent.critic_target)):
            for p, pt in zip(net.parameters(), tgt.parameters(), strict=True):
                pt.mul_(1.0 - c.tau).add_(p, alpha=c.tau)
    agent.state.updates += 1
    return {"critic_loss": float(critic_loss.detach()), "actor_loss": float(actor_loss.detach())}


def use_legacy(agent: DdpgAgent) -> DdpgAgent:
    """Make `agent.update` the legacy one, with Adam's per-tensor loop as torch's CPU default was."""
    opts = (
        torch.optim.Adam(agent.actor.parameters(), lr=agent.config.actor_lr, foreach=False),
        torch.optim.Adam(agent.critic.parameters(), lr=agent.config.critic_lr, foreach=False),
    )
    agent.update = lambda actor=True: legacy_update(agent, opts)  # type: ignore[method-assign]
    return agent


def filled(cfg: DdpgConfig, n: int = 2000) -> DdpgAgent:
    agent = DdpgAgent(cfg)
    rng = np.random.default_rng(0)
    for _ in range(n):
        o = rng.random(OBS_DIM, dtype=np.float32)
        agent.buffer.add(o, rng.uniform(-1, 1, ACT_DIM), float(rng.normal(0, 50)), o, False)
    agent.state.env_steps = max(n, cfg.learning_starts)
    return agent


def with_adam(agent: DdpgAgent, kind: str) -> DdpgAgent:
    flags = {"loop": {"foreach": False}, "foreach": {"foreach": True}}[kind]
    agent.actor_opt = torch.optim.Adam(agent.actor_params, lr=agent.config.actor_lr, **flags)
    agent.critic_opt = torch.optim.Adam(agent.critic_params, lr=agent.config.critic_lr, **flags)
    return agent


def bench_levers(rounds: int, n_updates: int) -> dict[str, float]:
    fp32 = DdpgConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM, update_dtype="float32")
    bf16 = DdpgConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM, update_dtype="bfloat16")
    variants: dict[str, tuple[DdpgAgent, int]] = {
        "old: fp32, loop Adam, all grads (baseline)": (use_legacy(filled(fp32)), 1),
        "new fp32, loop Adam (actor grads only, lerp, index_select)": (with_adam(filled(fp32), "loop"), 1),
        "new fp32, foreach Adam": (with_adam(filled(fp32), "foreach"), 1),
        "new fp32, fused Adam": (filled(fp32), 1),
        "new bf16 autocast, loop Adam": (with_adam(filled(bf16), "loop"), 1),
        "new bf16 autocast, fused Adam (default)": (filled(bf16), 1),
        "new bf16 autocast, fused Adam, 2 threads": (filled(bf16), 2),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    for agent, _ in variants.values():
        agent.update()  # first call: oneDNN primitive creation
    for _ in range(rounds):
        for name, (agent, threads) in variants.items():
            torch.set_num_threads(threads)
            t0 = time.perf_counter()
            for _ in range(n_updates):
                agent.update()
            times[name].append((time.perf_counter() - t0) / n_updates)
    torch.set_num_threads(1)
    med = {k: float(np.median(v)) for k, v in times.items()}
    base = med["old: fp32, loop Adam, all grads (baseline)"]
    print(f"\n1. ms per update, 3 x 500, batch 128, median of {rounds} interleaved rounds ({load()})")
    print(f"   AMX-BF16 native: {bf16_is_native()}; torch {torch.__version__}")
    print(f"   {'variant':60s} {'ms':>7s} {'min':>7s} {'upd/s':>7s} {'x old':>6s}")
    for k, v in med.items():
        print(f"   {k:60s} {v * 1e3:7.2f} {min(times[k]) * 1e3:7.2f} {1 / v:7.0f} {base / v:6.2f}")
    return med


def timed_training(agent: DdpgAgent, env: Any, trials: int, seed: int) -> tuple[float, int, int]:
    steps0, updates0 = agent.state.env_steps, agent.state.updates
    t0 = time.perf_counter()
    train_trials(agent, env, trials, seed=seed)
    return time.perf_counter() - t0, agent.state.env_steps - steps0, agent.state.updates - updates0


def env_step_s(env: Any, n: int = 300) -> float:
    """The env alone (random actions, no learning): seconds per robot-step."""
    env.reset(seed=1)
    t0 = time.perf_counter()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return (time.perf_counter() - t0) / n


def bench_training(scenario: str, trials: int, max_steps: int, rounds: int) -> None:
    sc = load_scenario(scenario)
    env = make_env(sc, max_steps=max_steps)
    full_steps = 100 * sc.max_steps
    old_cfg = DdpgConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM, update_every=1, update_dtype="float32")
    new_cfg = DdpgConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM)
    agents = {
        "old per-step fp32": use_legacy(filled(old_cfg)),
        "new default": filled(new_cfg),
        # the ratio lever (docs/module3.md: not the default, it learns less per trial)
        "new, update_every 4": filled(DdpgConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM, update_every=4)),
    }
    acc = {k: [0.0, 0, 0] for k in agents}
    env_s: list[float] = []
    for r in range(rounds):
        env_s.append(env_step_s(env))
        for name, agent in agents.items():
            dt, steps, updates = timed_training(agent, env, trials, seed=r)
            acc[name][0] += dt
            acc[name][1] += steps
            acc[name][2] += updates
    warm = new_cfg.learning_starts
    env_alone = float(np.median(env_s))
    print(
        f"\n2. training, {scenario}, {rounds} rounds x {trials} trials of <= {max_steps} steps each, "
        f"alternately ({load()})"
    )
    print(f"   env alone: {1 / env_alone:,.0f} robot-steps/s ({env_alone * 1e3:.2f} ms)")
    minutes = {}
    for name, (dt, steps, updates) in acc.items():
        per_step = dt / max(steps, 1)
        ratio = agents[name].config.update_every
        minutes[name] = (warm * env_alone + (full_steps - warm) * per_step) / 60
        print(
            f"   {name:19s} update_every {ratio}: {steps} steps, {updates} updates in {dt:.1f} s -> "
            f"{steps / dt:,.0f} env steps/s, {updates / dt:,.1f} updates/s; full run "
            f"{full_steps:,} steps: {minutes[name]:.1f} min [ESTIMATE, worst case: no trial ends early]"
        )
    old = minutes["old per-step fp32"]
    for name in ("new default", "new, update_every 4"):
        new = minutes[name]
        verdict = "met" if new <= 10 else "MISSED"
        print(f"   full-run ratio old / {name} = {old / new:.1f}x; target <= 10 min: {verdict}")


def run_full(scenario: str) -> None:
    from scenarios import cmd_train

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "full.pt"
        t0 = time.perf_counter()
        code = cmd_train.main(["--scenario", scenario, "--trials", "100", "--out", str(out), "--quiet"])
        wall = time.perf_counter() - t0
        log = (Path(str(out) + ".log.csv")).read_text().splitlines()
    print(f"\n3. darwin train --scenario {scenario} --trials 100: exit {code}, {wall / 60:.1f} min MEASURED")
    print(f"   {len(log) - 1} trial rows in the log; see the JSON above for env steps and updates ({load()})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds per comparison")
    p.add_argument("--updates", type=int, default=20, help="updates per variant and round")
    p.add_argument("--trials", type=int, default=1, help="training trials per variant and round")
    p.add_argument("--max-steps", type=int, default=200, help="step cap of those trials")
    p.add_argument("--scenario", default="s2")
    p.add_argument("--full", action="store_true", help="also run and time the full 100-trial training")
    args = p.parse_args()
    torch.set_num_threads(1)
    bench_levers(args.rounds, args.updates)
    bench_training(args.scenario, args.trials, args.max_steps, max(2, (args.rounds + 1) // 2))
    if args.full:
        run_full(args.scenario)


if __name__ == "__main__":
    main()
