"""One launcher owns the run's child processes (in the manner of honcho's manager).

`Launcher` starts every child through an injected process factory, waits for each one's "ready"
line, turns child output and exits into events on one queue, reports a child that dies with its
role and exit code, and stops them all: TERM to each child's process group, a grace period, then
KILL, and every child is reaped. Which deaths end the run is the caller's policy (`critical`):
the world keeper, an AP or the edge dying stops the run; a robot dying only loses that robot; the
Rerun sink dying loses the recording but not the run.

`PopenFactory` is the real factory: `subprocess.Popen` (never a bare fork after a zenoh session
is open: the child hangs), each child in its own session so that a Ctrl-C in the terminal reaches
only the launcher, which then stops the children in order. Child stdout and stderr are copied to
one log file per child, and the last lines are kept for the death report. Tests inject a fake
factory and a fake clock, so the launcher's logic runs without processes.
"""

from __future__ import annotations

import logging
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from proto.runtime import parse_rejects

READY = re.compile(r"\bready\b")
CRITICAL_ROLES = ("world", "ap", "edge")  # without these the run means nothing: stop it
TAIL_LINES = 20
log = logging.getLogger("darwin.launcher")

# Scheduling priority by role (docs/running.md "Process priorities"): how much nicer than
# the launcher each child runs. The latency path is the router (inside the launcher), the edge and
# the APs (the edge gates each uplink on their link states); the robots' sensing is part of the
# real sensing-to-command delay. The world keeper (it only answers obstacle edits) and the Rerun
# sink (it records and drains on a 20 ms period, ~35 ms of CPU per K = 16 tick) are off the path:
# they yield the CPU to it. Lowering the robots as well (robot=5) showed no gain on a shared,
# loaded machine, where the CPU they give up goes mostly to other jobs. Only lowering is done:
# raising a priority needs privileges.
DEFAULT_NICE = {"world": 10, "sink": 10}
NICE_ENV = "DARWIN_NICE"  # e.g. "robot=5,sink=15" replaces the defaults; "off" lowers nothing


def parse_nice(text: str) -> dict[str, int]:
    """`role=N,...` (N = 0..19, added to the launcher's own nice) or `off`; ValueError names the
    bad item."""
    text = text.strip()
    if text in ("", "off", "0"):
        return {}
    out: dict[str, int] = {}
    for item in text.split(","):
        role, sep, value = item.strip().partition("=")
        try:
            n = int(value)
        except ValueError:
            n = -1
        if not sep or not role or not 0 <= n <= 19:
            raise ValueError(
                f"{NICE_ENV} item {item.strip()!r}: expected ROLE=N with N in 0..19 "
                "(how much lower than the launcher; raising needs privileges), or 'off'"
            )
        out[role] = n
    return out


def nice_from_env(env: dict[str, str] | None = None) -> dict[str, int]:
    """The priorities `DARWIN_NICE` asks for, else the defaults; LaunchError if it is malformed
    (`darwin up` reports it and starts nothing)."""
    text = (os.environ if env is None else env).get(NICE_ENV)
    if text is None:
        return dict(DEFAULT_NICE)
    try:
        return parse_nice(text)
    except ValueError as exc:
        raise LaunchError(str(exc)) from None


@dataclass(frozen=True)
class ChildSpec:
    role: str  # world, ap, robot, edge, sink
    ident: str
    argv: tuple[str, ...]
    ready: bool = True  # wait for a line containing the word "ready" on stdout

    @property
    def name(self) -> str:
        return self.role if self.role == self.ident else f"{self.role} {self.ident}"

    @property
    def critical(self) -> bool:
        return self.role in CRITICAL_ROLES


@dataclass(frozen=True)
class ChildEvent:
    name: str
    kind: str  # "out" (stdout line), "err" (stderr line), "exit"
    line: str = ""
    returncode: int | None = None


class ChildHandle(Protocol):
    pid: int

    def signal_group(self, sig: int) -> None: ...


ProcessFactory = Callable[[ChildSpec, Callable[[ChildEvent], None]], ChildHandle]


@dataclass
class Death:
    spec: ChildSpec
    returncode: int | None
    tail: list[str]

    def describe(self) -> str:
        rc = self.returncode
        how = f"killed by {signal.Signals(-rc).name}" if rc is not None and rc < 0 else f"exit code {rc}"
        return f"{self.spec.name} died ({how})"


