"""`darwin experiment fig12`: path-planning accuracy against end-to-end overhead per step (Fig. 12).

End-to-end overhead of one control step (Sec. 5, Fig. 12) is the sum of

    uplink airtime + retraining time (when triggered) + inference time + downlink airtime.

- **Airtime** is modelled for 802.11n (HT-mixed, 20 MHz, 2.4 GHz, one spatial stream, 800 ns guard
  interval; `--mcs`, default MCS 4 = 39 Mb/s) carrying our *real* frame sizes:
  `proto.codec.encode` of an Uplink (360 laser + 1920 camera float32 values, odometry, IMU) and of a
  Command. A frame larger than one IP packet travels as several UDP/IPv4 packets of at most
  1,500 bytes, each its own MPDU with DIFS, mean backoff (CWmin 15), HT preamble, SIFS and a
  24 Mb/s legacy ACK; no aggregation, no retries (a lower bound on a clean channel). Zenoh's own
  framing (a few bytes per message) is not counted. The same model is applied to the paper's
  payload sizes (state 81 values, action 3, float32) for comparison.
- **Retraining time** is measured: `edge.retrain.Retrainer` (the edge's own background retrainer,
  warmed beforehand as the live edge does at start) builds the twin env of a changed
  layout (shelf D moved 0.42 m toward the S2 path; `retrain_setup_s`) and fine-tunes the policy by RL in it for
  N env steps with outage threshold lambda; the measured wall time of the job is reported and amortised
  over the steps of the evaluation trials that follow it (a trigger happens once per change, not
  once per step).
- **Inference time** is measured in the edge: `edge.service.EdgeCore`'s Module 3 stage per frame
  (state building, the actor, the AP strategy and the safety stop) on frames rendered by the world.
- **Accuracy** is the share of evaluation trials that reach the target without a collision within
  the step limit, from S2's start to its target on the changed layout (`edge.training.evaluate`).

Each lambda (5, 10, 15 dB) gives one curve: one point per retraining budget (`--budgets`, env steps of
RL fine-tuning in the twin, `edge.retrain`).
`--quick` trims the budgets, the evaluation trials and the per-trial step limit so the whole figure
takes a few minutes on two shared cores.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.experiments.common import ArgError, check_range, fail, text_table, write_json

LAMBDAS_DB = (5.0, 10.0, 15.0)  # Table 6 / Fig. 12
PAPER_STATE_VALUES = 81  # Sec. 4.3.1: the paper's state vector (ours has 82, docs/module3.md)
PAPER_ACTION_VALUES = 3  # Sec. 4.3.2: lv, av, AP

# 802.11n HT20, 1 spatial stream, 800 ns GI: data bits per OFDM symbol (4 us) for MCS 0-7.
HT20_NDBPS = (26, 52, 78, 104, 156, 208, 234, 260)
SLOT_US = 9.0  # 2.4 GHz with short slots (802.11g/n)
SIFS_US = 10.0
DIFS_US = SIFS_US + 2 * SLOT_US
CW_MIN = 15
HT_PREAMBLE_US = 36.0  # L-STF 8 + L-LTF 8 + L-SIG 4 + HT-SIG 8 + HT-STF 4 + HT-LTF 4
LEGACY_PREAMBLE_US = 20.0
ACK_BYTES = 14
ACK_NDBPS = 96  # the ACK at 24 Mb/s (legacy OFDM basic rate)
MAC_OVERHEAD_BYTES = 26 + 8 + 4  # QoS data header + LLC/SNAP + FCS
IP_UDP_BYTES = 20 + 8
MTU_BYTES = 1500


def ppdu_us(psdu_bytes: int, ndbps: int, preamble_us: float) -> float:
    """Duration of one PPDU: preamble + ceil((16 service + 8 bytes + 6 tail bits) / N_DBPS) symbols."""
    symbols = math.ceil((16 + 8 * psdu_bytes + 6) / ndbps)
    return preamble_us + 4.0 * symbols


def airtime_us(payload_bytes: int, mcs: int) -> dict[str, float]:
    """Airtime of one application message over UDP/IPv4 in 802.11n HT20 (see the module docstring)."""
    if not 0 <= mcs < len(HT20_NDBPS):
        raise ArgError(f"--mcs {mcs}: 802.11n HT20 single-stream MCS is 0-7")
    per_packet = MTU_BYTES - IP_UDP_BYTES
    packets = max(1, math.ceil(payload_bytes / per_packet))
    total = 0.0
    left = payload_bytes
    ack = SIFS_US + ppdu_us(ACK_BYTES, ACK_NDBPS, LEGACY_PREAMBLE_US)
    for _ in range(packets):
        chunk = min(left, per_packet)
        left -= chunk
        psdu = chunk + IP_UDP_BYTES + MAC_OVERHEAD_BYTES
        total += DIFS_US + SLOT_US * CW_MIN / 2 + ppdu_us(psdu, HT20_NDBPS[mcs], HT_PREAMBLE_US) + ack
    return {
        "bytes": payload_bytes,
        "packets": packets,
        "airtime_us": total,
        "rate_mbps": HT20_NDBPS[mcs] / 4.0,
    }


def frame_sizes(sc: Any) -> dict[str, int]:
    """Bytes on the wire of a real uplink and command of this scenario's robot (proto.codec)."""
    import numpy as np

    from proto.codec import encode
    from proto.messages import Command, Uplink, float32_bin
    from proto.stamp import Stamper

    st = Stamper("fig12", "r0", boot=1_700_000_000_000_000_000)
    edge = Stamper("fig12", "edge", boot=1_700_000_000_000_000_000)
    cols = sc.robot_model.camera_columns
    rng = np.random.default_rng(0)
    up = Uplink(
        h=st.header(12_345, "uplink"),
        robot_id="r0",
        odom_x_m=1.2345,
        odom_y_m=-0.6789,
        odom_yaw_rad=0.4321,
        lv_mps=0.2,
        av_radps=-0.3,
        imu_wz_radps=-0.3,
        imu_ax_mps2=0.01,
        laser_n=360,
        laser=float32_bin(rng.uniform(0.12, 3.5, 360)),
        camera_n=cols,
        camera=float32_bin(rng.uniform(0.5, 10.0, cols)),
        cmd_seq=12_344,
    )
    cmd = Command(
        h=edge.header(12_345, "cmd/r0"),
        robot_id="r0",
        lv_mps=0.2,
        av_radps=-0.3,
        ap_id="ap1",
        for_tick=12_346,
    )
    return {"uplink": len(encode(up)), "command": len(encode(cmd))}


