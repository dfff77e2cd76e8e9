"""Two processes exchange every message type over Zenoh on loopback, then stop cleanly on SIGTERM."""

from __future__ import annotations

import signal
import time

from proto import runtime
from proto.messages import MESSAGE_TYPES
from scenarios.exchange import ping
from tests.helpers import free_port, loopback_pair, port_is_free


def test_every_message_type_crosses_processes_and_sigterm_stops_cleanly(children):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    echo = children.python(
        "-m", "scenarios.exchange", "echo", "--run", "xt", "--mode", "router", "--listen", endpoint
    )
    children.wait_for_line(echo, "echo ready")
    opts = runtime.ZenohOptions(mode="client", connect=(endpoint,))
    with runtime.open_session(opts) as session:
        results = ping(session, "xt", timeout_s=10.0)
    assert {r.kind for r in results} == {t.__name__ for t in MESSAGE_TYPES}
    assert all(r.ok for r in results), [r for r in results if not r.ok]

    echo.send_signal(signal.SIGTERM)
    # SIGTERM ends the echo cleanly: exit 0 and its "stopped" line with the counts (the timeout
    # only guards a hang, it is no speed target)
    rc = echo.wait(timeout=30)
    assert rc == 0, echo.stderr.read()
    out = echo.stdout.read()
    assert "echo stopped" in out and "'uplink': 1" in out
    deadline = time.monotonic() + 10  # a guard: the port is free once the router has exited
    while not port_is_free(port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert port_is_free(port), f"port {port} still bound after the router stopped"


def test_router_command_serves_and_stops(children):
    port = free_port()
    router = children.python("-m", "scenarios.cli", "router", "--listen", f"tcp/127.0.0.1:{port}")
    children.wait_for_line(router, "router ready")
    assert not port_is_free(port)
    router.send_signal(signal.SIGINT)
    assert router.wait(timeout=5) == 0
    assert port_is_free(port)


def test_client_without_router_fails_with_a_clear_error():
    port = free_port()
    opts = runtime.ZenohOptions(mode="client", connect=(f"tcp/127.0.0.1:{port}",))
    try:
        with runtime.open_session(opts):
            raise AssertionError("a client with no router must not open")
    except Exception as exc:  # zenoh.ZError
        assert "unable to connect" in str(exc).lower() or "connect" in str(exc).lower()


def test_inbox_wakes_on_arrival_keeps_order_and_drops_the_oldest_on_overflow():
    """proto.runtime.Inbox: callbacks only append; wait() returns at once on an arrival,
    each channel keeps arrival order, a full channel drops its oldest and counts it."""
    with loopback_pair() as (rs, cs):
        inbox = runtime.Inbox()
        try:
            big = inbox.subscribe(rs, "inbox/big", 1000)
            small = inbox.subscribe(rs, "inbox/small", 3)
            time.sleep(0.3)  # the subscriptions reach the client
            assert not inbox.wait(0.05), "woke with nothing sent"
            cs.put("inbox/big", b"first")
            # True only when woken by an arrival (a timeout returns False): the wake-up is the event
            assert inbox.wait(30.0), "no wake-up on arrival"
            assert bytes(big.try_recv().payload.to_bytes()) == b"first" and big.try_recv() is None
            for i in range(200):
                cs.put("inbox/big", str(i).encode())
                cs.put("inbox/small", str(i).encode())
            deadline = time.monotonic() + 30.0  # a guard against a hang, no speed target
            got: list[int] = []
            while len(got) < 200 and time.monotonic() < deadline:
                inbox.wait(0.1)
                got += [int(s.payload.to_bytes()) for s in runtime.drain(big)]
            assert got == list(range(200))  # FIFO per key, nothing lost below the bound
            while small.dropped + len(small) < 200 and time.monotonic() < deadline:
                inbox.wait(0.1)  # each subscription has its own callback thread
            tail = [int(s.payload.to_bytes()) for s in runtime.drain(small)]
            assert tail == [197, 198, 199] and small.dropped == 197
            assert inbox.dropped() == {"inbox/small": 197}
        finally:
            inbox.close()
        assert inbox.channels == []
