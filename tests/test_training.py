"""Training works end to end: the learner (edge.learner) learns from scratch on a small floor,
`darwin train` resumes, survives Ctrl-C with its checkpoint intact, and refuses bad input in one
line; `darwin eval` evaluates what it wrote."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from edge.ddpg import CheckpointError
from edge.env import DarwinEnv, DarwinParallelEnv, EnvConfig
from edge.learner import LearnerConfig, fine_tune, load_learner, make_learner
from edge.policy import Policy
from edge.training import evaluate, make_env
from scenarios import cmd_eval, cmd_train
from twin.scenario import Pose2D, load_scenario, with_robot_count

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--net-arch", "32,32", "--eval-trials", "1", "--batch-size", "32", "--learning-starts", "50"]


@pytest.fixture(scope="module")
def empty_s2():
    sc = load_scenario("s2")

    def make() -> DarwinEnv:
        return DarwinEnv(sc, layout=(), config=EnvConfig(max_steps=100, outage_db=-50.0))

    return make


def _trials(env: DarwinEnv, n: int, seed: int) -> list[dict]:
    core, rng = env.core, np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = core.sample_free_point(rng)
        t = core.sample_free_point(rng, [(p.x_m, p.y_m)])
        start = Pose2D(p.x_m, p.y_m, float(rng.uniform(-np.pi, np.pi)))
        out.append({"starts": {"r0": start}, "targets": {"r0": t}})
    return out


# The learning test: TD3 from scratch on the empty S2 floor (no shelves, no outage, 100-step
# trials, random starts and targets, some too far to reach in 100 steps), 3,500 env steps of a
# 64 x 64 net. A seed passes when its trained actor's return on 10 fixed trials beats its own
# untrained actor's by a fifth of the untrained return's size; the test needs K of the N seeds.
# Measured with the default exploration noise (Ornstein-Uhlenbeck, sigma 0.1) at 3,500 steps,
# seeds 0 / 1 / 2: untrained -2,626 / -2,245 / -2,602, trained -233 / -1,898 / -1,869 (gains 91 %,
# 15 %, 28 %: seeds 0 and 2 pass); at 2,000 steps 63 %, 15 %, 27 %. About 30 s per seed on a core.
K_OF_N = (2, 3)
LEARN_STEPS = 3_500


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_td3_learns_from_scratch_on_a_small_floor_for_k_of_n_seeds(empty_s2) -> None:
    torch.set_num_threads(1)
    trials = _trials(empty_s2(), 10, seed=99)
    passed, results = 0, []
    for seed in range(K_OF_N[1]):
        cfg = LearnerConfig(
            net_arch=(64, 64), batch_size=64, learning_starts=200, train_max_steps=100, seed=seed
        )
        learner = make_learner(empty_s2, cfg)
        before = evaluate(learner.export_policy(), empty_s2(), 10, options_list=trials)["summary"][
            "avg_return"
        ]
        learner.learn(LEARN_STEPS, eval_every=0)
        after = evaluate(learner.export_policy(), empty_s2(), 10, options_list=trials)["summary"][
            "avg_return"
        ]
        results.append((seed, before, after))
        passed += int(after - before > 0.2 * abs(before))
        if passed >= K_OF_N[0]:
            break  # K seeds passed: the rest cannot change the verdict
    assert passed >= K_OF_N[0], results


def _covering_radius_m(core, points, start) -> float:
    """The farthest any eligible free cell (not beside the start) lies from its nearest point."""
    cells = np.asarray(core._spawn_cells, float)
    cells = cells[np.hypot(cells[:, 0] - start.x_m, cells[:, 1] - start.y_m) >= 0.8]
    pts = np.array([(p.x_m, p.y_m) for p in points])
    return float(
        np.hypot(cells[:, None, 0] - pts[None, :, 0], cells[:, None, 1] - pts[None, :, 1]).min(1).max()
    )


def test_selection_targets_cover_the_floor_better_than_random_draws() -> None:
    from edge.env_config import MIN_START_TARGET_M
    from edge.training import cover_targets, eval_targets

    env = DarwinEnv(load_scenario("s2"))
    core = env.core
    start = core.scenario.robots[0].start
    spread = [o["targets"]["r0"] for o in cover_targets(core, 40, seed=500)]
    assert spread == [o["targets"]["r0"] for o in cover_targets(core, 40, seed=500)]  # reproducible
    assert len({(p.x_m, p.y_m) for p in spread}) == 40
    for p in spread:
        assert np.hypot(p.x_m - start.x_m, p.y_m - start.y_m) >= MIN_START_TARGET_M
        assert core.scenario.map.contains(p.x_m, p.y_m, 0.3)
    # Farthest-point sampling leaves no part of the floor far from a target: every eligible free
    # cell is within 0.4 m of one (0.36 m measured), where 40 random draws leave gaps of 0.51 to
    # 1.35 m over seeds 0-29 (0.58-0.71 m at the three seeds here), mostly in the corners.
    random_m = [
        _covering_radius_m(core, [o["targets"]["r0"] for o in eval_targets(core, 40, seed)], start)
        for seed in (500, 1000, 7)
    ]
    assert _covering_radius_m(core, spread, start) < 0.4 < 0.5 < min(random_m), random_m
    with pytest.raises(ValueError, match="n must be >= 1"):
        core.sample_cover(0, seed=1)


def test_mixed_selection_is_half_detours_and_all_cover_without_shelves() -> None:
    from edge.training import cover_targets, mixed_targets, needs_detour

    core = DarwinEnv(load_scenario("s2")).core
    mixed = mixed_targets(core, 11, seed=500)
    assert len(mixed) == 11
    cover, detours = mixed[:6], mixed[6:]
    assert [o["targets"] for o in cover] == [o["targets"] for o in cover_targets(core, 6, seed=500)]
    assert all(needs_detour(core, o["starts"]["r0"], o["targets"]["r0"]) for o in detours)
    empty = DarwinEnv(load_scenario("s1")).core  # no shelves: no pair needs a detour
    assert [o["targets"] for o in mixed_targets(empty, 6, 500)] == [
        o["targets"] for o in cover_targets(empty, 6, 500)
    ]


def test_training_selects_on_the_named_target_set(empty_s2, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = LearnerConfig(net_arch=(16, 16), batch_size=16, learning_starts=50, train_max_steps=40, seed=3)
    learner = make_learner(empty_s2, cfg)
    seen = []
    plain = learner.evaluate

    def evaluate(*a, **kw):
        seen.append(kw["targets"])
        return plain(*a, **kw)

    monkeypatch.setattr(learner, "evaluate", evaluate)
    learner.learn(100, eval_every=50, eval_trials=2, eval_max_steps=20, select_targets="mixed")
    assert seen == ["mixed", "mixed"]


def test_selection_targets_differ_per_robot_within_a_trial() -> None:
    from edge.training import cover_targets

    core = DarwinParallelEnv(with_robot_count(load_scenario("s2"), 3))
    for o in cover_targets(core, 9, seed=3):
        assert set(o["targets"]) == {"r0", "r1", "r2"}
        assert len({(t.x_m, t.y_m) for t in o["targets"].values()}) == 3


def test_evaluations_do_not_change_what_a_seed_trains(empty_s2) -> None:
    # Selection evaluates and copies actors between updates; none of that may draw from the RNG
    # training draws from, or the same seed trains differently under another selection set.
    cfg = LearnerConfig(net_arch=(16, 16), batch_size=16, learning_starts=50, train_max_steps=40, seed=3)
    plain = make_learner(empty_s2, cfg)  # seeds torch's and numpy's global generators
    plain.learn(300, eval_every=0)
    judged = make_learner(empty_s2, cfg)  # seeds them again: both learners start from one state
    judged.learn(300, eval_every=100, eval_trials=2, eval_max_steps=20)
    assert len(judged.state.evals) == 3 and judged.state.best_actor is not None
    a, b = plain.export_policy().actor.state_dict(), judged.export_policy().actor.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_parallel_robots_train_as_one_vec_env() -> None:
    core = DarwinParallelEnv(load_scenario("s2"), robot_ids=["r0", "r1", "r2"])
    learner = make_learner(
        core, LearnerConfig(net_arch=(16, 16), learning_starts=20, batch_size=16, train_max_steps=30)
    )
    assert learner.vec_env.num_envs == 3
    learner.learn(90, eval_every=0)
    assert learner.env_steps == 90 and learner.model.replay_buffer.pos == 30  # 3 robots a row
    assert len(core.agents) == 3  # finished robots were respawned, none parked


@pytest.mark.parametrize(
    ("change", "cause"),
    [
        ({"algo": "ppo"}, "unknown algo 'ppo'"),
        ({"device": "tpu"}, "unknown device 'tpu'"),
        ({"net_arch": ()}, "net_arch must be"),
        ({"net_arch": (0, 4)}, "net_arch must be"),
        ({"lr": 0.0}, "lr must be in"),
        ({"lr": float("nan")}, "lr must be a finite number"),
        ({"batch_size": 0}, "batch_size must be in"),
        ({"gamma": 1.5}, "gamma must be in"),
        ({"noise": -0.1}, "noise must be in"),
        ({"noise_kind": "pink"}, "unknown noise_kind 'pink'"),
        ({"ou_theta": 0.0}, "ou_theta must be in"),
        ({"ap_noise": 2.5}, "ap_noise must be in"),
        ({"train_max_steps": 0}, "train_max_steps must be in"),
        ({"seed": -1}, "seed must be in"),
    ],
)
def test_learner_config_refuses_bad_values(change: dict, cause: str) -> None:
    with pytest.raises(ValueError, match=cause.replace("(", r"\(")):
        LearnerConfig(**change)


@pytest.mark.parametrize(("kind", "lag1"), [("ou", 1.0 - 0.15), ("normal", 0.0)])
def test_exploration_noise_is_the_named_process(empty_s2, kind: str, lag1: float) -> None:
    """Ornstein-Uhlenbeck noise is correlated step to step (x' = (1 - theta) x + sigma N(0, 1):
    lag-1 autocorrelation 1 - theta, stationary std sigma / sqrt(1 - (1 - theta)^2)); Gaussian
    noise is not. Both have the configured sigma's scale and are drawn per action dimension."""
    cfg = LearnerConfig(noise_kind=kind, noise=0.1, ou_theta=0.15, seed=0)
    noise = make_learner(empty_s2, cfg).model.action_noise
    np.random.seed(0)  # stable-baselines3's noise draws from numpy's global generator
    x = np.stack([noise() for _ in range(20_000)])  # (steps, action dims)
    assert x.shape[1] == 2 + 2  # lv, av and S2's two AP outputs
    r1 = np.mean([np.corrcoef(x[:-1, j], x[1:, j])[0, 1] for j in range(x.shape[1])])
    assert abs(r1 - lag1) < 0.03, r1
    std = 0.1 / np.sqrt(1.0 - (1.0 - 0.15) ** 2) if kind == "ou" else 0.1
    assert abs(x.std() / std - 1.0) < 0.1, x.std()


