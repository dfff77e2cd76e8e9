"""`darwin scenario check FILE...`: validate scenario files; one line per problem, exit 2 on any."""

from __future__ import annotations

import argparse
import sys

from twin.scenario import Scenario, ScenarioError, load_scenario, shipped_scenarios


def summary(s: Scenario) -> str:
    m = s.map
    obstacles = ", ".join(f"{b.id}({b.cx_m:g},{b.cy_m:g})" for b in s.obstacles[:8]) or "none"
    if len(s.obstacles) > 8:
        obstacles += f", ... ({len(s.obstacles)} in all)"
    aps = ", ".join(f"{a.id}({a.x_m:g},{a.y_m:g},h={a.height_m:g})" for a in s.aps)
    rf = s.rf.data.name if s.rf.data else "propagation model"
    return (
        f"{s.source}: OK  {s.name}: floor {m.x_max_m - m.x_min_m:g} x {m.y_max_m - m.y_min_m:g} m, "
        f"{len(s.robots)} robot(s), APs {aps}, obstacles {obstacles}, RF {rf}, "
        f"lambda {s.rf.outage_db:g} dB, omega {s.reward.omega:g}, kappa {s.reward.kappa:g}, "
        + (f"learned handover cost {s.reward.handover_weight:g}, " if s.reward.handover_weight else "")
        + f"strategy {s.ap_strategy}, dt {s.dt_s:g} s, seed {s.seed}"
    )


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="darwin scenario", description=__doc__)
    sub = parser.add_subparsers(dest="action", required=True)
    check = sub.add_parser("check", help="validate scenario files (paths or shipped names)")
    check.add_argument(
        "files", nargs="*", help=f"default: every shipped scenario ({', '.join(shipped_scenarios())})"
    )
    sub.add_parser("list", help="list the shipped scenarios")
    args = parser.parse_args(argv)
    if args.action == "list":
        print("\n".join(shipped_scenarios()))
        return 0
    status = 0
    for name in args.files or shipped_scenarios():
        try:
            print(summary(load_scenario(name)))
        except ScenarioError as exc:
            for line in exc.problems:
                print(line, file=sys.stderr)
            status = 2
    return status
