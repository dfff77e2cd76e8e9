"""What each protocol switch of the live system costs or saves, every variant in one run. Prints,
never asserts.

The switches (docs/architecture.md, "The lockstep tick"):
- **acks**: in lockstep every robot, AP and the edge acks a tick (`all`), or only the edge, whose ack
  implies the others' (`edge`, `Clock(acks="edge")`, `UpConfig.edge_acks`);
- **truth relay**: the clock relays each tick's truths in one `TruthBatch` (`relay`) or every
  process reads every robot's own truth (`direct`) (`UpConfig.truth_relay`);
- **batch inference**: the edge serves the robots that are ready with one batched actor pass
  (`EdgeSettings.batch_inference`, what `darwin up --rtf` uses) or one (1, N) pass per robot, which
  is bit-identical to single-robot inference (what lockstep needs to reproduce the env, e2e (d)).

1. Lockstep, live (`darwin up`, world keeper, APs, K robots, the edge, no sink, the same small
   untrained actor): ticks/s, CPU ms per tick of all processes (and by role) and lost ticks, for
   each (acks, relay) pair, alternating the variants within each round, at K = 4 (S2) and K = 16
   (the warehouse).
2. Batch inference, in process (`edge.core.EdgeCore` on world-rendered frames of the warehouse,
   `benchmarks/bench_edge.py`'s harness): the edge's wall and CPU time per tick and Module 3's per
   frame, per-robot passes against one batched pass, alternating. Batching changes nothing but the
   actor call, so this is its whole cost difference; in real time that time sits on the
   uplink-to-command path of the robots served last.

    .venv/bin/python benchmarks/bench_protocol.py [--ks 4,16] [--steps 60] [--rounds 1]
        [--variants edge+relay,edge+direct,all+relay,all+direct] [--batch-ticks 30]

The machine is shared (the load average is printed with each row): compare variants within a
round, not across runs.

What is kept, by these figures (docs/notes/2026-12-22-link-representation.md has the rounds):
- **lockstep: edge acks + truth relay + one actor pass per robot.** Edge acks and the relay each
  cut the CPU per tick, and together most: at K = 4, 26.6 CPU ms per tick against 31.1 (relay
  off), 30.9 (acks from all) and 33.6 (neither); at K = 16, 104 against 143, 124 and 141. The
  relay needs peers: with one robot it only adds a hop (K = 1: 8.9 against 7.9 ms, 93 against 106
  ticks/s), breaks even with two (16.5 against 16.7 ms) and saves from four, so it runs from 2
  robots on (`scenarios.cmd_up.RELAY_MIN_ROBOTS`). Batched inference
  cannot be used: it changes the commands in the last bits and e2e (d) needs them identical.
- **real time: acks from every party + each robot's own truth + one batched actor pass.** The
  clock waits for no ack in real time, but counts lost ticks from them; the relay would wait for
  truths the clock does not wait for. Batching takes Module 3 from 315-526 to 175-265 us per frame
  at K = 16 (2-4 ms of the edge's tick, which is on the uplink-to-command path).
The other combinations stay reachable only through `UpConfig(edge_acks=..., truth_relay=...)`,
for this benchmark and the tests of the direct path (processes started by hand read every
robot's own truth).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from bench_e2e import cpu_line, live_run, scenario_for, tiny_policy
from machine import print_machine

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

VARIANTS = {  # name: (edge_acks, truth_relay)
    "edge+relay": (True, True),
    "edge+direct": (True, False),
    "all+relay": (False, True),
    "all+direct": (False, False),
}


def lockstep(ks: list[int], variants: list[str], steps: int, rounds: int, tmp: Path) -> None:
    print(f"\n== lockstep, {steps} ticks per run, variants alternating within each round")
    head = f"  {'K':>3} {'scenario':>10} {'variant':>12} {'round':>5} {'load':>5} {'ticks/s':>8} {'CPU ms/tick':>11} {'lost':>5}"
    print(head)
    rows: dict[tuple[int, str], list[dict]] = {}
    for k in ks:
        sc = scenario_for(k)
        policy = tiny_policy(sc, tmp)
        for rnd in range(rounds):
            # odd rounds run the variants in reverse: a load that drifts during a round (the machine
            # is shared) then favours no variant over the rounds
            for name in variants if rnd % 2 == 0 else variants[::-1]:
                acks, relay = VARIANTS[name]
                load = os.getloadavg()[0]
                live = live_run(sc, k, steps, policy, tmp, edge_acks=acks, truth_relay=relay)
                rows.setdefault((k, name), []).append(live)
                cpu = live["cpu_ms_per_tick"]
                print(
                    f"  {k:>3} {sc:>10} {name:>12} {rnd + 1:>5} {load:5.1f} {live['ticks_per_s']:8.1f} "
                    f"{sum(cpu.values()):11.2f} {live['lost']:>5}"
                )
                print(f"      {cpu_line(cpu)}")
    print("\n  mean over rounds:")
    for (k, name), lives in rows.items():
        tps = sum(r["ticks_per_s"] for r in lives) / len(lives)
        cpu = sum(sum(r["cpu_ms_per_tick"].values()) for r in lives) / len(lives)
        lost = sum(r["lost"] for r in lives)
        print(f"  K = {k:>2} {name:>12}: {tps:7.1f} ticks/s, {cpu:7.2f} CPU ms per tick, {lost} lost")


def batch_inference(k: int, ticks: int, rounds: int, tmp: Path) -> None:
    from bench_edge import bench

    print(f"\n== batch inference, in process: EdgeCore, warehouse, K = {k}, {ticks} ticks, 1 torch thread")
    bench("warehouse", 1, 10, None, tmp, False)  # a throwaway run: first torch and numpy calls are slow
    print(
        f"  {'actor passes':>16} {'round':>5} {'load':>5} {'tick ms':>8} {'M3 us/frame':>11} {'cpu us/frame':>12}"
    )
    for rnd in range(rounds):
        for batch in (False, True) if rnd % 2 == 0 else (True, False):
            load = os.getloadavg()[0]
            r = bench("warehouse", k, ticks, None, tmp, batch)
            mode = "one batched" if batch else "one per robot"
            print(
                f"  {mode:>16} {rnd + 1:>5} {load:5.1f} {r['tick_ms']:8.2f} {r['m3_us']:11.1f} {r['frame_cpu_us']:12.1f}"
            )
    print("  (tick ms: the edge's whole tick, Modules 1-3; M3: array decode, state, actor, strategy, stop)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ks", default="4,16", help="robot counts of the lockstep runs")
    p.add_argument("--steps", type=int, default=60, help="lockstep ticks per run")
    p.add_argument("--rounds", type=int, default=1, help="rounds over the variants")
    p.add_argument(
        "--variants", default=",".join(VARIANTS), help=f"lockstep variants ({', '.join(VARIANTS)})"
    )
    p.add_argument("--batch-ticks", type=int, default=30, help="in-process ticks per batch run (0: skip)")
    args = p.parse_args(argv)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        print(f"unknown variant(s) {unknown}: allowed {', '.join(VARIANTS)}")
        return 2
    print_machine()
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        if args.batch_ticks > 0:
            batch_inference(16, args.batch_ticks, args.rounds, Path(tmp))
        ks = [int(k) for k in args.ks.split(",") if k.strip()]
        if ks and variants:
            lockstep(ks, variants, args.steps, args.rounds, Path(tmp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
