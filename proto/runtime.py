"""The one place that builds Zenoh sessions for every process, plus the shared process flags.

This is the only I/O module under `proto/`; the message, codec and key modules stay pure and never
import it. It lives here (not in a new top-level package) because every process shell needs it and
the top-level packages mirror the processes (proto, twin, the process shells, scenarios).

Topology: hub and spoke on loopback by default. One router-mode session (the launcher, or
`darwin router`) listens on `tcp/127.0.0.1:7447`; every other process is a client that connects to
it. Multicast scouting is always off unless a JSON5 file turns it on. (There is no zenohd
package; a Python session in router mode is a working router.)
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import secrets
import signal
import sys
import tempfile
import threading
from collections import Counter, deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import zenoh

from proto import acl, keys
from proto.codec import MAX_FRAME_BYTES

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")
# The size bound at the transport: Zenoh drops a bigger put, query, reply or delete before any
# Python code sees it (a 10 MB frame left every child ~50 MB larger). Our codec refuses anything
# above MAX_FRAME_BYTES anyway; the headroom is Zenoh's own framing. Two Zenoh settings carry it:
# `low_pass_filter` (ingress, every key) is what drops the message: it delivers nothing above
# the bound, while `transport/link/rx/max_message_size` alone (1 GiB by default)
# still let 1.2-8 MB puts through with a 97 KiB bound
# (docs/notes/2026-12-22-roles-headers-soak.md); we set both.
MAX_MESSAGE_BYTES = MAX_FRAME_BYTES + (64 << 10)

log = logging.getLogger("darwin.runtime")


class CredentialsError(ValueError):
    """A credentials file is missing, unreadable or lacks a user; the message names the file."""


@dataclass(frozen=True)
class Credentials:
    """One run's Zenoh users and their passwords (`proto.acl`); a file of them is mode 0600."""

    run: str
    users: dict[str, str]  # user -> password
    path: Path | None = None

    def password(self, user: str) -> str:
        try:
            return self.users[user]
        except KeyError:
            where = self.path or "the credentials"
            raise CredentialsError(
                f"{where}: no credentials for user {user!r} (has {sorted(self.users)})"
            ) from None


def generate_credentials(run: str, users: list[str]) -> Credentials:
    """Fresh random passwords (128 bits each) for every user of a run."""
    keys.check_id("run id", run)
    return Credentials(run, {u: secrets.token_urlsafe(16) for u in users})


