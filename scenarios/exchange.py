"""A process-to-process message exchange over Zenoh: every message type, strictly decoded both ways.

`python -m scenarios.exchange echo --run R --mode router --listen tcp/127.0.0.1:PORT` decodes every
sample under `darwin/R/**` by its key, re-encodes it and publishes it under `darwin/R-echo/...`.
`ping` publishes one sample of every message type and checks each echo decodes to an equal record.
It is the foundation's smoke test (`darwin demo` before the robots and edge exist, and the tests).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import zenoh

from proto import keys, runtime
from proto.codec import ProtoError, decode_any, encode
from proto.samples import sample_messages

ECHO_SUFFIX = "-echo"


def serve_echo(session: zenoh.Session, run: str, stop, counters: runtime.Counters) -> None:
    # event-driven (proto.runtime.Inbox), so a round trip measures zenoh, not two poll intervals
    inbox = runtime.Inbox()
    sub = inbox.subscribe(session, f"{keys.run_prefix(run)}/**")
    token = runtime.declare_alive(session, run, "test", "echo")
    try:
        while not stop.is_set():
            for sample in runtime.drain(sub):
                key = str(sample.key_expr)
                try:
                    parsed = keys.parse(key)
                    msg = decode_any(sample.payload.to_bytes(), robot_id=parsed.robot_id, ap_id=parsed.ap_id)
                except (ProtoError, keys.KeyExprError) as exc:
                    counters.add("malformed")
                    print(f"echo: dropped {key}: {exc}", file=sys.stderr, flush=True)
                    continue
                if parsed.kind == "alive":
                    continue
                counters.add(parsed.kind)
                echo_key = keys.run_prefix(run + ECHO_SUFFIX) + key[len(keys.run_prefix(run)) :]
                session.put(echo_key, encode(msg))
            inbox.wait(0.05)  # bounded: `stop` is checked at least this often
    finally:
        token.undeclare()
        inbox.close()


@dataclass(frozen=True)
class PingResult:
    kind: str
    key: str
    ok: bool
    rtt_ms: float
    note: str = ""


def ping(
    session: zenoh.Session, run: str, timeout_s: float = 5.0, kinds: tuple[str, ...] | None = None
) -> list[PingResult]:
    """Publish every message type once (or only those named in `kinds`, e.g. ("Ack",) for one
    clean round trip) and wait for each echo; returns one result per message."""
    inbox = runtime.Inbox()
    sub = inbox.subscribe(session, f"{keys.run_prefix(run + ECHO_SUFFIX)}/**")
    try:
        _wait_for_echo_server(session, run, timeout_s)
        messages = [(k, m) for k, m in sample_messages(run) if kinds is None or type(m).__name__ in kinds]
        sent: dict[int, tuple[str, object, float]] = {}
        for i, (key, msg) in enumerate(messages):
            sent[i] = (key, msg, time.perf_counter())
            session.put(key, encode(msg))
        pending = dict(sent)
        results: list[PingResult] = []
        deadline = time.monotonic() + timeout_s
        while pending and time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                inbox.wait(min(0.05, max(0.0, deadline - time.monotonic())))
                continue
            echo = decode_any(sample.payload.to_bytes())
            for i, (key, msg, t0) in list(pending.items()):
                if echo == msg:
                    results.append(
                        PingResult(type(msg).__name__, key, True, 1e3 * (time.perf_counter() - t0))
                    )
                    del pending[i]
                    break
        for key, msg, _ in pending.values():
            results.append(PingResult(type(msg).__name__, key, False, float("nan"), "no echo"))
        return results
    finally:
        inbox.close()


def _wait_for_echo_server(session: zenoh.Session, run: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if list(session.liveliness().get(keys.alive(run, "test", "echo"), timeout=0.5)):
            time.sleep(0.05)  # let the echo server's subscriber reach our router, too
            return
        time.sleep(0.05)
    raise TimeoutError(f"no echo server alive on run {run!r} after {timeout_s} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scenarios.exchange", description=__doc__)
    parser.add_argument("role", choices=("echo", "ping"))
    runtime.add_run_args(parser)
    runtime.add_zenoh_args(parser)
    args = parser.parse_args(argv)
    opts = runtime.options_from_args(args)
    stop = runtime.stop_on_signals()
    counters = runtime.Counters()
    with runtime.open_session(opts) as session:
        if args.role == "echo":
            print("echo ready", flush=True)
            serve_echo(session, args.run, stop, counters)
            print(f"echo stopped: {counters.counts}", flush=True)
            return 0
        results = ping(session, args.run)
        for r in results:
            print(f"{r.kind:<14} {'ok' if r.ok else 'FAILED':<7} {r.rtt_ms:7.2f} ms  {r.key} {r.note}")
        return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
