"""Training throughput (issue #6): DDPG updates/s, env steps/s while training, full-run wall time.

    .venv/bin/python benchmarks/bench_train.py [--rounds 5] [--updates 20] [--trials 1] [--max-steps 200]
    .venv/bin/python benchmarks/bench_train.py --full     # also RUN `darwin train --trials 100` as timed

1. The update alone, 3 x 500 actor + critic, measured in interleaved rounds (one block of each
   variant per round, median and minimum over rounds) so that the other engineers' load hits every
   variant alike. Two baselines are kept here verbatim: the pre-issue-#6 update (`legacy_update`:
   fp32 autograd, Adam's per-tensor loop, the critic's weight gradients of the actor loss, a
   per-tensor Polyak loop) and the first #6 round (`autocast_update`, commit d0f22b0: bf16
   autocast + fused Adam, the previous default). Variants: the new default (hand-written bf16
   passes, `edge.ddpg.ManualMlp`), 1 and 2 torch threads, fp32, and the schedule levers that keep
   the replay ratio per sample (batch 256 every 2 env steps, batch 512 every 4). Printed: ms per
   update, updates/s, ms per env step (an update shared by update_every steps), the ratios to both
   baselines and the full-run wall time ESTIMATED from them.
2. Training with the real loop (`edge.training.train_trials`, warm-up skipped so every due step
   updates), alternately the baselines, the new default (1 and 2 threads) and the levers: env
   robot-steps/s and updates/s during training, the full 100-trial x 2,000-step run ESTIMATED from
   them (2,000 random warm-up steps at the env's rate, then the trained rate; the worst case: no
   trial ends early), with the ratios.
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
from machine import print_machine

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


def _fp32_head(net: torch.nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """The autocast update's forward: hidden layers under autocast, the output layer in fp32."""
    *body, head = net
    for layer in body:
        x = layer(x)
    with torch.autocast("cpu", enabled=False):
        return head(x.float())


def autocast_update(agent: DdpgAgent) -> dict[str, float]:
    """The update of issue #6's first round (commit d0f22b0), the baseline of the "x autocast"
    ratios: autograd under bf16 autocast (every weight cast at every use), fused Adam, the actor's
    gradient w.r.t. the actor only, one `_foreach_lerp_` (no BC term: not benchmarked)."""
    c = agent.config
    actor = lambda x: torch.tanh(_fp32_head(agent.actor.net, x))  # noqa: E731
    critic = lambda x, a: _fp32_head(agent.critic.net, torch.cat([x, a], -1)).squeeze(-1)  # noqa: E731
    actor_t = lambda x: torch.tanh(_fp32_head(agent.actor_target.net, x))  # noqa: E731
    critic_t = lambda x, a: _fp32_head(agent.critic_target.net, torch.cat([x, a], -1)).squeeze(-1)  # noqa: E731
    bf16 = agent.update_dtype == torch.bfloat16
    obs, act, rew, nxt, term = agent.buffer.sample(c.batch_size, agent.rng)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        with torch.no_grad():
            y = c.reward_scale * rew + c.gamma * (1.0 - term) * critic_t(nxt, actor_t(nxt))
        critic_loss = torch.nn.functional.mse_loss(critic(obs, act), y)
    for p, g in zip(agent.critic_params, torch.autograd.grad(critic_loss, agent.critic_params), strict=True):
        p.grad = g
    agent.critic_opt.step()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        actor_loss = -critic(obs, actor(obs)).mean()
    for p, g in zip(agent.actor_params, torch.autograd.grad(actor_loss, agent.actor_params), strict=True):
        p.grad = g
    agent.actor_opt.step()
    with torch.no_grad():
        torch._foreach_lerp_(agent._target_params, agent._online_params, c.tau)
    agent.state.updates += 1
    return {"critic_loss": float(critic_loss.detach()), "actor_loss": float(actor_loss.detach())}


def use_autocast(agent: DdpgAgent) -> DdpgAgent:
    agent.update = lambda actor=True: autocast_update(agent)  # type: ignore[method-assign]
    return agent


def filled(cfg: DdpgConfig, n: int = 2000) -> DdpgAgent:
    agent = DdpgAgent(cfg)
    rng = np.random.default_rng(0)
    for _ in range(n):
        o = rng.random(OBS_DIM, dtype=np.float32)
        agent.buffer.add(o, rng.uniform(-1, 1, ACT_DIM), float(rng.normal(0, 50)), o, False)
    agent.state.env_steps = max(n, cfg.learning_starts)
    return agent


def lever_config(update_every: int, **kw: Any) -> DdpgConfig:
    """The schedule lever that keeps the replay ratio per sample: an update every k env steps on a
    k x 128 batch (docs/module3.md: not the default)."""
    return DdpgConfig(
        obs_dim=OBS_DIM, act_dim=ACT_DIM, update_every=update_every, batch_size=128 * update_every, **kw
    )


def full_run_min(env_s: float, per_step_s: float, full_steps: int, warm: int) -> float:
    """Minutes of a 100 x 2,000-step run: the random warm-up at the env's rate, then every step
    costs env + its share of updates (the worst case: no trial ends early)."""
    return (warm * env_s + (full_steps - warm) * per_step_s) / 60


