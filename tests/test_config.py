"""Each process's settings check themselves: a bad value is a ValueError that names the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from proto import runtime
from twin.scenario import load_scenario

S2 = load_scenario("s2")
ZENOH = runtime.ZenohOptions()


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"strategy": "nearest"}, "strategy: unknown AP strategy 'nearest'"),
        ({"strategy": "learned"}, "strategy: learned needs a trained policy"),
        ({"policy_path": Path("/nonexistent/p.pt")}, "policy_path /nonexistent/p.pt: no such checkpoint"),
        ({"detect_method": "fast"}, "detect_method 'fast'"),
        ({"tick_timeout_s": 0.0}, "tick_timeout_s must be > 0"),
        ({"tick_timeout_s": float("inf")}, "tick_timeout_s must be > 0"),
        ({"trigger_tolerance": 1.5}, "trigger_tolerance must be in [0, 1]"),
        ({"trigger_budget_steps": 0}, "trigger_budget_steps must be an integer >= 1"),
        ({"safety_budget_steps": 0}, "safety_budget_steps must be an integer >= 1"),
        ({"retrain_max_steps": 0}, "retrain_max_steps must be an integer >= 1"),
        ({"retrain_hold_ticks": -1}, "retrain_hold_ticks must be an integer >= 0 (--retrain-hold-ticks)"),
        ({"hold_cooldown_ticks": -1}, "hold_cooldown_ticks must be an integer >= 0"),
        ({"stall_retrain_ticks": -5}, "stall_retrain_ticks must be an integer >= 0 (--stall-retrain-ticks)"),
        ({"twin_event_every": 0}, "twin_event_every must be an integer >= 1"),
        ({"trigger_warmup_ticks": True}, "trigger_warmup_ticks must be an integer"),
        ({"run": "a/b"}, "run id"),
    ],
)
def test_edge_settings_name_the_bad_field(kw, needle):
    from edge.records import EdgeConfigError, EdgeSettings

    args = {"run": "cfg", "scenario": S2, "strategy": "best", **kw}
    with pytest.raises(EdgeConfigError) as err:
        EdgeSettings(**args)
    assert needle in str(err.value)
    assert isinstance(err.value, ValueError)


def test_edge_settings_accept_the_defaults_and_the_optional_fields_unset():
    from edge.records import EdgeSettings

    s = EdgeSettings(run="cfg", scenario=S2, strategy="closest", retrain_max_steps=None, retrain_hold_ticks=0)
    assert s.retrain_hold_ticks == 0 and s.tick_timeout_s > 0


def test_the_edge_cli_builds_its_settings_through_the_dataclass():
    from edge.__main__ import build_parser, settings_from_args

    args = build_parser().parse_args(["--policy", "none", "--retrain-steps", "10", "--seed", "4"])
    s = settings_from_args(args, S2, None)
    assert (s.trigger_budget_steps, s.safety_budget_steps, s.seed) == (10, 15, 4)
    assert s.strategy == S2.ap_strategy and s.policy_path is None and s.stall_retrain_ticks == 300
    off = build_parser().parse_args(["--policy", "none", "--stall-retrain-ticks", "0"])
    assert settings_from_args(off, S2, None).stall_retrain_ticks == 0
    bad = build_parser().parse_args(["--policy", "none", "--retrain-hold-ticks", "-1"])
    with pytest.raises(ValueError, match="retrain_hold_ticks"):
        settings_from_args(bad, S2, None)


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"rtf": 0.0}, "rtf: --rtf must be in (0, 1e4]"),
        ({"peer_wait_s": 11.0}, "peer_wait_s must be in [0, 10]"),
        ({"world_timeout_s": 0.0}, "world_timeout_s must be in (0, 60]"),
        ({"max_ticks": 0}, "max_ticks must be >= 1"),
        ({"run": "a b"}, "run id"),
    ],
)
def test_agent_config_names_the_bad_field(kw, needle):
    from robot_agent.service import AgentConfig

    with pytest.raises(ValueError) as err:
        AgentConfig(**{"scenario": S2, "robot_id": "r0", "run": "cfg", "zenoh": ZENOH, **kw})
    assert needle in str(err.value)


def test_agent_config_names_an_unknown_robot():
    from robot_agent.service import AgentConfig

    with pytest.raises(KeyError, match="r9"):
        AgentConfig(scenario=S2, robot_id="r9", run="cfg", zenoh=ZENOH)


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"robots": 0}, "robots (--robots) 0: allowed 1..256"),
        ({"grpc_port": 70000}, "grpc_port (--grpc-port) 70000"),
        ({"server_memory": "lots"}, "server_memory (--server-memory) lots"),
        ({"record": Path("x.txt")}, "record (--record) x.txt: the file name must end in .rrd"),
        ({"headless": False}, "give at least one of --record OUT.rrd, --viewer, --headless"),
        ({"viewer": True}, "choose one of --viewer, --headless"),
        ({"run": "*"}, "run id"),
    ],
)
def test_sink_config_names_the_bad_field(kw, needle):
    from scenarios.rerun.sink import SinkConfig

    with pytest.raises(ValueError) as err:
        SinkConfig(**{"scenario": "s2", "run": "cfg", "zenoh": ZENOH, "headless": True, **kw})
    assert needle in str(err.value)


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"relay_timeout_s": 0.0}, "relay_timeout_s must be > 0"),
        ({"poll_s": -1.0}, "poll_s must be >= 0"),
        ({"dt_s": float("nan")}, "dt_s must be > 0"),
        ({"ack_timeout_s": -1.0}, "ack_timeout_s"),
    ],
)
def test_clock_config_names_the_bad_field(kw, needle):
    from scenarios.clock import ClockConfig

    with pytest.raises(ValueError) as err:
        ClockConfig(**kw)
    assert needle in str(err.value)


def test_keeper_config_checks_the_run_id_and_its_cli_exits_2_in_one_line(capsys):
    from scenarios.world_keeper import KeeperConfig, main

    with pytest.raises(ValueError, match="run id"):
        KeeperConfig(scenario=S2, run="a/b", zenoh=ZENOH)
    assert main(["--scenario", "s2", "--run", "a/b"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "world keeper: bad run id" in err


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"mode": "hub"}, "zenoh mode 'hub' (--mode)"),
        ({"connect": ("localhost:7447",)}, "zenoh endpoint 'localhost:7447': expected PROTO/ADDRESS"),
        ({"listen": ("7447",)}, "zenoh endpoint '7447'"),
        ({"user": "edge"}, "zenoh user 'edge' without a password"),
        ({"acl": runtime.Credentials("r", {})}, "use mode router"),
        ({"max_message_bytes": 0}, "max_message_bytes must be >= 1"),
    ],
)
def test_zenoh_options_name_the_bad_field(kw, needle):
    with pytest.raises(ValueError) as err:
        runtime.ZenohOptions(**kw)
    assert needle in str(err.value)


def test_a_bad_endpoint_flag_is_one_line_and_exit_2(capsys):
    from robot_agent.__main__ import main as robot_main
    from scenarios.cmd_up import UpConfig

    assert robot_main(["--scenario", "s2", "--robot", "r0", "--connect", "nowhere"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "zenoh endpoint 'nowhere'" in err
    with pytest.raises(ValueError, match="zenoh endpoint 'here'"):
        UpConfig(listen="here")


@pytest.mark.parametrize("policy", [["--policy", "none"], []], ids=["no-policy", "shipped-policy"])
def test_the_edge_refuses_a_bad_setting_before_it_imports_torch(policy: list[str]):
    import subprocess
    import sys

    # without --policy the edge looks up the shipped checkpoint first: that lookup is torch-free too
    code = (
        "import sys; from edge.__main__ import main; "
        f"rc = main({policy + ['--tick-timeout', '0']!r}); print(rc, 'torch' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.stdout.split() == ["2", "False"], done.stderr
    assert "edge: tick_timeout_s must be > 0 s (--tick-timeout), got 0.0" in done.stderr