def world_frames(sc: Any, run: str, ticks: int) -> list[tuple[list[Any], list[Any]]]:
    """Per tick, every robot's uplink and every AP's `LinkBatch` for `ticks` ticks, sensed once by
    the world at the start poses (noisy, seeded), every link usable: steady-state edge input."""
    from proto.messages import LinkBatch, LinkEntry, Uplink, float32_bin
    from proto.stamp import Stamper
    from twin.world import World

    world = World(sc)
    for r in sc.robots:
        world.add_robot(r.id, r.start, target=r.target)
    rng = np.random.default_rng(0)
    st = {r.id: Stamper(run, r.id, boot=1) for r in sc.robots}
    ap_st = {a.id: Stamper(run, a.id, boot=1) for a in sc.aps}
    sensed = {r.id: world.sense(r.id, rng) for r in sc.robots}
    out = []
    for tick in range(ticks):
        ups = []
        for r in sc.robots:
            laser, camera = sensed[r.id]
            p = world.robot_pose(r.id)
            ups.append(
                Uplink(
                    h=st[r.id].header(tick, "uplink"),
                    robot_id=r.id,
                    odom_x_m=p.x_m,
                    odom_y_m=p.y_m,
                    odom_yaw_rad=p.yaw_rad,
                    lv_mps=0.0,
                    av_radps=0.0,
                    imu_wz_radps=0.0,
                    imu_ax_mps2=0.0,
                    laser_n=laser.size,
                    laser=float32_bin(laser),
                    camera_n=camera.size,
                    camera=float32_bin(camera),
                )
            )
        links = [
            LinkBatch(
                h=ap_st[a.id].header(tick, "links"),
                ap_id=a.id,
                links=[
                    LinkEntry(
                        robot_id=r.id,
                        snr_db=20.0 - j,
                        associated=j == 0,
                        outage=False,
                        in_handover=False,
                        until_tick=tick,
                    )
                    for r in sc.robots
                ],
            )
            for j, a in enumerate(sc.aps)
        ]
        out.append((ups, links))
    return out


