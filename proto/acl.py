"""Who may publish what: the run's roles as Zenoh users and the router's access-control rules (pure).

`darwin up` gives every process of a run its own Zenoh user (usrpwd authentication) and opens its
router with the `access_control` block `access_control(run, users)` returns. The router then
refuses, before any Python code sees them:
- a client without valid credentials (the transport is never opened);
- a put, reply, queryable or liveliness token on a key its user does not own.

| user           | may put on darwin/<run>/...                          | other rights                       |
|----------------|------------------------------------------------------|------------------------------------|
| `robot.<rid>`  | robot/<rid>/truth, robot/<rid>/uplink, ack/robot/<rid> | token alive/robot/<rid>          |
| `ap.<aid>`     | ap/<aid>/links, ack/ap/<aid>                         | token alive/ap/<aid>               |
| `edge`         | robot/*/cmd, edge/event, ack/edge/*                  | token alive/edge/*                 |
| `clock`        | clock, truths                                        | token alive/clock/*, launcher/*    |
| `world`        | world                                                | queryable + replies on world, world/op |
| `sink`         | nothing                                              | token alive/sink/*                 |
| `cli`          | nothing                                              | query world/op (obstacle edits)    |

Every user may subscribe to, watch the liveliness of and query the layout of its own run, and
receive anything of its run (egress); nothing outside darwin/<run>/** is allowed (default deny),
so a user of one run cannot touch another run on the same router. The launcher's own session is
the router: Zenoh's interceptors filter what crosses a link, not the router's local session, so
the clock it runs needs no credentials; `clock` is for `python -m scenarios.clock` and for a
launcher that joins someone else's router (`darwin up --connect`).

Zenoh checks rules against each message on the router: a put from a robot's user on a command
key is dropped there and never reaches the robot (docs/architecture.md, "Roles on the wire").
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from proto import keys

# Zenoh 1.x ACL message kinds (zenoh-config AclMessage).
ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
SINGLE_ROLES = ("edge", "clock", "world", "sink", "cli")


def user_for(role: str, ident: str = "") -> str:
    """The Zenoh user name of a process: `robot.<rid>`, `ap.<aid>`, or the role itself.
    ('.' not ':': the router's dictionary file is `user:password` lines.)"""
    if role in ("robot", "ap"):
        return f"{role}.{keys.check_id(f'{role} id', ident)}"
    if role not in SINGLE_ROLES:
        raise ValueError(f"no Zenoh user for role {role!r}; known: robot, ap, {', '.join(SINGLE_ROLES)}")
    return role


def users_for(robot_ids: Iterable[str], ap_ids: Iterable[str]) -> list[str]:
    """Every user of a run with these robots and APs."""
    return (
        [user_for("robot", r) for r in robot_ids] + [user_for("ap", a) for a in ap_ids] + list(SINGLE_ROLES)
    )


def _grants(user: str, p: str) -> list[tuple[list[str], list[str]]]:
    """(messages, key expressions) this user may send into the router (ingress), beyond reading."""
    role, _, ident = user.partition(".")
    if role == "robot":
        return [
            (["put"], [f"{p}/robot/{ident}/truth", f"{p}/robot/{ident}/uplink", f"{p}/ack/robot/{ident}"]),
            (["liveliness_token"], [f"{p}/alive/robot/{ident}"]),
        ]
    if role == "ap":
        return [
            (["put"], [f"{p}/ap/{ident}/links", f"{p}/ack/ap/{ident}"]),
            (["liveliness_token"], [f"{p}/alive/ap/{ident}"]),
        ]
    if role == "edge":
        return [
            (["put"], [f"{p}/robot/*/cmd", f"{p}/edge/event", f"{p}/ack/edge/*"]),
            (["liveliness_token"], [f"{p}/alive/edge/*"]),
        ]
    if role == "clock":
        return [
            (["put"], [f"{p}/clock", f"{p}/truths"]),
            (["liveliness_token"], [f"{p}/alive/clock/*", f"{p}/alive/launcher/*"]),
        ]
    if role == "world":
        return [
            (["put", "declare_queryable", "reply"], [f"{p}/world", f"{p}/world/op"]),
            (["liveliness_token"], [f"{p}/alive/world/*"]),
        ]
    if role == "sink":
        return [(["liveliness_token"], [f"{p}/alive/sink/*"])]
    if role == "cli":
        return [(["query"], [f"{p}/world/op"]), (["liveliness_token"], [f"{p}/alive/cli/*"])]
    raise ValueError(f"unknown Zenoh user {user!r}")


def access_control(run: str, users: Iterable[str]) -> dict[str, Any]:
    """The router's `access_control` config block for one run (see the module docstring)."""
    p = keys.run_prefix(run)
    users = sorted(set(users))
    rules: list[dict[str, Any]] = [
        # what everyone receives from the router, and may ask it for: the whole run, read-only
        {"id": "egress", "permission": "allow", "flows": ["egress"], "messages": list(ALL_MESSAGES),
         "key_exprs": [f"{p}/**"]},
        {"id": "read", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": [f"{p}/**"]},
        # late joiners ask the world keeper for the current layout
        {"id": "layout", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": [f"{p}/world"]},
    ]  # fmt: skip
    subjects: list[dict[str, Any]] = [{"id": "run", "usernames": users}]
    policies: list[dict[str, Any]] = [
        {"id": "run", "rules": ["egress", "read", "layout"], "subjects": ["run"]}
    ]
    for user in users:
        ids = []
        for i, (messages, key_exprs) in enumerate(_grants(user, p)):
            rid = f"{user}#{i}"
            rules.append(
                {"id": rid, "permission": "allow", "flows": ["ingress"], "messages": messages,
                 "key_exprs": key_exprs}
            )  # fmt: skip
            ids.append(rid)
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"id": user, "rules": ids, "subjects": [user]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
