"""The Rerun viewers the sink starts: the real binary (not the `bin/rerun` wrapper, whose child
would outlive a kill), bound to 127.0.0.1, in its own process group, killed with the group."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path


def rerun_binary() -> Path:
    """The real viewer binary (bin/rerun is a Python wrapper whose child would outlive a kill)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).with_name("rerun")
    if not exe.exists():
        raise FileNotFoundError(f"no Rerun viewer binary at {exe}")
    return exe


def start_viewer(port: int, headless: bool = False, extra: tuple[str, ...] = ()) -> subprocess.Popen:
    """A Rerun viewer listening on 127.0.0.1:port, in its own process group (killed with killpg)."""
    args = [str(rerun_binary()), "--bind", "127.0.0.1", "--port", str(port), "--hide-welcome-screen"]
    if headless:
        args.append("--headless")
    env = dict(os.environ)
    env.setdefault("CI", "true")  # analytics off
    return subprocess.Popen(
        [*args, *extra],
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def display_missing() -> str | None:
    """Why a native (windowed) viewer cannot start here, or None."""
    if any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")):
        return None
    return "--viewer needs a display (DISPLAY and WAYLAND_DISPLAY are unset): use --headless or --record"


def wait_listening(proc: subprocess.Popen, port: int, timeout_s: float = 10.0) -> None:
    """Wait until a viewer we started listens on 127.0.0.1:port; raise naming why it did not."""
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(
                f"the Rerun viewer exited with code {proc.returncode} before listening on port {port}"
            )
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"the Rerun viewer did not listen on 127.0.0.1:{port} within {timeout_s} s")


def stop_process_group(proc: subprocess.Popen, grace_s: float = 3.0) -> None:
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=grace_s)
    except ProcessLookupError:
        pass
