"""The Rerun sink: one process subscribes to every key of a run and logs it into one recording.

    python -m scenarios.rerun_sink --scenario s2 --run R [--robots K] --connect tcp/127.0.0.1:P \
        [--record OUT.rrd] [--viewer | --headless] [--grpc-port N] [--recording-id ID]

The service itself is `scenarios.rerun.sink`; this module is its command line only. `darwin up`
starts it with `--config FILE` (the `sink` section of the run config file; flags given override
it); `SinkConfig` checks every value.

- `--record OUT.rrd` streams the recording to a file (flushed every ~2 s and on SIGTERM / SIGINT).
- `--headless` hosts a Rerun gRPC server on 127.0.0.1:`--grpc-port` (never 0.0.0.0; default 0: a
  free port, printed in the ready line, so two runs at once both record): open it later with
  `rerun --connect rerun+http://127.0.0.1:N/proxy`. The server keeps at most `--server-memory`
  (default 32MiB) of the recording for viewers that connect later and drops the oldest beyond it,
  so a headless sink without `--record` stays bounded however long the run.
- `--viewer` starts a native viewer (the real binary, not the `bin/rerun` wrapper) bound to
  127.0.0.1:`--grpc-port` and streams to it. After a clean stop the window stays open for its user
  (`--close-viewer` closes it); on an error the viewer's process group is killed.

`--render IN.rrd OUT.png` renders a recording with a headless viewer instead (docs/rerun.md).

Prints "sink ready" once every subscription is declared, and "sink stopped: ..." at exit.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import zenoh

from proto import keys, runtime
from scenarios.rerun.render import render_recording
from scenarios.rerun.sink import SinkConfig, main_config
from twin.scenario import ScenarioError


def _render_cli(rrd: Path, png: Path) -> int:
    if not rrd.is_file():
        print(f"rerun_sink: --render {rrd}: no such file", file=sys.stderr)
        return 2
    if png.suffix != ".png":
        print(f"rerun_sink: --render ... {png}: the output name must end in .png", file=sys.stderr)
        return 2
    try:
        shots = render_recording(rrd, png, views="all")
    except (RuntimeError, TimeoutError, ConnectionError) as exc:
        print(f"rerun_sink: cannot render {rrd}: {exc}", file=sys.stderr)
        return 1
    for path in shots.values():
        print(f"rendered {path}", flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m scenarios.rerun_sink", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--scenario", default="s2", help="scenario file or shipped name (default s2)")
    parser.add_argument("--robots", type=int, help="robot count K (twin.scenario.with_robot_count)")
    parser.add_argument("--record", type=Path, metavar="OUT.rrd", help="stream the recording to this file")
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--viewer", action="store_true", help="start a native viewer on 127.0.0.1")
    out.add_argument("--headless", action="store_true", help="host a gRPC server on 127.0.0.1 for viewers")
    parser.add_argument(
        "--grpc-port", type=int, default=0, help="viewer / gRPC server port (default 0: a free one)"
    )
    parser.add_argument(
        "--server-memory",
        default="32MiB",
        help="--headless: how much of the recording the gRPC server keeps for late viewers (default 32MiB)",
    )
    parser.add_argument("--recording-id", help="recording id (default: derived from the run id)")
    parser.add_argument("--no-heatmap", action="store_true", help="skip the per-AP SNR heat maps")
    parser.add_argument(
        "--close-viewer", action="store_true", help="--viewer: close the viewer when the sink stops"
    )
    parser.add_argument(
        "--render",
        nargs=2,
        type=Path,
        metavar=("IN.rrd", "OUT.png"),
        help="instead of recording: render IN.rrd with a headless viewer (Mesa software Vulkan) into "
        "OUT.png, plus one OUT.<view>.png per view, and exit",
    )
    runtime.add_run_args(parser)
    runtime.add_zenoh_args(parser)
    runtime.add_config_arg(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = runtime.parse_with_config(build_parser(), argv, "sink")
    log = runtime.setup_logging(args.log_level, "sink")
    if args.render:
        return _render_cli(*args.render)
    try:
        cfg = SinkConfig(
            scenario=args.scenario,
            run=args.run,
            zenoh=runtime.options_from_args(args, user="sink"),  # proto.acl: read-only
            robots=args.robots,
            record=args.record,
            viewer=args.viewer,
            headless=args.headless,
            grpc_port=args.grpc_port,
            server_memory=args.server_memory,
            recording_id=args.recording_id,
            heatmap=not args.no_heatmap,
            keep_viewer=not args.close_viewer,
        )
        stop = runtime.stop_on_signals()
        return main_config(cfg, stop, log)
    except (ScenarioError, keys.KeyExprError, ValueError, FileNotFoundError) as exc:
        print(f"rerun_sink: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:
        print(f"rerun_sink: cannot reach the zenoh router: {exc}", file=sys.stderr)
        return 1
    except RuntimeError as exc:
        print(f"rerun_sink: {exc}", file=sys.stderr)
        return 1
