"""`python -m robot_agent --scenario F --robot r0 --run R [--robots K] [--rtf X] [--seed N]`.

One simulated TurtleBot: pymunk drive, laser, depth camera, odometry and IMU (twin/), following
darwin/<run>/clock in lockstep (default) or pacing itself with --rtf. Exit 0 on Clock(stop=True),
SIGINT or SIGTERM; exit 2 with a message naming the cause on bad arguments or scenario files.
`--config FILE --robot r0` (what `darwin up` passes) takes the other settings from the `robot`
section of a run config file; flags given override it (docs/running.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from proto import acl, runtime
from robot_agent.service import DEFAULT_PEER_WAIT_S, DEFAULT_WORLD_TIMEOUT_S, AgentConfig, serve
from twin.scenario import ScenarioError, load_scenario, with_robot_count


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m robot_agent", description=__doc__.split("\n\n")[1])
    p.add_argument("--scenario", required=True, help="scenario file or shipped name (s1..s4, warehouse)")
    p.add_argument("--robot", required=True, help="this robot's id (from the scenario or --robots)")
    p.add_argument("--robots", type=int, help="robot count K (twin.scenario.with_robot_count)")
    p.add_argument("--seed", type=int, help="override the scenario seed (applied before --robots)")
    p.add_argument("--rtf", type=float, help="pace itself at this real-time factor instead of the clock")
    p.add_argument("--max-ticks", type=int, help="with --rtf: stop after this many ticks")
    p.add_argument(
        "--peer-wait", type=float, default=DEFAULT_PEER_WAIT_S, help="max s to wait for peers' truth"
    )
    p.add_argument(
        "--world-timeout", type=float, default=DEFAULT_WORLD_TIMEOUT_S, help="max s to wait for the layout"
    )
    p.add_argument(
        "--truth-relay",
        action="store_true",
        help="read the other robots' truth from the lockstep clock's relay (darwin up sets it)",
    )
    runtime.add_run_args(p)
    runtime.add_zenoh_args(p)
    runtime.add_config_arg(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = runtime.parse_with_config(build_parser(), argv, "robot")
    log = runtime.setup_logging(args.log_level, f"robot.{args.robot}")
    try:
        sc = load_scenario(args.scenario)
        if args.seed is not None:
            sc = dataclasses.replace(sc, seed=args.seed)
        if args.robots is not None:
            sc = with_robot_count(sc, args.robots)
        cfg = AgentConfig(
            scenario=sc,
            robot_id=args.robot,
            run=args.run,
            zenoh=runtime.options_from_args(args, user=acl.user_for("robot", args.robot)),
            seed=args.seed,
            rtf=args.rtf,
            peer_wait_s=args.peer_wait,
            world_timeout_s=args.world_timeout,
            max_ticks=args.max_ticks,
            truth_relay=args.truth_relay,
        )
    except (ScenarioError, ValueError, KeyError) as exc:  # CredentialsError is a ValueError
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"robot_agent: {msg}", file=sys.stderr)
        return 2
    stop = runtime.stop_on_signals()
    return serve(cfg, stop, log)


if __name__ == "__main__":
    sys.exit(main())