def changed_layout(sc: Any) -> tuple[Any, ...]:
    """S2 with shelf D moved 0.42 m toward the start-target line (the change that triggers). Its
    edge ends 0.315 m from the line: a robot on the line passes, just outside the 25 cm stop."""
    from dataclasses import replace

    out = []
    for b in sc.obstacles:
        out.append(replace(b, cx_m=b.cx_m - 0.3, cy_m=b.cy_m + 0.3) if b.id == "D" else b)
    return tuple(out)


def measure_inference_us(sc: Any, policy_path: Path, ticks: int = 40) -> dict[str, float]:
    """Module 3 (and Module 1/2) time per frame in EdgeCore on world-rendered frames of S2."""
    from edge.policy import Policy
    from edge.service import EdgeCore, EdgeSettings

    settings = EdgeSettings(run="fig12", scenario=sc, strategy="best", policy_path=policy_path, retrain=False)
    core = EdgeCore(settings, policy=Policy.load(policy_path), boot=1)
    for i, (ups, links) in enumerate(world_frames(sc, "fig12", ticks)):
        if i == 5:
            core.times.__init__()
        for u in ups:
            core.on_uplink(u)
        for batch in links:
            core.on_links(batch)
        core.process_tick(i)
    n = max(core.times.frames, 1)
    return {
        "inference_us": 1e6 * core.times.m3_s / n,
        "twin_us": 1e6 * (core.times.m1_s + core.times.m2_s) / n,
        "gate_us": 1e6 * core.times.gate_s / n,
        "frames": core.times.frames,
    }


def resolve_policy(arg: str | None) -> Path:
    from edge.service import default_policy_path
    from scenarios.experiments.common import base_policy_path
    from twin.scenario import load_scenario

    if arg:
        p = Path(arg)
        if not p.is_file():
            raise ArgError(f"--init {arg}: no such checkpoint")
        return p
    for p in (default_policy_path(load_scenario("s2")), base_policy_path()):
        if p is not None and Path(p).is_file():
            return Path(p)
    raise ArgError(
        "no trained S2 policy (scenarios/policies/s2.pt or s2_best.pt); train one with darwin train "
        "or pass --init CKPT"
    )