def test_ap_noise_sets_the_sigma_of_the_ap_outputs_only(empty_s2) -> None:
    """`ap_noise` is the exploration sigma of the M AP outputs; lv and av keep `noise`."""
    cfg = LearnerConfig(noise_kind="normal", noise=0.1, ap_noise=0.02, seed=0)
    noise = make_learner(empty_s2, cfg).model.action_noise
    np.random.seed(0)
    std = np.stack([noise() for _ in range(20_000)]).std(axis=0)  # lv, av, ap1, ap2
    assert np.allclose(std, [0.1, 0.1, 0.02, 0.02], rtol=0.05), std
    assert LearnerConfig.from_json(cfg.to_json()).ap_noise == 0.02  # a checkpoint resumes with it


def test_checkpoints_from_before_noise_kind_resume_with_gaussian_noise() -> None:
    old = {k: v for k, v in LearnerConfig(noise_kind="ou").to_json().items() if k != "noise_kind"}
    assert LearnerConfig.from_json(old).noise_kind == "normal"
    assert LearnerConfig.from_json(LearnerConfig(noise_kind="ou").to_json()).noise_kind == "ou"


def test_paper_ddpg_is_sec_5_2() -> None:
    cfg = LearnerConfig.paper_ddpg()
    assert (cfg.algo, cfg.net_arch, cfg.lr) == ("ddpg", (500, 500, 500), 1e-4)


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_every_algo_exports_the_policy_the_edge_loads(tmp_path: Path, algo: str) -> None:
    env = DarwinEnv(load_scenario("s2"))
    learner = make_learner(env, LearnerConfig(algo=algo, net_arch=(16, 16), learning_starts=10, batch_size=8))
    learner.learn(30, eval_every=0)
    obs, _ = env.reset(seed=3)
    path = tmp_path / "p.pt"
    learner.write_policy(path)
    pol = Policy.load(path)
    with torch.no_grad():  # the file's actor is the model's deterministic action
        want, _ = learner.model.predict(obs, deterministic=True)
    np.testing.assert_allclose(pol.raw(obs), want, atol=1e-5)
    # the file carries the critic that trained the actor, and fine-tuning starts from it
    want_q = learner.model.critic.state_dict()
    assert pol.critic is not None and set(pol.critic) == set(want_q)
    cfg = LearnerConfig(algo=algo, net_arch=(16, 16), learning_starts=10, batch_size=8)
    fresh = fine_tune(path, lambda: DarwinEnv(load_scenario("s2")), 0, cfg, eval_every=0)
    assert fresh.critic_source == "policy file"
    for net in (fresh.model.critic, fresh.model.critic_target):
        for k, v in net.state_dict().items():
            torch.testing.assert_close(v, want_q[k])
    tuned = fine_tune(path, lambda: DarwinEnv(load_scenario("s2")), 20, cfg, eval_every=0)
    assert tuned.env_steps == 20