def write_credentials(path: Path, creds: Credentials, users: list[str] | None = None) -> Path:
    """Write the run's credentials (or only `users`' entries) as JSON, mode 0600 from the start:
    the file never exists with looser permissions, even for an instant."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    chosen = {u: creds.users[u] for u in (users if users is not None else sorted(creds.users))}
    text = json.dumps({"run": creds.run, "users": chosen}, indent=1) + "\n"
    return write_atomic(path, text)  # mkstemp makes the file 0600 from the start


def write_atomic(path: Path, text: str) -> Path:
    """Write `text` to a temporary file (mode 0600) in `path`'s folder, fsync it, then rename it
    over `path`: a reader sees the old file or the whole new one, never half of it."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_credentials(path: Path) -> Credentials:
    """Read a credentials file; CredentialsError (one line, naming the file) if it is unusable."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CredentialsError(f"{path}: no such credentials file") from None
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise CredentialsError(
            f"{path}: not a readable credentials file: {str(exc).splitlines()[0]}"
        ) from None
    users = doc.get("users") if isinstance(doc, dict) else None
    run = doc.get("run") if isinstance(doc, dict) else None
    if (
        not isinstance(run, str)
        or not isinstance(users, dict)
        or not all(
            isinstance(u, str) and isinstance(pw, str) and u and pw and ":" not in u
            for u, pw in users.items()
        )
    ):
        raise CredentialsError(f'{path}: expected {{"run": ID, "users": {{USER: PASSWORD, ...}}}}')
    return Credentials(run, dict(users), path)


@dataclass(frozen=True)
class ZenohOptions:
    mode: str = "client"
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    config_file: Path | None = None  # JSON5 zenoh config; flags given explicitly override it
    multicast_scouting: bool = False
    # usrpwd authentication as this user (a client of a router with access control)
    user: str | None = None
    password: str | None = None
    # a router: admit only these users and enforce the run's roles (proto.acl)
    acl: Credentials | None = None
    max_message_bytes: int = MAX_MESSAGE_BYTES

    def __post_init__(self) -> None:
        """Every field in its range, else ValueError naming it (the JSON5 file is read at open)."""
        if self.mode not in MODES:
            raise ValueError(f"zenoh mode {self.mode!r} (--mode): allowed {MODES}")
        for endpoint in (*self.connect, *self.listen):
            check_endpoint(endpoint)
        if self.user is not None and self.password is None:
            raise ValueError(f"zenoh user {self.user!r} without a password")
        if self.acl is not None and self.mode != "router":
            raise ValueError("access control is enforced by a router: use mode router")
        if self.max_message_bytes < 1:
            raise ValueError(f"max_message_bytes must be >= 1, got {self.max_message_bytes}")


def check_endpoint(endpoint: str) -> str:
    """A Zenoh endpoint (`--connect`, `--listen`) has the form PROTO/ADDRESS, else ValueError."""
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise ValueError(f"zenoh endpoint {endpoint!r}: expected PROTO/ADDRESS, e.g. {DEFAULT_ENDPOINT}")
    return endpoint


def zenoh_config(opts: ZenohOptions) -> zenoh.Config:
    """Build a zenoh.Config: the JSON5 file (if any) first, then our explicit settings on top
    (`ZenohOptions` has checked its fields)."""
    if opts.config_file is not None:
        try:
            config = zenoh.Config.from_file(str(opts.config_file))
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type; name the file
            raise ValueError(f"{opts.config_file}: not a valid zenoh JSON5 config: {exc}") from None
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps(opts.mode))
    config.insert_json5("scouting/multicast/enabled", json.dumps(opts.multicast_scouting))
    config.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
    config.insert_json5("listen/endpoints", json.dumps(list(opts.listen)))
    if opts.mode == "client":
        # A client that cannot reach its router should fail fast, not retry for ever.
        config.insert_json5("connect/timeout_ms", json.dumps(3000))
    config.insert_json5("transport/link/rx/max_message_size", json.dumps(int(opts.max_message_bytes)))
    size_filter = {
        "id": "darwin-size-bound",
        "flows": ["ingress"],
        "messages": ["put", "delete", "query", "reply"],
        "key_exprs": ["**"],
        "size_limit": int(opts.max_message_bytes),
    }
    config.insert_json5("low_pass_filter", json.dumps([size_filter]))
    if opts.user is not None:
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(opts.user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(opts.password))
    if opts.acl is not None:
        config.insert_json5("access_control", json.dumps(acl.access_control(opts.acl.run, opts.acl.users)))
    return config


@contextmanager
def open_session(opts: ZenohOptions) -> Iterator[zenoh.Session]:
    """Open a session and always close it (an unclosed session hangs the process at exit).

    A router with `opts.acl` reads its users from a dictionary file (Zenoh's usrpwd takes only a
    file): written 0600 in a private temporary directory and removed once the session is open
    (Zenoh reads it while opening)."""
    config = zenoh_config(opts)
    if opts.acl is None:
        session = zenoh.open(config)
    else:
        with tempfile.TemporaryDirectory(prefix="darwin-auth-") as tmp:  # 0700
            dictionary = Path(tmp) / "users.txt"
            fd = os.open(dictionary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write("".join(f"{u}:{pw}\n" for u, pw in sorted(opts.acl.users.items())))
            config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary)))
            session = zenoh.open(config)
    try:
        yield session
    finally:
        session.close()


def add_zenoh_args(parser: argparse.ArgumentParser, *, default_mode: str = "client") -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "--mode", choices=MODES, default=default_mode, help=f"session mode (default {default_mode})"
    )
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default {DEFAULT_ENDPOINT} for clients)",
    )
    g.add_argument("--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on, repeatable")
    g.add_argument("--zenoh-config", type=Path, metavar="FILE", help="JSON5 zenoh config; flags override it")
    g.add_argument(
        "--credentials",
        type=Path,
        metavar="FILE",
        help="the run's credentials (darwin up writes runs/<run>/credentials.json): authenticate as "
        "this process's role; a router enforces the run's roles",
    )


def options_from_args(args: argparse.Namespace, user: str | None = None) -> ZenohOptions:
    """The shared flags as options. `user`: this process's Zenoh user (`proto.acl.user_for`),
    whose password `--credentials` gives; a router given `--credentials` enforces the roles.
    CredentialsError names the file if it is unusable."""
    connect = tuple(args.connect or ())
    listen = tuple(args.listen or ())
    if not connect and not listen and args.mode != "router":
        connect = (DEFAULT_ENDPOINT,)
    if args.mode == "router" and not listen:
        listen = (DEFAULT_ENDPOINT,)
    opts = ZenohOptions(mode=args.mode, connect=connect, listen=listen, config_file=args.zenoh_config)
    path = getattr(args, "credentials", None)
    if path is None:
        return opts
    creds = load_credentials(path)
    if args.mode == "router":
        return replace(opts, acl=creds)
    if user is None:
        raise CredentialsError(f"{path}: this process has no Zenoh user")
    return replace(opts, user=user, password=creds.password(user))


def add_run_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", default="default", help="run id: the key namespace darwin/<run>/...")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


# -- the run config file ---------------------------------------------------------------------------
# `darwin up` writes one JSON file per run (runs/<run>/run.json) that holds every child's settings,
# one section per role; each child reads its section with `--config FILE` and takes only its
# identity (`--robot r0`, `--ap ap1`) from the command line. The keys of a section are the flags'
# argparse names (`--tick-timeout` is `tick_timeout`). The section gives the defaults: a flag given
# on the command line overrides it, so a child started by hand with a run's file can still change
# one setting. Every value is still checked by the process's config dataclass.
RUN_CONFIG_VERSION = 1


class RunConfigError(ValueError):
    """A run config file that cannot be used: the message names the file and the cause."""


def add_config_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="the run config darwin up writes (runs/<run>/run.json): this process's section gives the "
        "defaults, flags given here override them",
    )


def write_run_config(path: Path, run: str, roles: dict[str, dict[str, Any]]) -> Path:
    """Write the run's config atomically (a temporary file in the same folder, then a rename), so
    a child never reads half a file. Returns the absolute path."""
    path = Path(path).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps({"darwin_run_config": RUN_CONFIG_VERSION, "run": run, "roles": roles}, indent=2)
    return write_atomic(path, text + "\n")


def load_run_config(path: Path, role: str) -> dict[str, Any]:
    """One role's section of a run config file; RunConfigError naming the file and the cause."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise RunConfigError(f"{path}: cannot read the run config: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunConfigError(f"{path}: not a JSON run config: {exc}") from None
    if not isinstance(data, dict) or data.get("darwin_run_config") != RUN_CONFIG_VERSION:
        raise RunConfigError(
            f'{path}: not a run config of version {RUN_CONFIG_VERSION} (no "darwin_run_config": 1)'
        )
    roles = data.get("roles")
    if not isinstance(roles, dict) or not all(isinstance(v, dict) for v in roles.values()):
        raise RunConfigError(f'{path}: "roles" must map each role to its settings')
    if role not in roles:
        raise RunConfigError(f"{path}: no settings for role {role!r} (it has {sorted(roles)})")
    return roles[role]


