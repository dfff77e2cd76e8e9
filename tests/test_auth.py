"""Only the edge drives a robot: the attacks of a same-host intruder and of a buggy or restarted
sender, each against a real `darwin up` in its default mode (roles enforced by the router, header
rules in every process). One lockstep run carries every attack (CI has two cores); a second, short
run checks that `--insecure` is still today's open mode.

The attacker is a plain Zenoh client of the run's router, with the credentials of the role it
abuses (read from the run's own credentials file) or none at all.
"""

from __future__ import annotations

import json
import os
import stat
import threading
import time

import pytest
import zenoh

from proto import keys, runtime
from proto.codec import encode
from proto.messages import SCHEMA_VERSION, Clock, Command, Header, Obstacle, WorldLayout, WorldOp
from scenarios.cmd_obstacle import request
from scenarios.cmd_up import Hooks, UpConfig, credentials_path, run_up
from scenarios.launcher import PopenFactory
from tests.helpers import REPO, free_port

pytestmark = [pytest.mark.process, pytest.mark.slow]

BIG = 2**63 - 1
ATTACK_AT = 3  # tick at which the attacks go out (the robot needs ~40 to reach its target)
MOVE_AT = 12  # a real obstacle edit after the forged layout


def _hdr(run: str, sender: str, tick: int, boot: int = 1, seq: int = 1) -> Header:
    return Header(v=SCHEMA_VERSION, run=run, sender=sender, boot=boot, tick=tick, seq=seq)


class Attacker:
    """Zenoh clients of the run with the credentials of several roles; the attacks, in order."""

    def __init__(self) -> None:
        self.sessions: dict[str, zenoh.Session] = {}
        self.no_credentials_error = ""
        self.reached_router: list = []  # attack frames the launcher (the router) saw: must stay empty
        self.move_reply = None
        self.done: set[str] = set()
        self.errors: list[str] = []

    def open(self, endpoint: str, run: str, creds: runtime.Credentials) -> None:
        self.run = run
        for user in ("robot.r0", "cli", "edge", "clock", "world"):
            opts = runtime.ZenohOptions(connect=(endpoint,), user=user, password=creds.password(user))
            self.sessions[user] = zenoh.open(runtime.zenoh_config(opts))
        try:  # a client without credentials: the router never opens the transport
            zenoh.open(runtime.zenoh_config(runtime.ZenohOptions(connect=(endpoint,)))).close()
        except zenoh.ZError as exc:
            self.no_credentials_error = str(exc)

    def close(self) -> None:
        for s in self.sessions.values():
            s.close()

    def put(self, user: str, key: str, msg) -> None:
        self.sessions[user].put(key, encode(msg))

    def on_message(self, msg) -> None:
        h = getattr(msg, "h", None)
        if h is not None and h.sender == "evil":
            self.reached_router.append(msg)
        if type(msg).__name__ != "RobotTruth":
            return
        run, t = self.run, msg.h.tick
        try:
            if t >= ATTACK_AT and "attacks" not in self.done:
                self.done.add("attacks")
                # 1. a command from a robot's credentials: the router refuses the put
                self.put("robot.r0", keys.cmd(run, "r0"), Command(h=_hdr(run, "evil", t), robot_id="r0",
                         lv_mps=0.22, av_radps=2.84, ap_id="ap1", for_tick=t + 1))  # fmt: skip
                # 2. a clock stop from the CLI's credentials: refused
                self.put("cli", keys.clock(run), Clock(h=_hdr(run, "evil", t), dt_s=0.1, stop=True))
                # 3. a command with boot 2^63 - 1 from the edge's own user (a buggy edge): future_boot
                self.put("edge", keys.cmd(run, "r0"), Command(h=_hdr(run, "edge", t, boot=BIG),
                         robot_id="r0", lv_mps=0.22, av_radps=2.84, ap_id="ap1", for_tick=t + 1))  # fmt: skip
                # 4. a clock tick 2^62 from the clock's own user, with a boot of now (a restarted
                # clock: its boot passes the freshness rule), refused by the tick window
                self.put("clock", keys.clock(run), Clock(h=_hdr(run, "clock", 2**62, boot=time.time_ns()),
                         dt_s=0.1))  # fmt: skip
                # 5. a layout revision 2^63 - 1 with a phantom wall, from the keeper's own user
                wall = Obstacle(id="phantom", cx_m=1.0, cy_m=0.0, w_m=0.5, h_m=0.5)
                self.put("world", keys.world(run), WorldLayout(h=_hdr(run, "world", t), revision=BIG,
                         obstacles=[wall], cause="forged"))  # fmt: skip
            if t >= MOVE_AT and "move" not in self.done:
                self.done.add("move")
                op = WorldOp(h=_hdr(run, "cli", 0), op="move", obstacle_id="D", cx_m=1.0, cy_m=0.9)
                threading.Thread(target=self._move, args=(op,), daemon=True).start()
        except Exception as exc:  # noqa: BLE001 - reported by the test, not swallowed by the launcher
            self.errors.append(repr(exc))

    def _move(self, op) -> None:
        try:
            self.move_reply = request(self.sessions["cli"], self.run, op, 3.0)
        except Exception as exc:  # noqa: BLE001
            self.errors.append(repr(exc))