def main(argv: list[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="darwin experiment fig12", description=__doc__.splitlines()[0])
    p.add_argument("--json", help="write the result JSON here")
    p.add_argument("--plot", help="write the figure (PNG) here")
    p.add_argument("--init", help="policy to start from (default: the shipped S2 policy)")
    p.add_argument(
        "--budgets", type=int, nargs="+", help="retraining env steps per point (default 0 500 2000)"
    )
    p.add_argument("--eval-trials", type=int, default=10, help="evaluation trials per point")
    p.add_argument("--max-steps", type=int, help="step limit per trial (default: the scenario's, 2000)")
    p.add_argument("--mcs", type=int, default=4, help="802.11n HT20 MCS for the airtime model (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="budgets 0 500, 3 evaluation trials, 300 steps")
    try:
        args = p.parse_args(argv)
        check_range("--eval-trials", args.eval_trials, 1, 10_000)
        check_range("--mcs", args.mcs, 0, 7)
        check_range("--max-steps", args.max_steps, 10, 100_000)
        budgets = args.budgets or ([0, 500] if args.quick else [0, 500, 2000])
        for b in budgets:
            check_range("--budgets", b, 0, 10_000_000)
        eval_trials = min(args.eval_trials, 3) if args.quick else args.eval_trials
        max_steps = args.max_steps or (300 if args.quick else None)
        return run(args, budgets, eval_trials, max_steps)
    except (ArgError, ValueError, OSError) as exc:
        return fail("darwin experiment fig12", exc)


def run(args: Any, budgets: list[int], eval_trials: int, max_steps: int | None) -> int:
    from dataclasses import replace

    from edge.policy import Policy
    from edge.retrain import Retrainer, RetrainJob
    from edge.training import evaluate, make_env, set_torch_threads
    from twin.scenario import load_scenario

    set_torch_threads(1)
    policy_path = resolve_policy(args.init)
    import torch

    # the first optimiser pulls in torch's compiler stack (seconds): not part of a retraining
    torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))])
    base = load_scenario("s2")
    sizes = frame_sizes(base)
    up_air = airtime_us(sizes["uplink"], args.mcs)
    dn_air = airtime_us(sizes["command"], args.mcs)
    paper_up = airtime_us(4 * PAPER_STATE_VALUES, args.mcs)
    paper_dn = airtime_us(4 * PAPER_ACTION_VALUES, args.mcs)
    inf = measure_inference_us(base, policy_path)
    layout = changed_layout(base)
    start, target = base.robots[0].start, base.robots[0].target
    points: list[dict[str, Any]] = []
    t_all = time.perf_counter()
    for lam in LAMBDAS_DB:
        sc = replace(base, rf=replace(base.rf, outage_db=lam))
        for budget in budgets:
            policy = Policy.load(policy_path)
            retrain_s = setup_s = 0.0
            updates = 0
            if budget > 0:
                rt = Retrainer(sc, policy_path, seed=args.seed, env_overrides={"outage_db": lam})
                rt.warm(block=True)  # as the live edge does at start: the agent is loaded already
                try:
                    rt.submit(
                        RetrainJob(
                            cause="trigger",
                            tick=0,
                            layout=layout,
                            budget_steps=budget,
                            robot_id=base.robots[0].id,
                            start=start,
                            target=target,
                            max_steps=max_steps,
                        )
                    )
                    rt.wait_idle(24 * 3600)
                    (res,) = rt.poll()
                finally:
                    rt.close()
                if not res.ok or res.actor_state is None:
                    raise ValueError(f"retraining failed at lambda {lam:g} dB: {res.error}")
                policy.actor.load_state_dict(res.actor_state)
                retrain_s, updates, setup_s = res.wall_s, res.updates, res.setup_s
            env = make_env(sc, layout, outage_db=lam, max_steps=max_steps)
            opts = [{"random_starts": False, "random_targets": False}] * eval_trials
            ev = evaluate(policy, env, eval_trials, seed=args.seed + 10_000, options_list=opts)["summary"]
            steps_total = max(1, round(ev["avg_steps"] * ev["trials"]))
            retrain_per_step_us = 1e6 * retrain_s / steps_total
            overhead_us = (
                up_air["airtime_us"] + retrain_per_step_us + inf["inference_us"] + dn_air["airtime_us"]
            )
            points.append(
                {
                    "lambda_db": lam,
                    "retrain_steps": budget,
                    "accuracy": ev["success_rate"],
                    "avg_steps": ev["avg_steps"],
                    "collisions": ev["collisions"],
                    "outage_ratio": ev["outage_ratio"],
                    "retrain_s": retrain_s,
                    "retrain_setup_s": setup_s,
                    "retrain_updates": updates,
                    "retrain_per_step_us": retrain_per_step_us,
                    "overhead_per_step_ms": overhead_us / 1e3,
                }
            )
            print(
                f"lambda {lam:>4g} dB, {budget} retrain env steps: accuracy {ev['success_rate']:.2f}, "
                f"overhead {overhead_us / 1e3:.3f} ms/step (retrain {retrain_s:.1f} s)",
                flush=True,
            )
    print()
    print(
        f"airtime model: 802.11n HT20 2.4 GHz 1 SS MCS {args.mcs} ({up_air['rate_mbps']:g} Mb/s), "
        "UDP/IPv4, MTU 1500, no aggregation"
    )
    print(
        text_table(
            ["frame", "ours bytes", "ours airtime us", "paper bytes", "paper airtime us"],
            [
                [
                    "uplink",
                    sizes["uplink"],
                    up_air["airtime_us"],
                    4 * PAPER_STATE_VALUES,
                    paper_up["airtime_us"],
                ],
                [
                    "downlink",
                    sizes["command"],
                    dn_air["airtime_us"],
                    4 * PAPER_ACTION_VALUES,
                    paper_dn["airtime_us"],
                ],
            ],
        )
    )
    print(
        f"measured in the edge per frame: inference (Module 3) {inf['inference_us']:.0f} us, "
        f"twin (Modules 1+2) {inf['twin_us']:.0f} us, gate {inf['gate_us']:.1f} us"
    )
    print(
        "the paper's state (81 values) is built on the robot; ours ships raw sensors (the edge builds the "
        f"twin from them), so our uplink is {sizes['uplink'] / (4 * PAPER_STATE_VALUES):.0f}x larger. "
        "Fig. 12's own values are not in this repository: compare the trade-off's shape, not the numbers."
    )
    rows = [
        [
            f"{pt['lambda_db']:g} dB",
            pt["retrain_steps"],
            pt["accuracy"],
            pt["overhead_per_step_ms"],
            pt["retrain_s"],
        ]
        for pt in points
    ]
    print(text_table(["lambda", "retrain steps", "accuracy", "overhead ms/step", "retrain s"], rows))
    print(f"total {time.perf_counter() - t_all:.0f} s")
    result = {
        "experiment": "fig12",
        "policy": str(policy_path),
        "eval_trials": eval_trials,
        "max_steps": max_steps,
        "budgets": budgets,
        "seed": args.seed,
        "airtime": {
            "model": f"802.11n HT20 2.4 GHz, 1 SS, 800 ns GI, MCS {args.mcs}, UDP/IPv4, MTU 1500, DIFS + "
            "mean backoff CWmin 15 + HT preamble + SIFS + 24 Mb/s ACK per packet, no aggregation",
            "uplink": up_air,
            "downlink": dn_air,
            "paper_uplink": paper_up,
            "paper_downlink": paper_dn,
        },
        "measured": inf,
        "points": points,
    }
    write_json(args.json, result)
    if args.plot:
        plot(points, args.plot, up_air, dn_air, inf)
    return 0


def plot(points: list[dict[str, Any]], path: str, up: dict, dn: dict, inf: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for lam in LAMBDAS_DB:
        pts = [p for p in points if p["lambda_db"] == lam]
        ax.plot(
            [p["overhead_per_step_ms"] for p in pts],
            [p["accuracy"] for p in pts],
            marker="o",
            label=f"lambda = {lam:g} dB",
        )
        for p in pts:
            ax.annotate(f"{p['retrain_steps']}", (p["overhead_per_step_ms"], p["accuracy"]), fontsize=7)
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlabel("overhead per step (ms) = uplink + retrain + inference + downlink")
    ax.set_ylabel("path-planning accuracy (success rate)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(
        f"Fig. 12 (ours): airtime up {up['airtime_us']:.0f} us, down {dn['airtime_us']:.0f} us, "
        f"inference {inf['inference_us']:.0f} us",
        fontsize=8,
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