def _config_value(action: argparse.Action, value: Any, where: str) -> Any:
    """The JSON value as the flag would give it, or RunConfigError naming the setting."""
    if value is None:
        return None
    if isinstance(action, argparse._StoreConstAction):  # store_true / store_false
        ok, want = isinstance(value, bool), "true or false"
    elif isinstance(action, argparse._AppendAction):
        ok, want = isinstance(value, list) and all(isinstance(v, str) for v in value), "a list of strings"
    elif action.type is int:
        ok, want = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif action.type is float:
        ok, want = isinstance(value, (int, float)) and not isinstance(value, bool), "a number"
        value = float(value) if ok else value
    else:
        ok, want = isinstance(value, str), "a string"
    if not ok:
        raise RunConfigError(f"{where}.{action.dest}: expected {want}, got {value!r}")
    if action.choices is not None and value not in action.choices:
        raise RunConfigError(f"{where}.{action.dest}: {value!r} is not one of {list(action.choices)}")
    return value


def parse_with_config(
    parser: argparse.ArgumentParser, argv: list[str] | None, role: str
) -> argparse.Namespace:
    """Parse `argv` with `role`'s section of `--config FILE` as the defaults (flags override).

    A missing or unusable file, an unknown key or a value of the wrong type print one line naming
    the file and the cause and exit 2, as argparse does for a bad flag."""
    argv = sys.argv[1:] if argv is None else list(argv)
    pre = argparse.ArgumentParser(prog=parser.prog, add_help=False)
    pre.add_argument("--config", type=Path)
    path = pre.parse_known_args(argv)[0].config
    if path is not None:
        try:
            _apply_config(parser, load_run_config(path, role), argv, f"{path}: {role}")
        except RunConfigError as exc:
            print(f"{parser.prog}: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
    return parser.parse_args(argv)


def _given_dests(parser: argparse.ArgumentParser, argv: list[str]) -> set[str]:
    """The settings `argv` names, matched as argparse matches them: an exact option, `--opt=v`, or
    a unique prefix (`--conn X` is `--connect X`, argparse's abbreviation), so the file's `connect`
    is replaced, not appended to. An ambiguous prefix names nothing here; the real parse rejects it."""
    options = {o: a.dest for a in parser._actions for o in a.option_strings}
    given = set()
    for tok in argv:
        if tok == "--":
            break
        if not tok.startswith("-"):
            continue
        name = tok.split("=", 1)[0]
        if name in options:
            given.add(options[name])
        elif tok.startswith("--") and parser.allow_abbrev:
            matches = {d for o, d in options.items() if o.startswith("--") and o.startswith(name)}
            if len(matches) == 1:
                given |= matches
    return given


def _apply_config(
    parser: argparse.ArgumentParser, values: dict[str, Any], argv: list[str], where: str
) -> None:
    actions = {a.dest: a for a in parser._actions if a.option_strings and a.dest not in ("help", "config")}
    given = _given_dests(parser, argv)
    for group in parser._mutually_exclusive_groups:  # `--viewer` given: the file's `headless` goes too
        dests = {a.dest for a in group._group_actions}
        if dests & given:
            given |= dests
    defaults = {}
    for key, value in values.items():
        action = actions.get(key)
        if action is None:
            raise RunConfigError(f"{where}: unknown setting {key!r} (known: {', '.join(sorted(actions))})")
        value = _config_value(action, value, where)
        if key not in given:  # a flag on the command line wins (an appended flag too)
            defaults[key] = value
            action.required = False
    parser.set_defaults(**defaults)


def setup_logging(level: str, name: str) -> logging.Logger:
    logging.basicConfig(level=getattr(logging, level), format=f"%(asctime)s {name} %(levelname)s %(message)s")
    return logging.getLogger(f"darwin.{name}")


def stop_on_signals() -> threading.Event:
    """SIGINT and SIGTERM set the returned event; service loops poll it and then close cleanly."""
    stop = threading.Event()

    def handler(signum: int, _frame: Any) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def declare_alive(session: zenoh.Session, run: str, role: str, ident: str) -> zenoh.LivelinessToken:
    return session.liveliness().declare_token(keys.alive(run, role, ident))


# Express puts, off by default: a put would leave at once instead of riding in the
# link's current batch (zenoh batches while a link is busy, at most
# `transport/link/tx/queue/batching/time_limit`, 1 ms by default). Measured against batching
# (docs/running.md, "Process priorities"): no gain in the round trip, the K = 4 lockstep rate
# or the K = 16 real-time latency, and more CPU per message in the router and the APs (one write
# per sample instead of one per batch), so the default keeps batching. "1" turns it on, to compare.
EXPRESS_ENV = "DARWIN_ZENOH_EXPRESS"


def express_puts() -> bool:
    return os.environ.get(EXPRESS_ENV, "0") == "1"


def reliable_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Commands, associations, truth and link states: reliable, and block rather than drop."""
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
        express=express_puts(),
    )


def ring_subscriber(session: zenoh.Session, key: str, size: int = 64) -> zenoh.Subscriber:
    """Sensor streams keep the newest N; drain with try_recv() at the top of each tick."""
    return session.declare_subscriber(key, zenoh.handlers.RingChannel(size))


def fifo_subscriber(session: zenoh.Session, key: str, size: int = 4096) -> zenoh.Subscriber:
    return session.declare_subscriber(key, zenoh.handlers.FifoChannel(size))


class InboxChannel:
    """One subscription's bounded FIFO of received items (samples or queries), filled by zenoh.

    Order is arrival order (zenoh delivers one key expression's samples in order). When the queue
    holds `size` items, a new one drops the oldest and counts it in `dropped`, as a zenoh
    RingChannel does: zenoh's thread never blocks on a slow reader. `try_recv()` and
    `undeclare()` match a channel subscriber's, so `drain()` serves both.

    `wake` (may be changed at any time): whether an arrival wakes the loop. A channel the loop
    needs only when something else wakes it (the world keeper's truth poses, the launcher's link
    states for the summary, every stream of the Rerun sink, which drains on a period) is quiet:
    each wake-up of a Python loop costs CPU, and a K = 16 run brings ~1,000 samples a tick.
    `wake_at`: wake only once this many items are queued (a robot waiting for N peers' truth).
    """

    def __init__(self, inbox: Inbox, name: str, size: int, wake: bool = True) -> None:
        if size < 1:
            raise ValueError(f"inbox channel {name}: size must be >= 1, got {size}")
        self.name = name
        self.size = size
        self.dropped = 0
        self.wake = wake
        self.wake_at = 1
        self._queue: deque[Any] = deque(maxlen=size)
        self._wake = inbox._event
        self._entity: Any = None

    def _put(self, item: Any) -> None:
        # zenoh's callback thread: append and wake, nothing else (no decoding, no locks held)
        if len(self._queue) == self.size:
            self.dropped += 1
        self._queue.append(item)
        if self.wake and len(self._queue) >= self.wake_at:
            self._wake.set()

    def try_recv(self) -> Any:
        try:
            return self._queue.popleft()
        except IndexError:
            return None

    def __len__(self) -> int:
        return len(self._queue)

    def undeclare(self) -> None:
        entity, self._entity = self._entity, None
        if entity is not None:
            entity.undeclare()


def _handler(ch: InboxChannel) -> zenoh.handlers.Callback:
    # indirect=False: the callback runs on the zenoh thread that received the sample, in arrival
    # order across every key of the session, as zenoh's own channels are filled. zenoh's default
    # (indirect=True) hands each subscription to its own Python thread, and then, e.g., the clock's
    # tick t + 1 could be appended before the edge's command for t + 1 that arrived first: the
    # robot would step with the old command and lockstep would no longer reproduce the env.
    return zenoh.handlers.Callback(ch._put, indirect=False)


class Inbox:
    """Event-driven input for one service loop.

    Every subscription is a zenoh callback subscriber whose callback only appends the sample to
    its channel's deque and sets one `threading.Event`. The loop blocks in `wait(timeout_s)`
    (GIL released, woken at once by an arrival) and then drains each channel with `try_recv()`,
    in the order it chooses, as it would drain zenoh channels. The loop does not poll: polling
    zenoh channels with try_recv and sleeping 0.3-1 ms between polls costs every process ~1,000
    wake-ups per second (most of the CPU of a K = 16 run) and makes each hop wait half a poll
    interval.

    The known zenoh-python trap ("a busy Python main thread starves zenoh callbacks") is about callbacks
    that do work while the main thread computes. These do none: the main thread waits on the
    event whenever it is idle (GIL released), so a callback waits for the GIL only while the
    main thread is busy with work that comes before the new input anyway. A process that is busy
    most of the time (the edge) lowers `sys.setswitchinterval`, so zenoh's receive thread, which
    runs the callbacks (see `_handler`), gets the GIL within that interval.
    """

    def __init__(self) -> None:
        self._event = threading.Event()
        self.channels: list[InboxChannel] = []

    def _channel(self, name: str, size: int, wake: bool = True) -> InboxChannel:
        ch = InboxChannel(self, name, size, wake)
        self.channels.append(ch)
        return ch

    def subscribe(
        self, session: zenoh.Session, key: str, size: int = 4096, *, wake: bool = True
    ) -> InboxChannel:
        ch = self._channel(key, size, wake)
        ch._entity = session.declare_subscriber(key, _handler(ch))
        return ch

    def liveliness(self, session: zenoh.Session, key: str, size: int = 1024) -> InboxChannel:
        """Liveliness tokens matching `key`, the ones already alive first (history)."""
        ch = self._channel(f"alive:{key}", size)
        ch._entity = session.liveliness().declare_subscriber(key, _handler(ch), history=True)
        return ch

    def queryable(self, session: zenoh.Session, key: str, size: int = 256) -> InboxChannel:
        """Queries on `key`; the loop replies to each one it receives."""
        ch = self._channel(f"query:{key}", size)
        ch._entity = session.declare_queryable(key, _handler(ch))
        return ch

    def wait(self, timeout_s: float) -> bool:
        """Block until something arrived since the last wait, or `timeout_s` passed; True if
        woken by an arrival. Cleared before the caller drains, so no arrival is missed."""
        woke = self._event.wait(max(0.0, timeout_s))
        self._event.clear()
        return woke

    def wake(self) -> None:
        """Wake the waiting loop from another thread. (Not from a signal handler: it runs on the
        main thread, which may hold the event's lock; loops bound their waits instead.)"""
        self._event.set()

    def dropped(self) -> dict[str, int]:
        return {ch.name: ch.dropped for ch in self.channels if ch.dropped}

    def close(self) -> None:
        for ch in reversed(self.channels):
            try:
                ch.undeclare()
            except Exception as exc:  # noqa: BLE001 - closing must go on for the others
                log.debug("undeclare %s failed: %s", ch.name, exc)
        self.channels.clear()


def drain(subscriber: zenoh.Subscriber | InboxChannel, limit: int = 100_000) -> Iterator[zenoh.Sample]:
    """Yield every sample waiting in a channel subscriber, without blocking."""
    for _ in range(limit):
        sample = subscriber.try_recv()
        if sample is None:
            return
        yield sample


@dataclass
class Counters:
    """Per-reason counters for dropped or malformed input; logged, published in summaries."""

    counts: dict[str, int] = field(default_factory=dict)

    def add(self, reason: str, n: int = 1) -> None:
        self.counts[reason] = self.counts.get(reason, 0) + n

    def get(self, reason: str) -> int:
        return self.counts.get(reason, 0)


class Rejects:
    """Every input a process refused, counted by (key kind, reason) in a `collections.Counter`.

    Kinds are `keys.parse` kinds (clock, cmd, truth, uplink, links, world, ...), reasons the
    codec's or the header rules' (`malformed`, `stale_seq`, `future_boot`, `tick_window`,
    `not_next_revision`, ...). Logged for the first few of each pair and then every 100th, so a
    fuzzing or broken sender cannot flood the log; reported at exit on one stdout line
    (`report_line`) that the launcher collects into the run summary."""

    LOGGED = 5

    def __init__(self, log: logging.Logger | None = None) -> None:
        self.counts: Counter[tuple[str, str]] = Counter()
        self.log = log

    def add(self, kind: str, reason: str, detail: object = "", n: int = 1) -> int:
        # a service's own counter names repeat the kind ("malformed_clock", "truth_stale_seq")
        reason = reason.removeprefix(f"{kind}_").removesuffix(f"_{kind}") or reason
        self.counts[(kind, reason)] += n
        total = self.counts[(kind, reason)]
        if self.log is not None and (total <= self.LOGGED or total % 100 == 0):
            self.log.warning(
                "refused %s frame (%s #%d)%s", kind, reason, total, f": {detail}" if detail else ""
            )
        return total

    def get(self, kind: str, reason: str) -> int:
        return self.counts[(kind, reason)]

    def absorb(self, counters: dict[str, int], names: tuple[str, ...]) -> None:
        """Take a core's own reject counters (`"truth_stale_seq"` -> kind truth, reason stale_seq),
        the `names` of them that are rejects (the cores also count things that are not)."""
        for name in names:
            if counters.get(name):
                kind, _, reason = name.partition("_")
                self.counts[(kind, reason)] += counters[name]  # logged by the core already

    def total(self) -> int:
        return sum(self.counts.values())

    def as_dict(self) -> dict[str, int]:
        """`{"kind/reason": n}`, sorted."""
        return {f"{k}/{r}": n for (k, r), n in sorted(self.counts.items())}

    def report_line(self, who: str) -> str:
        return f"{REJECTS_PREFIX}{json.dumps({'who': who, 'rejects': self.as_dict()})}"


# A child's last stdout line before it exits: `darwin-rejects {"who": ..., "rejects": {...}}`.
REJECTS_PREFIX = "darwin-rejects "


def parse_rejects(line: str) -> dict[str, int] | None:
    """The counts of a `Rejects.report_line`, or None if `line` is not one (or is malformed)."""
    if not line.startswith(REJECTS_PREFIX):
        return None
    try:
        doc = json.loads(line[len(REJECTS_PREFIX) :])
        counts = doc["rejects"]
    except (ValueError, KeyError, TypeError):
        return None
    if not isinstance(counts, dict):
        return None
    return {str(k): int(v) for k, v in counts.items() if isinstance(v, int) and not isinstance(v, bool)}


def kind_of(key: str) -> str:
    """The key kind for counting a reject (`keys.parse`), or "other" for a key we cannot parse."""
    try:
        return keys.parse(key).kind
    except keys.KeyExprError:
        return "other"


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for tests and the launcher's router)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