@pytest.fixture(scope="module")
def attacked(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("auth")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = f"au{os.getpid()}"
    cfg = UpConfig(
        scenario="s2", policy="none", sink=True, listen=endpoint, run_id=run_id, steps=300,
        summary=tmp / "summary.json", log_dir=tmp / "logs", run_config=tmp / "run.json", grace_s=5.0, ack_timeout_s=3.0,
    )  # fmt: skip
    attacker = Attacker()
    seen_mode: list[int] = []

    def on_ready(launcher, ep, run):
        path = credentials_path(cfg, run)
        seen_mode.append(stat.S_IMODE(path.stat().st_mode))
        attacker.open(ep, run, runtime.load_credentials(path))

    lines: list[str] = []
    try:
        result = run_up(
            cfg,
            factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO),
            hooks=Hooks(
                on_message=attacker.on_message,
                on_ready=on_ready,
                # so that an attack frame that got through the router would be seen here
                extra_keys=(f"{keys.run_prefix(run_id)}/robot/*/cmd", keys.clock(run_id)),
            ),
            out=lines.append,
            install_signals=False,
        )
    finally:
        attacker.close()
    summary = json.loads(cfg.summary.read_text())
    return result, summary, attacker, lines, seen_mode, credentials_path(cfg, run_id)


def test_every_attack_is_refused_and_the_run_reaches_its_target(attacked):
    result, summary, attacker, lines, mode, creds_file = attacked
    why = "\n".join(lines[-25:])
    assert result.exit_code == 0, why
    assert not attacker.errors, attacker.errors
    assert attacker.done == {"attacks", "move"}, why
    assert mode == [0o600] and not creds_file.exists()  # 0600 while the run lives, gone after it
    # the run is untouched: the robot arrives, no tick is lost, no child died
    r0 = summary["robots"]["r0"]
    assert r0["reached"] and r0["collisions"] == 0, why
    assert summary["clock"]["stop_reason"] == "all robots reached their target or collided"
    assert summary["lost_ticks"] == {} and summary["deaths"] == []
    # the router dropped the puts of roles that may not publish there: nothing reached it
    assert attacker.reached_router == []
    # a client without credentials was refused before it could send anything
    assert attacker.no_credentials_error
    rejects = summary["rejects"]
    # the buggy edge's boot 2^63 - 1 and the clock's tick 2^62 are refused where they land
    assert rejects["robot r0"].get("cmd/future_boot", 0) >= 1, rejects
    for who in ("robot r0", "edge", "ap ap1", "ap ap2", "world", "sink"):
        assert rejects[who].get("clock/tick_window", 0) >= 1, (who, rejects)
    # the forged revision is refused by every layout reader; the real move after it is applied
    for who in ("robot r0", "ap ap1", "ap ap2", "sink", "launcher"):
        assert rejects[who].get("world/revision_gap", 0) >= 1, (who, rejects)
    assert attacker.move_reply is not None and attacker.move_reply.ok, attacker.move_reply
    revisions = [r["revision"] for r in summary["world_revisions"]]
    assert revisions == [1, 2], summary["world_revisions"]
    assert "move D" in summary["world_revisions"][1]["cause"]
    # every child reported, and the summary table shows the rejects
    assert {"robot r0", "ap ap1", "ap ap2", "edge", "world", "sink", "launcher"} <= set(rejects)
    assert any("\n  rejects robot r0: " in line for line in lines), why
    assert any("roles enforced by the router" in line for line in lines)


def test_insecure_keeps_the_open_mode_and_says_so(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = f"in{os.getpid()}"
    cfg = UpConfig(
        scenario="s2", policy="none", sink=False, listen=endpoint, run_id=run_id, steps=15,
        insecure=True, summary=tmp_path / "s.json", log_dir=tmp_path / "logs", run_config=tmp_path / "run.json", grace_s=5.0,
    )  # fmt: skip
    seen: list = []
    opened: list[zenoh.Session] = []

    def on_ready(launcher, ep, run):
        # anyone may connect, and what it puts reaches the router (today's open mode)
        s = zenoh.open(runtime.zenoh_config(runtime.ZenohOptions(connect=(ep,))))
        opened.append(s)
        s.put(keys.edge_event(run), encode(_evil_event(run)))

    lines: list[str] = []
    try:
        result = run_up(
            cfg, factory=PopenFactory(log_dir=cfg.log_dir, cwd=REPO), hooks=Hooks(on_message=seen.append,
            on_ready=on_ready), out=lines.append, install_signals=False,
        )  # fmt: skip
    finally:
        for s in opened:
            s.close()
    assert result.exit_code == 0, lines[-20:]
    assert any("--insecure: no authentication and no access control" in line for line in lines)
    assert not (REPO / "runs" / run_id / "credentials.json").exists()
    summary = json.loads(cfg.summary.read_text())
    assert summary["clock"]["ticks"] == 15 and summary["lost_ticks"] == {}
    assert any(getattr(m, "h", None) is not None and m.h.sender == "evil" for m in seen)


def _evil_event(run: str):
    from proto.messages import EdgeEvent

    return EdgeEvent(h=_hdr(run, "evil", 0), kind="info", text="from nobody")
