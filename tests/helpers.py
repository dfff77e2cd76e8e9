"""Test helpers: free loopback ports and child processes that always end."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from proto.runtime import free_tcp_port as free_port  # noqa: F401 - re-exported for tests

REPO = Path(__file__).resolve().parent.parent
os.environ.setdefault("CI", "true")  # Rerun analytics off in every child


@contextmanager
def loopback_pair():
    """A router session and a client session connected to it over loopback (free port), both
    closed on exit: (router, client)."""
    from proto import runtime

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = runtime.ZenohOptions(mode="router", connect=(), listen=(endpoint,))
    client = runtime.ZenohOptions(mode="client", connect=(endpoint,))
    with runtime.open_session(router) as rs, runtime.open_session(client) as cs:
        yield rs, cs


def port_is_free(port: int) -> bool:
    """True if no process listens on the loopback port.

    SO_REUSEADDR: a connection the router closed sits in TIME-WAIT for a minute (a kernel rule, not
    a leak) and would fail a plain bind, which made the port checks flaky.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen(1)
        except OSError:
            return False
        return True


class Children:
    """Starts python children in their own process group; at teardown, TERM then KILL and reap."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def python(self, *args: str, **kw) -> subprocess.Popen:
        proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=REPO,
            stdout=kw.pop("stdout", subprocess.PIPE),
            stderr=kw.pop("stderr", subprocess.PIPE),
            text=True,
            start_new_session=True,
            **kw,
        )
        self.procs.append(proc)
        return proc

    def wait_for_line(self, proc: subprocess.Popen, needle: str, timeout_s: float = 20.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if needle in line:
                return line
            if not line and proc.poll() is not None:
                raise AssertionError(
                    f"child exited ({proc.returncode}) before printing {needle!r}: {proc.stderr.read()}"
                )
        raise AssertionError(f"child did not print {needle!r} within {timeout_s} s")

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 5
        for proc in self.procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
            for stream in (proc.stdout, proc.stderr):
                if stream:
                    stream.close()


def link_batch(stamper, tick: int, ap_id: str, robot_id: str = "r0", **entry):
    """A `LinkBatch` of AP `ap_id` for `tick` holding one entry for `robot_id` (defaults: 20 dB,
    associated, usable; `until_tick` defaults to `tick`)."""
    from proto.messages import LinkBatch, LinkEntry

    fields = {"snr_db": 20.0, "associated": True, "outage": False, "in_handover": False, "until_tick": tick}
    fields.update(entry)
    return LinkBatch(
        h=stamper.header(tick, "links"), ap_id=ap_id, links=[LinkEntry(robot_id=robot_id, **fields)]
    )