def bench_levers(rounds: int, n_updates: int, env_s: float) -> None:
    f32 = DdpgConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM, update_dtype="float32")
    new = DdpgConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM)
    # name: (agent, torch threads); the agent's update_every says how many env steps share an update
    variants: dict[str, tuple[DdpgAgent, int]] = {
        "pre-#6: fp32 autograd, loop Adam (baseline)": (use_legacy(filled(f32)), 1),
        "#6a: bf16 autocast, fused Adam (old default)": (use_autocast(filled(new)), 1),
        "#6a, 2 threads": (use_autocast(filled(new)), 2),
        "new: hand-written bf16 (default)": (filled(new), 1),
        "new, 2 threads": (filled(new), 2),
        "new, fp32": (filled(f32), 1),
        "new, batch 256 / update_every 2": (filled(lever_config(2)), 1),
        "new, batch 512 / update_every 4": (filled(lever_config(4)), 1),
        "new, batch 256 / update_every 2, 2 threads": (filled(lever_config(2)), 2),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    for agent, threads in variants.values():
        torch.set_num_threads(threads)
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
    # cost per env step: an update shared by update_every steps
    per_step = {k: med[k] / variants[k][0].config.update_every for k in med}
    base = per_step["pre-#6: fp32 autograd, loop Adam (baseline)"]
    old = per_step["#6a: bf16 autocast, fused Adam (old default)"]
    full_steps, warm = 200_000, new.learning_starts
    print(f"\n1. the update alone, 3 x 500, median of {rounds} interleaved rounds of {n_updates} ({load()})")
    print(
        f"   AMX-BF16 native: {bf16_is_native()}; torch {torch.__version__}; env step alone {env_s * 1e3:.2f} ms"
    )
    print(
        f"   {'variant':46s} {'ms/upd':>7s} {'min':>6s} {'upd/s':>6s} {'ms/step':>7s} {'x pre6':>6s} "
        f"{'x 6a':>5s} {'full run':>9s}"
    )
    for k, v in med.items():
        minutes = full_run_min(env_s, env_s + per_step[k], full_steps, warm)
        print(
            f"   {k:46s} {v * 1e3:7.2f} {min(times[k]) * 1e3:6.2f} {1 / v:6.0f} {per_step[k] * 1e3:7.2f} "
            f"{base / per_step[k]:6.2f} {old / per_step[k]:5.2f} {minutes:6.1f} min"
        )
    print("   (full run: ESTIMATE from env alone + ms/step, 200,000 steps, no trial ending early)")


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
    new_cfg = DdpgConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM)
    # name: (agent, torch threads)
    agents: dict[str, tuple[DdpgAgent, int]] = {
        "pre-#6 fp32": (
            use_legacy(filled(DdpgConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM, update_dtype="float32"))),
            1,
        ),
        "#6a autocast": (use_autocast(filled(new_cfg)), 1),
        "new default": (filled(new_cfg), 1),
        "new, 2 threads": (filled(new_cfg), 2),
        # the schedule lever (docs/module3.md: not the default)
        "new, batch 256 / every 2": (filled(lever_config(2)), 1),
        "new, batch 512 / every 4": (filled(lever_config(4)), 1),
    }
    acc = {k: [0.0, 0, 0] for k in agents}
    env_s: list[float] = []
    for r in range(rounds):
        env_s.append(env_step_s(env))
        for name, (agent, threads) in agents.items():
            torch.set_num_threads(threads)
            dt, steps, updates = timed_training(agent, env, trials, seed=r)
            acc[name][0] += dt
            acc[name][1] += steps
            acc[name][2] += updates
    torch.set_num_threads(1)
    warm = new_cfg.learning_starts
    env_alone = float(np.median(env_s))
    print(
        f"\n2. training, {scenario}, {rounds} rounds x {trials} trials of <= {max_steps} steps each, "
        f"alternately ({load()})"
    )
    print(f"   env alone: {1 / env_alone:,.0f} robot-steps/s ({env_alone * 1e3:.2f} ms)")
    minutes = {}
    for name, (dt, steps, updates) in acc.items():
        minutes[name] = full_run_min(env_alone, dt / max(steps, 1), full_steps, warm)
        print(
            f"   {name:24s}: {steps} steps, {updates} updates in {dt:.1f} s -> {steps / dt:,.0f} env steps/s, "
            f"{updates / dt:,.1f} updates/s, {dt / max(steps, 1) * 1e3:.2f} ms/step; full run "
            f"{minutes[name]:.1f} min [ESTIMATE, {full_steps:,} steps, no trial ending early]"
        )
    for name in list(agents)[2:]:
        verdict = "met" if minutes[name] <= 10 else "MISSED"
        print(
            f"   {name:24s}: x{minutes['pre-#6 fp32'] / minutes[name]:.1f} pre-#6, "
            f"x{minutes['#6a autocast'] / minutes[name]:.2f} #6a; target <= 10 min: {verdict}"
        )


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
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds per comparison")
    p.add_argument("--updates", type=int, default=20, help="updates per variant and round")
    p.add_argument("--trials", type=int, default=1, help="training trials per variant and round")
    p.add_argument("--max-steps", type=int, default=200, help="step cap of those trials")
    p.add_argument("--scenario", default="s2")
    p.add_argument("--full", action="store_true", help="also run and time the full 100-trial training")
    args = p.parse_args()
    torch.set_num_threads(1)
    env_s = env_step_s(make_env(load_scenario(args.scenario), max_steps=args.max_steps))
    bench_levers(args.rounds, args.updates, env_s)
    bench_training(args.scenario, args.trials, args.max_steps, max(2, (args.rounds + 1) // 2))
    if args.full:
        run_full(args.scenario)


if __name__ == "__main__":
    main()
