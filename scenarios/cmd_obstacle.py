"""`darwin obstacle list|add|move|remove --run R ...`: edit the true layout of a live run.

Prints the resulting revision (and the layout for `list`). Exits 1 with a clear message when the op
is refused (outside the map, overlapping a wall, an obstacle or a robot, unknown id) and 3 when no
run is reachable.

Credentials: a run that `darwin up` started in its default mode admits only its own users. The CLI
authenticates as the run's `cli` user (it may read and ask the world keeper for edits, nothing
else) with `--credentials FILE`, or else with runs/<run>/credentials.json when that file exists
(in the current directory or the repository), which `darwin up` writes for the run; without one it
connects without credentials (a run started with `--insecure`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from proto import keys, runtime
from proto.codec import ProtoError, decode, encode
from proto.messages import WorldOp, WorldOpReply
from proto.stamp import Stamper

EXIT_REFUSED = 1
EXIT_UNREACHABLE = 3
REPO = Path(__file__).resolve().parent.parent


def find_credentials(run: str) -> Path | None:
    """runs/<run>/credentials.json in the current directory, else in the repository (where
    `darwin up` typed in either writes it), else None."""
    for base in dict.fromkeys((Path.cwd(), REPO)):
        path = base / "runs" / run / "credentials.json"
        if path.is_file():
            return path
    return None


def request(session, run: str, op: WorldOp, timeout_s: float) -> WorldOpReply | None:
    for reply in session.get(keys.world_op(run), payload=encode(op), timeout=timeout_s):
        if reply.ok is not None:
            try:
                return decode(WorldOpReply, reply.ok.payload.to_bytes())
            except ProtoError as exc:
                raise RuntimeError(f"the world keeper answered with a malformed reply: {exc}") from None
    return None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="darwin obstacle", description=__doc__)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--run", default="default", help="run id (see `darwin up` output)")
    common.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the world keeper")
    runtime.add_zenoh_args(common)
    sub = parser.add_subparsers(dest="op", required=True)
    sub.add_parser("list", parents=[common], help="print the current layout")
    for name, text in (("add", "add a new obstacle"), ("move", "move (and optionally resize) an obstacle")):
        p = sub.add_parser(name, parents=[common], help=text)
        p.add_argument("id")
        p.add_argument("--x", type=float, required=True, help="centre x (m)")
        p.add_argument("--y", type=float, required=True, help="centre y (m)")
        p.add_argument("--w", type=float, help="width along x (m); default 0.56 for add")
        p.add_argument("--h", type=float, help="length along y (m); default 0.77 for add")
    p = sub.add_parser("remove", parents=[common], help="remove an obstacle")
    p.add_argument("id")
    return parser


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        keys.check_id("run id", args.run)
        if args.op != "list":
            keys.check_id("obstacle id", args.id)
        op = WorldOp(
            h=Stamper(args.run, "cli", boot=time.time_ns()).header(0),
            op=args.op,
            obstacle_id=getattr(args, "id", ""),
            cx_m=getattr(args, "x", None),
            cy_m=getattr(args, "y", None),
            w_m=getattr(args, "w", None),
            h_m=getattr(args, "h", None),
        )
        # Validate locally too, so NaN or absurd sizes fail before they reach the network.
        decode(WorldOp, encode(op))
    except (keys.KeyExprError, ProtoError, ValueError) as exc:
        print(f"darwin obstacle: invalid request: {exc}", file=sys.stderr)
        return 2
    if args.credentials is None:
        args.credentials = find_credentials(args.run)
    try:
        opts = runtime.options_from_args(args, user="cli")  # proto.acl: read + ask for edits
    except ValueError as exc:  # CredentialsError, a bad endpoint
        print(f"darwin obstacle: {exc}", file=sys.stderr)
        return 2
    try:
        with runtime.open_session(opts) as session:
            reply = request(session, args.run, op, args.timeout)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error when no router answers
        how = f" as user 'cli' of {args.credentials}" if args.credentials else " without credentials"
        print(
            f"darwin obstacle: no run reachable at {', '.join(opts.connect)}{how}: {str(exc).split(' at ')[0]}",
            file=sys.stderr,
        )
        return EXIT_UNREACHABLE
    if reply is None:
        print(
            f"darwin obstacle: no world keeper answered for run {args.run!r} within {args.timeout:g} s",
            file=sys.stderr,
        )
        return EXIT_UNREACHABLE
    if not reply.ok:
        print(
            f"darwin obstacle: refused: {reply.error} (layout unchanged at revision {reply.revision})",
            file=sys.stderr,
        )
        return EXIT_REFUSED
    if args.op == "list":
        print(f"revision {reply.revision}: {len(reply.obstacles)} obstacle(s)")
        for o in reply.obstacles:
            print(f"  {o.id:<8} centre ({o.cx_m:7.3f}, {o.cy_m:7.3f}) m  size {o.w_m:.2f} x {o.h_m:.2f} m")
    else:
        print(f"revision {reply.revision}: {args.op} {args.id} ok")
    return 0
