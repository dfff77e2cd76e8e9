"""`darwin` console script: one dispatcher, one module per subcommand.

Each subcommand module exposes `main(argv: list[str]) -> int` and builds its own argparse parser.
Modules are imported only when their command runs, so `darwin rf ...` never imports torch.
"""

from __future__ import annotations

import importlib
import sys

# command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "scenario": ("scenarios.cmd_scenario", "check scenario files"),
    "router": ("scenarios.cmd_router", "run a router-mode Zenoh session (there is no zenohd)"),
    "demo": ("scenarios.cmd_demo", "run the main job on its defaults (what `make demo` runs)"),
    "rf": ("scenarios.cmd_rf", "RF campaigns: campaign, stats, plot"),
    "sense": ("scenarios.cmd_sense", "laser and camera readings at a pose, without processes"),
    "twin": ("scenarios.cmd_twin", "Module 1 detection on one frame, without processes"),
    "train": ("scenarios.cmd_train", "train a policy by RL (DDPG, TD3, SAC) in the twin"),
    "eval": ("scenarios.cmd_eval", "evaluate a policy"),
    "experiment": (
        "scenarios.cmd_experiment",
        "paper experiments: table5, table6, fig9, fig10, fig11, fig12, oracle",
    ),
    "up": ("scenarios.cmd_up", "launch a whole run: world keeper, APs, robots, edge, Rerun"),
    "obstacle": ("scenarios.cmd_obstacle", "list, add, move or remove obstacles in a live run"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items())
    return f"usage: darwin COMMAND [ARGS...]\n\ncommands:\n{rows}\n\n`darwin COMMAND --help` for each."


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"darwin: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module_name, _ = COMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        print(f"darwin {name}: not built yet ({module_name} is missing)", file=sys.stderr)
        return 2
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
