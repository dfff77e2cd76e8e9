"""Key expressions: every key lives under `darwin/<run>/`, so two runs on one Zenoh network never mix.

| key expression                      | what                         | publisher    |
|-------------------------------------|------------------------------|--------------|
| darwin/<run>/clock                  | lockstep tick                | launcher     |
| darwin/<run>/robot/<rid>/truth      | true pose (physics channel)  | robot        |
| darwin/<run>/truths                 | one tick's truths (relayed)  | clock        |
| darwin/<run>/robot/<rid>/uplink     | sensor frame                 | robot        |
| darwin/<run>/robot/<rid>/cmd        | downlink command             | edge         |
| darwin/<run>/ap/<aid>/links         | one tick's links (LinkBatch) | AP           |
| darwin/<run>/world                  | layout (queryable + updates) | world keeper |
| darwin/<run>/world/op               | obstacle requests (query)    | CLI          |
| darwin/<run>/edge/event             | edge events                  | edge         |
| darwin/<run>/alive/<role>/<id>      | liveliness token             | all          |
| darwin/<run>/ack/<role>/<id>        | lockstep: tick done          | all / edge   |

An AP publishes one `LinkBatch` per tick on `ap/<aid>/links` (every robot's link of the tick: a
put costs about the same whatever its size, so fewer messages make a cheaper tick). The edge's
choice of AP travels in every command (`Command.ap_id`), on no key of its own. In lockstep with an
edge only the edge acks (`Clock(acks="edge")`), and the clock relays every robot's truth of a tick in one
`TruthBatch` on `truths` for the processes started with `--truth-relay`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "darwin"
ROLES = ("launcher", "clock", "world", "robot", "ap", "edge", "cli", "sink", "router", "test")
_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


class KeyExprError(ValueError):
    """A key expression or one of its parts is invalid."""


def check_id(kind: str, value: str) -> str:
    """Ids become key-expression chunks: reject '/', wildcards and other specials."""
    if not isinstance(value, str) or not _ID.match(value) or value in (".", ".."):
        raise KeyExprError(f"bad {kind} {value!r}: use 1-64 characters from A-Z a-z 0-9 _ . -")
    return value


def run_prefix(run: str) -> str:
    return f"{ROOT}/{check_id('run id', run)}"


def clock(run: str) -> str:
    return f"{run_prefix(run)}/clock"


def truth(run: str, robot_id: str) -> str:
    return f"{run_prefix(run)}/robot/{check_id('robot id', robot_id)}/truth"


def truths(run: str) -> str:
    """The lockstep clock's relay of every robot's truth of a tick (`TruthBatch`)."""
    return f"{run_prefix(run)}/truths"


def uplink(run: str, robot_id: str) -> str:
    return f"{run_prefix(run)}/robot/{check_id('robot id', robot_id)}/uplink"


def cmd(run: str, robot_id: str) -> str:
    return f"{run_prefix(run)}/robot/{check_id('robot id', robot_id)}/cmd"


def links(run: str, ap_id: str) -> str:
    return f"{run_prefix(run)}/ap/{check_id('AP id', ap_id)}/links"


def world(run: str) -> str:
    return f"{run_prefix(run)}/world"


def world_op(run: str) -> str:
    return f"{run_prefix(run)}/world/op"


def edge_event(run: str) -> str:
    return f"{run_prefix(run)}/edge/event"


def alive(run: str, role: str, ident: str) -> str:
    if role not in ROLES:
        raise KeyExprError(f"bad role {role!r}; known: {ROLES}")
    return f"{run_prefix(run)}/alive/{role}/{check_id('id', ident)}"


def ack(run: str, role: str, ident: str) -> str:
    if role not in ROLES:
        raise KeyExprError(f"bad role {role!r}; known: {ROLES}")
    return f"{run_prefix(run)}/ack/{role}/{check_id('id', ident)}"


def all_acks(run: str) -> str:
    return f"{run_prefix(run)}/ack/**"


# Wildcard selectors for subscribers.
def all_truth(run: str) -> str:
    return f"{run_prefix(run)}/robot/*/truth"


def all_uplink(run: str) -> str:
    return f"{run_prefix(run)}/robot/*/uplink"


def all_links(run: str) -> str:
    """Every AP's link batches."""
    return f"{run_prefix(run)}/ap/*/links"


def all_alive(run: str) -> str:
    return f"{run_prefix(run)}/alive/**"


@dataclass(frozen=True)
class ParsedKey:
    run: str
    kind: str  # clock, truth(s), uplink, cmd, links, world, world_op, edge_event, alive, ack
    robot_id: str | None = None
    ap_id: str | None = None
    role: str | None = None
    ident: str | None = None


def parse(key: str) -> ParsedKey:
    """Parse a concrete key expression back into its parts; raises KeyExprError naming the key."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeyExprError(f"not a darwin key: {key!r}")
    run, rest = parts[1], parts[2:]
    try:
        check_id("run id", run)
        match rest:
            case ["clock"]:
                return ParsedKey(run, "clock")
            case ["truths"]:
                return ParsedKey(run, "truths")
            case ["robot", rid, ("truth" | "uplink" | "cmd") as kind]:
                return ParsedKey(run, kind, robot_id=check_id("robot id", rid))
            case ["ap", aid, "links"]:
                return ParsedKey(run, "links", ap_id=check_id("AP id", aid))
            case ["edge", "event"]:
                return ParsedKey(run, "edge_event")
            case ["world"]:
                return ParsedKey(run, "world")
            case ["world", "op"]:
                return ParsedKey(run, "world_op")
            case [("alive" | "ack") as kind, role, ident] if role in ROLES:
                return ParsedKey(run, kind, role=role, ident=check_id("id", ident))
    except KeyExprError as exc:
        raise KeyExprError(f"{key!r}: {exc}") from None
    raise KeyExprError(f"unknown darwin key: {key!r}")
