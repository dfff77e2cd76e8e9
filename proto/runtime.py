"""The one place that builds Zenoh sessions for every process, plus the shared process flags.

This is the only I/O module under `proto/`; the message, codec and key modules stay pure and never
import it. It lives here (not in a new top-level package) because every process shell needs it and
the design card fixes the top-level layout.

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
import signal
import threading
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from proto import keys

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")

log = logging.getLogger("darwin.runtime")


@dataclass(frozen=True)
class ZenohOptions:
    mode: str = "client"
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    config_file: Path | None = None  # JSON5 zenoh config; flags given explicitly override it
    multicast_scouting: bool = False


def zenoh_config(opts: ZenohOptions) -> zenoh.Config:
    """Build a zenoh.Config: the JSON5 file (if any) first, then our explicit settings on top."""
    if opts.mode not in MODES:
        raise ValueError(f"zenoh mode {opts.mode!r}: allowed {MODES}")
    for endpoint in opts.connect + opts.listen:
        if "/" not in endpoint:
            raise ValueError(f"zenoh endpoint {endpoint!r}: expected PROTO/ADDRESS, e.g. {DEFAULT_ENDPOINT}")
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
    return config


@contextmanager
def open_session(opts: ZenohOptions) -> Iterator[zenoh.Session]:
    """Open a session and always close it (an unclosed session hangs the process at exit)."""
    session = zenoh.open(zenoh_config(opts))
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


def options_from_args(args: argparse.Namespace) -> ZenohOptions:
    connect = tuple(args.connect or ())
    listen = tuple(args.listen or ())
    if not connect and not listen and args.mode != "router":
        connect = (DEFAULT_ENDPOINT,)
    if args.mode == "router" and not listen:
        listen = (DEFAULT_ENDPOINT,)
    return ZenohOptions(mode=args.mode, connect=connect, listen=listen, config_file=args.zenoh_config)


def add_run_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", default="default", help="run id: the key namespace darwin/<run>/...")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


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


# Express puts (issue 7), off by default: a put would leave at once instead of riding in the
# link's current batch (zenoh batches while a link is busy, at most
# `transport/link/tx/queue/batching/time_limit`, 1 ms by default). Measured A/B on the 2 loaded
# cores (docs/running.md, "Process priorities"): no gain in the round trip, the K = 4 lockstep rate
# or the K = 16 real-time latency, and more CPU per message in the router and the APs (one write
# per sample instead of one per batch), so the default keeps batching. "1" turns it on for A/B.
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
    """Event-driven input for one service loop (issue 7).

    Every subscription is a zenoh callback subscriber whose callback only appends the sample to
    its channel's deque and sets one `threading.Event`. The loop blocks in `wait(timeout_s)`
    (GIL released, woken at once by an arrival) and then drains each channel with `try_recv()`,
    in the order it chooses, exactly as it drained zenoh channels before. Polling zenoh channels
    with try_recv and sleeping 0.3-1 ms between polls cost every process ~1,000 wake-ups per
    second (most of the CPU of a K = 16 run) and made each hop wait half a poll interval.

    DESIGN.md's trap ("a busy Python main thread starves zenoh callbacks") is about callbacks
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


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for tests and the launcher's router)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