class LaunchError(RuntimeError):
    """A child failed to start or to become ready; the message names it and why."""


@dataclass
class _Child:
    spec: ChildSpec
    handle: ChildHandle
    ready: bool = False
    returncode: int | None = None
    exited: bool = False
    stopping: bool = False  # we asked it to stop: its exit is not a death
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=TAIL_LINES))


class Launcher:
    def __init__(
        self,
        specs: Iterable[ChildSpec],
        factory: ProcessFactory,
        *,
        now: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        grace_s: float = 5.0,
        out: Callable[[str], None] = print,
        echo_lines: bool = False,
    ) -> None:
        self.specs = list(specs)
        names = [s.name for s in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate child names: {sorted(n for n in names if names.count(n) > 1)}")
        self.factory = factory
        self.now, self.sleep = now, sleep
        self.grace_s = grace_s
        self.out = out
        self.echo_lines = echo_lines
        self.events: queue.Queue[ChildEvent] = queue.Queue()
        self.children: dict[str, _Child] = {}
        self.deaths: list[Death] = []
        # each child's refused input by "kind/reason", from its last `darwin-rejects` line
        self.rejects: dict[str, dict[str, int]] = {}

    # -- starting -------------------------------------------------------------------------------
    def start(self, ready_timeout_s: float = 60.0, should_abort: Callable[[], bool] = lambda: False) -> None:
        """Start every child in order, then wait until all have printed their ready line.

        Raises LaunchError naming the child (and its last output) if one exits or stays silent.
        The caller must call `stop_all()` afterwards in every case (children already started).
        """
        for spec in self.specs:
            try:
                handle = self.factory(spec, self.events.put)
            except OSError as exc:
                raise LaunchError(f"cannot start {spec.name} ({' '.join(spec.argv)}): {exc}") from None
            self.children[spec.name] = _Child(spec, handle, ready=not spec.ready)
        deadline = self.now() + ready_timeout_s
        while not all(c.ready for c in self.children.values()):
            for death in self.poll():
                raise LaunchError(
                    f"{death.describe()} before it was ready; last output:\n" + "\n".join(death.tail)
                )
            if should_abort():
                raise LaunchError("interrupted while the children were starting")
            if self.now() >= deadline:
                waiting = [c.spec.name for c in self.children.values() if not c.ready]
                raise LaunchError(f"not ready within {ready_timeout_s:g} s: {', '.join(waiting)}")
            self.sleep(0.01)

    # -- events ---------------------------------------------------------------------------------
    def poll(self) -> list[Death]:
        """Handle every queued event; return the children that died since the last poll."""
        deaths: list[Death] = []
        while True:
            try:
                ev = self.events.get_nowait()
            except queue.Empty:
                return deaths
            child = self.children.get(ev.name)
            if child is None:
                continue
            if ev.kind in ("out", "err"):
                child.tail.append(ev.line.rstrip("\n"))
                if ev.kind == "out" and not child.ready and READY.search(ev.line):
                    child.ready = True
                if ev.kind == "out" and (counts := parse_rejects(ev.line)) is not None:
                    self.rejects[ev.name] = counts
                if self.echo_lines:
                    self.out(f"[{ev.name}] {ev.line.rstrip()}")
            elif ev.kind == "exit" and not child.exited:
                child.exited, child.returncode = True, ev.returncode
                if not child.stopping:
                    death = Death(child.spec, ev.returncode, list(child.tail))
                    self.deaths.append(death)
                    deaths.append(death)

    def alive(self) -> list[str]:
        return [n for n, c in self.children.items() if not c.exited]

    def returncodes(self) -> dict[str, int | None]:
        return {n: c.returncode for n, c in self.children.items()}

    # -- stopping -------------------------------------------------------------------------------
    def wait_exit(self, timeout_s: float, names: Iterable[str] | None = None) -> bool:
        """Wait until the named children (default: all) have exited; True if they all did."""
        wanted = set(self.children if names is None else names)
        deadline = self.now() + timeout_s
        while True:
            self.poll()
            if all(self.children[n].exited for n in wanted):
                return True
            if self.now() >= deadline:
                return False
            self.sleep(0.01)

    def stop_all(self, natural_exit_s: float = 0.0) -> dict[str, int | None]:
        """Stop every child: optionally let them exit on their own (after Clock(stop)), then TERM in
        reverse start order, wait `grace_s`, KILL what is left and reap it. Returns exit codes."""
        for child in self.children.values():
            child.stopping = True
        if natural_exit_s > 0:
            self.wait_exit(natural_exit_s)
        for child in reversed(list(self.children.values())):
            if not child.exited:
                _signal(child, signal.SIGTERM)
        if not self.wait_exit(self.grace_s):
            for child in self.children.values():
                if not child.exited:
                    self.out(f"launcher: {child.spec.name} ignored SIGTERM for {self.grace_s:g} s: SIGKILL")
                    _signal(child, signal.SIGKILL)
            self.wait_exit(max(self.grace_s, 5.0))
        return self.returncodes()


def _signal(child: _Child, sig: int) -> None:
    try:
        child.handle.signal_group(sig)
    except ProcessLookupError:
        pass


class _PopenHandle:
    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.pid = proc.pid

    def signal_group(self, sig: int) -> None:
        if self.proc.poll() is not None:
            return  # reaped already: the pid may belong to someone else now
        os.killpg(self.proc.pid, sig)


class PopenFactory:
    """Real children: `subprocess.Popen` in a new session, stdout and stderr read by threads.

    `nice`: how much lower than the launcher each role runs (None: `DARWIN_NICE` from `env`, else
    `DEFAULT_NICE`). It is set from here right after the child starts, not in a `preexec_fn`
    (Python code between fork and exec in a process whose zenoh threads hold locks can hang):
    `subprocess.Popen` returns once the child has exec'd, while its interpreter is still one
    thread, so every thread it starts later (zenoh's, torch's) inherits the priority. A refusal
    is logged and the child runs at the launcher's priority."""

    def __init__(
        self,
        log_dir: Path | None = None,
        cwd: Path | None = None,
        env: dict[str, str] | None = None,
        nice: dict[str, int] | None = None,
    ):
        self.log_dir = log_dir
        self.cwd = cwd
        self.env = env
        self.nice = nice_from_env(env) if nice is None else dict(nice)
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)

    def __call__(self, spec: ChildSpec, emit: Callable[[ChildEvent], None]) -> ChildHandle:
        env = dict(os.environ if self.env is None else self.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        proc = subprocess.Popen(
            list(spec.argv),
            cwd=self.cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            errors="replace",
            start_new_session=True,
        )
        lower_priority(proc.pid, self.nice.get(spec.role, 0), spec.name)
        log_file = None
        if self.log_dir is not None:
            log_file = open(self.log_dir / f"{spec.name.replace(' ', '_')}.log", "a", buffering=1)  # noqa: SIM115
        lock = threading.Lock()

        def pump(stream, kind: str) -> None:
            for line in stream:
                if log_file is not None:
                    with lock:
                        log_file.write(line)
                emit(ChildEvent(spec.name, kind, line))
            stream.close()

        err_thread = threading.Thread(target=pump, args=(proc.stderr, "err"), daemon=True)
        err_thread.start()

        def watch() -> None:
            pump(proc.stdout, "out")
            rc = proc.wait()
            err_thread.join(timeout=5)
            if log_file is not None:
                log_file.close()
            emit(ChildEvent(spec.name, "exit", returncode=rc))

        threading.Thread(target=watch, daemon=True, name=f"watch {spec.name}").start()
        return _PopenHandle(proc)


def lower_priority(pid: int, by: int, name: str) -> int | None:
    """Make process `pid` `by` steps nicer than this process (capped at 19); its new nice value,
    or None if nothing was done (by <= 0) or the system refused (logged: never a reason to fail)."""
    if by <= 0:
        return None
    try:
        target = min(19, os.getpriority(os.PRIO_PROCESS, 0) + by)
        os.setpriority(os.PRIO_PROCESS, pid, target)
        return target
    except (OSError, AttributeError) as exc:  # AttributeError: no setpriority on this platform
        log.warning("could not lower the priority of %s (pid %d) by %d: %s", name, pid, by, exc)
        return None


def python_argv(module: str, *args: str) -> tuple[str, ...]:
    return (sys.executable, "-m", module, *args)
