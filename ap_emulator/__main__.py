"""`python -m ap_emulator --scenario F --ap ap1 --run R [--robots K] [--seed N] [--connect EP]`.

One AP of a run: replays SNR at every robot's true pose, publishes a link state per robot per
tick (outage Eq. 12, handover delay) and acks each tick for the lockstep clock. Prints
"ap <id> ready" once subscribed, and "ap <id> stopped: {counters}" after SIGTERM / SIGINT.
Bad arguments print one line naming the cause and exit 2. Never imports torch.
`--config FILE --ap ap1` (what `darwin up` passes) takes the other settings from the `ap` section
of a run config file; flags given override it (docs/running.md).
"""

from __future__ import annotations

import argparse
import sys
import time

from ap_emulator.core import DEFAULT_ACK_TIMEOUT_S, ApConfigError, ApCore
from ap_emulator.service import serve
from proto import acl, runtime
from proto.stamp import Stamper
from twin.rfdata import RfDataError
from twin.scenario import ScenarioError, load_scenario, with_robot_count


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ap_emulator", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", required=True, help="scenario file or shipped name (s1..s4, warehouse)")
    p.add_argument("--ap", required=True, help="id of the AP this process emulates (e.g. ap1)")
    p.add_argument("--robots", type=int, default=None, help="robot count K (twin.scenario.with_robot_count)")
    p.add_argument("--seed", type=int, default=None, help="RF stream seed (default: the scenario's)")
    p.add_argument(
        "--ack-timeout-s",
        type=float,
        default=DEFAULT_ACK_TIMEOUT_S,
        help=f"wall seconds a tick waits for missing robot truths before a partial ack (default {DEFAULT_ACK_TIMEOUT_S})",
    )
    p.add_argument(
        "--truth-relay",
        action="store_true",
        help="read the robots' truth from the lockstep clock's relay (darwin up sets it)",
    )
    runtime.add_run_args(p)
    runtime.add_zenoh_args(p)
    runtime.add_config_arg(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = runtime.parse_with_config(_parser(), argv, "ap")
    log = runtime.setup_logging(args.log_level, f"ap.{args.ap}")
    try:
        scenario = load_scenario(args.scenario)
        if args.robots is not None:
            scenario = with_robot_count(scenario, args.robots)  # ValueError below 1
        opts = runtime.options_from_args(args, user=acl.user_for("ap", args.ap))
        stamper = Stamper(args.run, args.ap, time.time_ns())
        core = ApCore(
            scenario,
            args.ap,
            args.run,
            stamper,
            seed=args.seed,
            ack_timeout_s=args.ack_timeout_s,
        )
    except (ScenarioError, RfDataError, ApConfigError, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"ap_emulator: {first}", file=sys.stderr)
        return 2
    stop = runtime.stop_on_signals()
    rejects = runtime.Rejects()
    try:
        with runtime.open_session(opts) as session:
            serve(
                session,
                core,
                stop,
                log,
                ready=lambda: print(f"ap {args.ap} ready", flush=True),
                truth_relay=args.truth_relay,
                rejects=rejects,
            )
    except Exception as exc:  # noqa: BLE001 - zenoh's errors (no router) end the process cleanly
        print(f"ap_emulator: zenoh: {exc}", file=sys.stderr)
        return 1
    print(f"ap {args.ap} stopped: {dict(sorted(core.counters.counts.items()))}", flush=True)
    print(rejects.report_line(f"ap {args.ap}"), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