def test_fine_tune_starts_a_new_critic_when_the_files_does_not_fit(tmp_path: Path) -> None:
    env = DarwinEnv(load_scenario("s2"))
    learner = make_learner(
        env, LearnerConfig(algo="ddpg", net_arch=(16, 16), learning_starts=10, batch_size=8)
    )
    learner.learn(20, eval_every=0)
    path = tmp_path / "ddpg.pt"
    learner.write_policy(path)
    # DDPG has one Q net, TD3 two: the TD3 fine-tune says why it starts a new critic
    td3 = LearnerConfig(algo="td3", net_arch=(16, 16), learning_starts=10, batch_size=8)
    tuned = fine_tune(path, lambda: DarwinEnv(load_scenario("s2")), 0, td3, eval_every=0)
    assert tuned.critic_source.startswith("new (critic has Q nets")
    ck = torch.load(path, weights_only=True)
    ck["critic"] = {k: torch.full_like(v, float("inf")) for k, v in ck["critic"].items()}
    torch.save(ck, tmp_path / "inf.pt")
    with pytest.raises(CheckpointError, match=r"inf\.pt: non-finite weights in critic\."):
        Policy.load(tmp_path / "inf.pt")


def test_learner_checkpoint_refuses_bad_files(tmp_path: Path) -> None:
    env = DarwinEnv(load_scenario("s2"))
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_learner(tmp_path / "none.ckpt", env)
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"\x00" * 10)
    with pytest.raises(CheckpointError, match=r"bad\.ckpt: not a readable checkpoint"):
        load_learner(bad, env)
    learner = make_learner(env, LearnerConfig(net_arch=(16, 16), learning_starts=10, batch_size=8))
    learner.learn(20, eval_every=0)
    good = tmp_path / "good.ckpt"
    learner.save(good)
    data = good.read_bytes()
    (tmp_path / "cut.ckpt").write_bytes(data[: len(data) // 3])
    with pytest.raises(CheckpointError, match=r"cut\.ckpt: not a readable checkpoint"):
        load_learner(tmp_path / "cut.ckpt", env)
    ck = torch.load(good, weights_only=True)
    ck["best_actor"] = {"net.0.weight": torch.full((2, 2), float("nan"))}
    torch.save(ck, tmp_path / "nan.ckpt")
    with pytest.raises(CheckpointError, match=r"nan\.ckpt: non-finite weights"):
        load_learner(tmp_path / "nan.ckpt", env)
    with pytest.raises(CheckpointError, match="cannot change"):
        load_learner(good, env, net_arch=(8,))


def test_train_resume_then_eval_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))  # what stable-baselines3's logger uses
    out = tmp_path / "c.ckpt"
    argv = ["--scenario", "s2", *TINY, "--eval-every", "100", "--out", str(out), "--patience", "0"]
    assert cmd_train.main([*argv, "--steps", "200", "--quiet"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["env_steps"] == 200 and Path(first["policy"]).is_file()
    assert cmd_train.main([*argv, "--steps", "300", "--resume"]) == 0
    cap = capsys.readouterr()
    result = json.loads(cap.out)
    assert result["env_steps"] == 300 and result["updates"] > first["updates"]
    assert "200/300" in cap.err  # the progress bar starts at the resumed position
    rows = [json.loads(x) for x in Path(result["evals"]).read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [100, 200, 300]
    res = tmp_path / "e.json"
    assert (
        cmd_eval.main(["--scenario", "s2", "--policy", result["policy"], "--trials", "2", "--json", str(res)])
        == 0
    )
    summary = json.loads(res.read_text())["summary"]
    for key in ("success_rate", "collisions", "avg_steps", "avg_step_reward", "ap_share", "outage_ratio"):
        assert key in summary
    assert "share on ap1" in capsys.readouterr().out
    # a new and a resumed learner leave no stable-baselines3 log folder behind
    assert [p.name for p in temp.iterdir() if p.name.startswith("SB3-")] == []


def test_train_records_the_handover_weight_in_the_learned_policy(tmp_path: Path) -> None:
    out = tmp_path / "h.ckpt"
    argv = ["--scenario", "s4", "--strategy", "learned", "--handover-weight", "2", *TINY]
    argv += ["--steps", "100", "--eval-every", "100", "--out", str(out), "--quiet", "--patience", "0"]
    assert cmd_train.main(argv) == 0
    pol = Policy.load(out.with_suffix(".pt"))
    assert pol.strategy == "learned" and pol.ap_rule.handover_weight == 2.0


def test_ctrl_c_leaves_the_last_checkpoint_and_resume_continues(tmp_path: Path) -> None:
    out = tmp_path / "c.ckpt"
    cmd = [sys.executable, "-m", "scenarios.cli", "train", "--scenario", "s1", *TINY]
    cmd += ["--eval-every", "100", "--steps", "100000", "--out", str(out), "--quiet", "--patience", "0"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def default_sigint() -> None:
        # A suite started in the background by a non-interactive shell (`.ci/run &`) inherits
        # SIGINT ignored, and so would the child: give it the disposition a terminal's Ctrl-C meets.
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    try:
        # Hang guards, not timings: the first checkpoint and the exit after SIGINT take seconds on
        # an idle machine and much longer beside other jobs on 2 shared cores.
        deadline = time.monotonic() + 90
        while not out.is_file() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert out.is_file(), proc.communicate(timeout=30)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()  # reaps it and closes its pipes
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert "the last checkpoint" in stderr and "intact" in stderr
    learner = load_learner(out, DarwinEnv(load_scenario("s1")))
    assert learner.env_steps >= 100 and learner.env_steps % 100 == 0
    Policy.load(out.with_suffix(".pt"))


@pytest.mark.parametrize(
    ("argv", "cause"),
    [
        (["--scenario", "s2", "--algo", "ppo"], "--algo 'ppo' is not one of ddpg, td3, sac"),
        (["--scenario", "s2", "--device", "tpu"], "unknown device 'tpu'"),
        (["--scenario", "s2", "--steps", "0"], "--steps 0 out of range"),
        (["--scenario", "s2", "--omega", "-1"], "--omega -1.0 out of range"),
        (["--scenario", "s2", "--threads", "0"], "--threads 0 out of range"),
        (["--scenario", "s2", "--handover-weight", "-1"], "--handover-weight -1.0 out of range"),
        (["--scenario", "s2", "--net-arch", "3,x"], "--net-arch '3,x'"),
        (["--scenario", "s2", "--lr", "-1"], "lr must be in"),
        (["--scenario", "s2", "--noise-kind", "pink"], "unknown noise_kind 'pink'"),
        (["--scenario", "s2", "--resume", "--out", "/nonexistent/x.ckpt"], "does not exist"),
        (
            ["--scenario", "s2", "--select-targets", "detours"],
            "--select-targets 'detours' is not one of cover, mixed",
        ),
        (["--scenario", "s2", "--dead-zone-targets", "1.5"], "--dead-zone-targets 1.5 out of range"),
        (["--scenario", "s1", "--dead-zone-targets", "0.2"], "S1 has no dead zone"),
        (["--scenario", "s2", "--layout-jitter", "-1"], "--layout-jitter -1.0 out of range"),
        (["--scenario", "nope"], "nope"),
    ],
)
def test_train_refuses_bad_input(argv: list[str], cause: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cmd_train.main(argv) == 2
    err = capsys.readouterr().err
    assert cause in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_without_a_gpu_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cmd_train.main(["--scenario", "s2", "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert "torch sees no GPU" in err and len(err.strip().splitlines()) == 1


def test_train_with_dead_zone_targets_reports_the_pool_it_draws_from(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "dz.ckpt"
    argv = ["--scenario", "s2", "--steps", "200", "--eval-every", "200", "--eval-trials", "1"]
    assert cmd_train.main([*argv, "--dead-zone-targets", "0.5", "--out", str(out), "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out)
    # S2's dead zones: a few percent of its free floor (the figure docs/notes quote)
    assert 0 < res["dead_cells"] < 0.1 * res["free_cells"], res
    assert Policy.load(out.with_suffix(".pt")).meta["dead_zone_targets"] == 0.5


@pytest.mark.parametrize(
    ("move", "cause"),
    [
        (["Z", "1.0", "0.0"], "unknown obstacle 'Z'; known: A, D"),
        (["D", "9.0", "0.0"], "reaches outside the map"),
        (["D", "0.1", "0.0"], "r0"),  # dropped on the robot's start
        (["D", "one", "0.0"], "X and Y must be numbers"),
    ],
)
def test_eval_refuses_a_shelf_move_it_cannot_make(move, cause, capsys: pytest.CaptureFixture[str]) -> None:
    policy = ROOT / "scenarios" / "policies" / "s2.pt"
    assert cmd_eval.main(["--scenario", "s2", "--policy", str(policy), "--move-shelf", *move]) == 2
    err = capsys.readouterr().err
    assert cause in err and len(err.strip().splitlines()) == 1, err


def test_eval_with_a_moved_shelf_drives_on_that_layout(tmp_path: Path) -> None:
    from edge.training import needs_detour

    policy = ROOT / "scenarios" / "policies" / "s2.pt"
    out = tmp_path / "moved.json"
    argv = [
        "--scenario",
        "s2",
        "--policy",
        str(policy),
        "--trials",
        "1",
        "--fixed-target",
        "--json",
        str(out),
    ]
    assert cmd_eval.main([*argv, "--move-shelf", "D", "1.0", "0.0"]) == 0
    res = json.loads(out.read_text())
    assert res["config"]["moved_shelves"] == {"D": [1.0, 0.0]}
    # the layout it drove on: D across the scenario's straight run from its start to its target
    sc = load_scenario("s2")
    layout = cmd_eval.moved_layout(sc, [["D", "1.0", "0.0"]])
    env = DarwinEnv(sc, layout)
    spec = sc.robots[0]
    assert needs_detour(env.core, spec.start, spec.target) and not needs_detour(
        DarwinEnv(sc).core, spec.start, spec.target
    )
    # and the run drove on it: the straight run the floor's own layout allows is gone
    assert cmd_eval.main(argv) == 0
    plain = json.loads(out.read_text())
    assert plain["config"]["moved_shelves"] == {}
    assert res["trials"][0]["steps"] > plain["trials"][0]["steps"] + 20, (res["trials"], plain["trials"])


def test_eval_refuses_a_missing_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cmd_eval.main(["--scenario", "s2", "--policy", str(tmp_path / "none.pt")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err


def test_eval_on_cover_targets_scores_selection_trials(tmp_path: Path) -> None:
    from edge.training import cover_targets

    policy = ROOT / "scenarios" / "policies" / "s2.pt"
    out = tmp_path / "e.json"
    argv = ["--scenario", "s2", "--policy", str(policy), "--trials", "3", "--seed", "500"]
    assert cmd_eval.main([*argv, "--targets", "cover", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["config"]["targets"] == "cover"
    # the same trials, built here, give the same steps: the CLI ran cover_targets' trials
    pol = Policy.load(policy)
    m = pol.meta
    env = make_env(
        load_scenario("s2"),
        strategy=pol.strategy,
        omega=m.get("omega"),
        kappa=m.get("kappa"),
        outage_db=m.get("outage_db"),
        initial_ap=res["config"]["initial_ap"],
        assoc_control=res["config"]["assoc_control"],
        ap_rule=pol.ap_rule,
    )
    again = evaluate(pol, env, 3, seed=500, options_list=cover_targets(env.core, 3, 500))
    assert [t["steps"] for t in res["trials"]] == [t["steps"] for t in again["trials"]]


@pytest.mark.parametrize(
    ("extra", "cause"),
    [
        (["--targets", "grid"], "--targets 'grid' is not one of random, cover"),
        (["--targets", "cover", "--fixed-target"], "--fixed-target and --targets cover"),
    ],
)
def test_eval_refuses_bad_targets(extra: list[str], cause: str, capsys: pytest.CaptureFixture[str]) -> None:
    policy = str(ROOT / "scenarios" / "policies" / "s2.pt")
    assert cmd_eval.main(["--scenario", "s2", "--policy", policy, *extra]) == 2
    err = capsys.readouterr().err
    assert cause in err and len(err.strip().splitlines()) == 1, err


def test_planner_goes_around_a_shelf_and_pursuit_follows_it() -> None:
    from edge.planner import Planner, pursuit_command
    from twin.scenario import Point2D

    env = DarwinEnv(load_scenario("s2"))
    shelf = env.core.layout[1]  # D at (1.5, -1.0)
    # from north of the shelf to its south-east corner: the straight line crosses the shelf
    start, target = Point2D(1.5, -0.1), Point2D(shelf.x_max_m + 0.35, shelf.y_min_m + 0.1)
    path, length = Planner(env.core).plan(start, target)
    assert length > abs(start.y_m - target.y_m)
    for x, y in path[:-1]:  # every waypoint keeps the safety clearance from the shelf
        dx = max(shelf.x_min_m - x, 0.0, x - shelf.x_max_m)
        dy = max(shelf.y_min_m - y, 0.0, y - shelf.y_max_m)
        assert np.hypot(dx, dy) >= 0.26 - 1e-9
    lv, av, idx = pursuit_command(path, 0, start.x_m, start.y_m, 0.0, 0.22, 2.84)
    assert idx == 0 and 0.0 <= lv <= 0.22 and abs(av) <= 2.84


@pytest.mark.parametrize(
    ("argv", "cause"),
    [
        (["nope"], "unknown experiment 'nope'"),
        (["table5", "--steps", "-1"], "--steps -1 out of range"),
        (["table6", "--seeds", "-3"], "need distinct seeds >= 0"),
        (["fig11", "--scenario", "nope", "--quick"], "nope: no such scenario file"),
        (["fig11", "--handover-weight", "-1", "--quick"], "--handover-weight -1.0 out of range"),
    ],
)
def test_experiments_refuse_bad_input(
    argv: list[str], cause: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from scenarios import cmd_experiment

    assert cmd_experiment.main(argv) == 2
    assert cause in capsys.readouterr().err
