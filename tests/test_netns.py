"""Multi-host, emulated: a process in its own network namespace reaches the router over a veth pair.

The namespace has no route to the host's loopback, so the only way in is the veth link (as from a
robot on another host). Skips, saying why, when namespaces are unavailable (not root, no `ip`, a
container without CAP_SYS_ADMIN).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys

import pytest

from proto import acl, keys, runtime
from scenarios.cmd_up import Hooks, UpConfig, build_specs, child_settings, resolve, run_up
from scenarios.exchange import ping
from scenarios.launcher import ChildSpec, PopenFactory
from tests.helpers import REPO, free_port


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=10)


def _namespaces_unavailable() -> str | None:
    if shutil.which("ip") is None:
        return "the `ip` tool (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"dprobe{os.getpid()}"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


REASON = _namespaces_unavailable()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"network namespaces unavailable: {REASON}")


@pytest.fixture
def veth():
    """A namespace joined to the host by a veth pair: host 10.213.N.1/30, namespace 10.213.N.2/30."""
    n = os.getpid() % 200 + 20
    ns, host_if, ns_if = f"dn{os.getpid()}", f"vh{os.getpid()}"[:15], f"vn{os.getpid()}"[:15]
    host_ip, ns_ip = f"10.213.{n}.1", f"10.213.{n}.2"
    _ip("netns", "add", ns)
    try:
        _ip("link", "add", host_if, "type", "veth", "peer", "name", ns_if)
        _ip("link", "set", ns_if, "netns", ns)
        _ip("addr", "add", f"{host_ip}/30", "dev", host_if)
        _ip("link", "set", host_if, "up")
        _ip("-n", ns, "addr", "add", f"{ns_ip}/30", "dev", ns_if)
        _ip("-n", ns, "link", "set", ns_if, "up")
        _ip("-n", ns, "link", "set", "lo", "up")
        yield ns, host_ip
    finally:
        _ip("link", "del", host_if, check=False)  # also removes the peer
        _ip("netns", "del", ns, check=False)


def test_the_namespace_only_reaches_the_router_over_the_veth(veth, children):
    ns, host_ip = veth
    port = free_port()
    endpoint = f"tcp/{host_ip}:{port}"
    router = children.python("-m", "scenarios.cli", "router", "--listen", endpoint)
    children.wait_for_line(router, "router ready")
    # The echo server runs inside the namespace: loopback there is not the host's loopback.
    probe = subprocess.run(
        ["ip", "netns", "exec", ns, sys.executable, "-c",
         f"import socket; s=socket.socket(); s.settimeout(1); print(s.connect_ex(('127.0.0.1', {port})))"],
        capture_output=True, text=True, timeout=20,
    )  # fmt: skip
    assert probe.stdout.strip() != "0", "the namespace must not see the host's loopback"
    echo = subprocess.Popen(
        ["ip", "netns", "exec", ns, sys.executable, "-m", "scenarios.exchange", "echo", "--run", "nsx",
         "--connect", endpoint],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    children.procs.append(echo)
    children.wait_for_line(echo, "echo ready")
    with runtime.open_session(runtime.ZenohOptions(connect=(endpoint,))) as session:
        results = ping(session, "nsx")
    assert results and all(r.ok for r in results), [(r.kind, r.note) for r in results if not r.ok]


@pytest.mark.skipif(
    importlib.util.find_spec("robot_agent.__main__") is None
    or importlib.util.find_spec("edge.__main__") is None
    or importlib.util.find_spec("ap_emulator.__main__") is None,
    reason="needs robot_agent, ap_emulator and edge processes (python -m robot_agent / ap_emulator / edge)",
)
def test_a_robot_in_its_own_namespace_is_served_by_the_edge(veth, tmp_path):
    """With the run's roles enforced (the default): the remote robot authenticates with its own
    credentials file, holding only its own entry, as one copied to another host would."""
    ns, host_ip = veth
    endpoint = f"tcp/{host_ip}:{free_port()}"
    run_id = f"ns{os.getpid()}"
    creds = tmp_path / "credentials.json"
    cfg = UpConfig(
        scenario="s2", steps=30, policy="none", sink=False, listen=endpoint, run_id=run_id,
        summary=tmp_path / "s.json", log_dir=tmp_path / "logs", run_config=tmp_path / "run.json", grace_s=5.0,
        insecure=False, credentials=creds,
    )  # fmt: skip
    sc, path = resolve(cfg)
    # the robot's own file, as `darwin up --remote-robot r0` writes it beside the run's
    remote = tmp_path / "credentials-robot.r0.json"
    specs = []
    assert child_settings(cfg, sc, path, run_id, endpoint, credentials=creds)["robot"]["credentials"]
    for s in build_specs(cfg, sc, run_id):
        if s.role == "robot":  # the robot "on another host": only the veth leads to the router
            # with its own credentials file: the flag overrides the run config's
            argv = (*s.argv, "--credentials", str(remote))
            s = ChildSpec(s.role, s.ident, ("ip", "netns", "exec", ns, *argv))
        specs.append(s)
    # written before any child starts: the run's file, then the robot's own entry beside it
    run_creds = runtime.generate_credentials(
        run_id, acl.users_for([r.id for r in sc.robots], [a.id for a in sc.aps])
    )
    runtime.write_credentials(creds, run_creds)
    runtime.write_credentials(remote, run_creds, ["robot.r0"])
    commands: list = []
    result = run_up(
        cfg,
        factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO),
        specs=specs,
        hooks=Hooks(on_message=commands.append, extra_keys=(f"{keys.run_prefix(run_id)}/robot/*/cmd",)),
        out=lambda s: None,
        install_signals=False,
    )
    summary = json.loads(cfg.summary.read_text())
    assert result.exit_code == 0, result.error
    r0 = summary["robots"]["r0"]
    assert not r0["lost"] and (r0["steps"] >= 30 or r0["reached"])
    assert summary["lost_ticks"].get("robot r0", 0) == 0
    served = {m.for_tick for m in commands if type(m).__name__ == "Command" and m.robot_id == "r0"}
    assert len(served) >= 20, f"the edge sent commands for only {len(served)} ticks"
    assert json.loads(remote.read_text())["users"].keys() == {"robot.r0"}
