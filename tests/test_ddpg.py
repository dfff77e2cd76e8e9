"""DDPG pieces: buffer, update, seeding, checkpoint round trip, atomic save, policy load."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import edge.ddpg as ddpg
from edge.ddpg import CheckpointError, DdpgAgent, DdpgConfig, ReplayBuffer, load_checkpoint
from edge.policy import Policy, decode_action, encode_action

SMALL = dict(obs_dim=6, act_dim=4, hidden=(32, 32, 32), batch_size=16, learning_starts=16, buffer_size=500)
META = {"n_aps": 2, "lv_max_mps": 0.22, "av_max_radps": 2.84, "strategy": "learned"}


def _filled(seed: int = 0) -> DdpgAgent:
    agent = DdpgAgent(DdpgConfig(**SMALL, seed=seed))  # type: ignore[arg-type]
    rng = np.random.default_rng(seed)
    for _ in range(64):
        o = rng.normal(size=6).astype(np.float32)
        agent.buffer.add(o, rng.uniform(-1, 1, 4), float(rng.normal()), o, bool(rng.random() < 0.1))
        agent.state.env_steps += 1
    return agent


def test_buffer_ring_and_terminated() -> None:
    buf = ReplayBuffer(2, 1, capacity=3)
    for i in range(5):
        buf.add(np.full(2, i), np.zeros(1), float(i), np.full(2, i), terminated=(i == 4))
    assert len(buf) == 3
    assert sorted(buf.rew.tolist()) == [2.0, 3.0, 4.0]
    assert buf.terminated[buf.rew.tolist().index(4.0)] == 1.0


def test_explore_is_uniform_then_noisy_actor_and_clipped() -> None:
    agent = _filled()
    agent.state.env_steps = 0
    a = agent.explore(np.zeros((100, 6), np.float32))
    assert a.shape == (100, 4) and a.min() >= -1 and a.max() <= 1 and a.std() > 0.4  # uniform warm-up
    agent.state.env_steps = 10_000
    b = agent.explore(np.zeros((100, 6), np.float32))
    assert b.min() >= -1 and b.max() <= 1 and b.std() < 0.4  # actor (~0) + 0.2 noise


def test_same_seed_same_updates() -> None:
    a, b = _filled(3), _filled(3)
    for _ in range(5):
        la, lb = a.update(), b.update()
    assert la == lb
    c = _filled(4)
    for _ in range(5):
        lc = c.update()
    assert lc != la


def test_soft_update_moves_targets_a_little() -> None:
    agent = _filled()
    before = [p.clone() for p in agent.actor_target.parameters()]
    agent.update()
    diffs = [float((p - q).abs().max()) for p, q in zip(agent.actor_target.parameters(), before, strict=True)]
    assert max(diffs) > 0
    online = [
        float((p.detach() - q).abs().max()) for p, q in zip(agent.actor.parameters(), before, strict=True)
    ]
    assert max(diffs) < max(online)


def test_checkpoint_round_trip_and_resume(tmp_path: Path) -> None:
    agent = _filled()
    for _ in range(3):
        agent.update()
    agent.state.trials = 7
    path = tmp_path / "a.pt"
    agent.save(path, META)
    back = DdpgAgent.load(path)
    obs = np.random.default_rng(1).normal(size=(5, 6)).astype(np.float32)
    np.testing.assert_array_equal(agent.act(obs), back.act(obs))
    assert back.state.trials == 7 and back.state.updates == 3
    for p, q in zip(agent.critic_target.parameters(), back.critic_target.parameters(), strict=True):
        assert torch.equal(p, q)
    assert back.actor_opt.state_dict()["state"].keys() == agent.actor_opt.state_dict()["state"].keys()
    pol = Policy.load(path)
    lv, av, ap = pol.act(obs[0][:6], snr_db=np.array([1.0, 2.0]))
    assert 0.0 <= lv <= 0.22 and -2.84 <= av <= 2.84 and ap in (0, 1)


def test_interrupted_save_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    agent = _filled()
    path = tmp_path / "a.pt"
    agent.save(path, META)
    old = path.read_bytes()
    agent.update()

    def dying_save(obj: object, f: object) -> None:
        f.write(b"partial")  # type: ignore[attr-defined]
        raise KeyboardInterrupt

    monkeypatch.setattr(ddpg.torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        agent.save(path, META)
    assert path.read_bytes() == old
    assert [p.name for p in tmp_path.iterdir()] == ["a.pt"]  # no temporary left behind


def test_bad_checkpoints_raise_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(bad)
    other = tmp_path / "other.pt"
    torch.save({"x": 1}, other)
    with pytest.raises(CheckpointError, match="not a darwin-ddpg"):
        load_checkpoint(other)


def test_action_encoding_round_trip() -> None:
    a = encode_action(0.11, -1.42, 1, 2, 0.22, 2.84)
    lv, av, logits = decode_action(a, 0.22, 2.84)
    assert lv == pytest.approx(0.11) and av == pytest.approx(-1.42) and int(np.argmax(logits)) == 1
    lv, av, _ = decode_action(np.array([5.0, -5.0, 0, 0]), 0.22, 2.84)
    assert lv == pytest.approx(0.22) and av == pytest.approx(-2.84)


def test_bc_term_pulls_the_actor_to_the_demonstrations(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    demo_obs = rng.normal(size=(64, 6)).astype(np.float32)
    demo_act = np.tile(np.array([0.7, -0.5, 0.9, -0.9], np.float32), (64, 1))
    errs = {}
    for w in (0.0, 5.0):
        cfg = {**SMALL, "bc_weight": w, "actor_lr": 1e-3}
        agent = DdpgAgent(DdpgConfig(**cfg, seed=1))  # type: ignore[arg-type]
        agent.buffer = _filled(1).buffer
        agent.set_demonstrations(demo_obs, demo_act)
        for _ in range(200):
            agent.update()
        errs[w] = float(np.mean((agent.act(demo_obs) - demo_act) ** 2))
    assert errs[5.0] < 0.05 and errs[5.0] < 0.2 * errs[0.0], errs
    agent.save(tmp_path / "d.pt", META)  # demonstrations survive a round trip (resume keeps the BC term)
    back = DdpgAgent.load(tmp_path / "d.pt")
    assert back.demo_act is not None and torch.equal(back.demo_act, agent.demo_act)
    with pytest.raises(ValueError, match="as many states as actions"):
        agent.set_demonstrations(demo_obs, demo_act[:3])


SHIPPED = Path(__file__).resolve().parents[1] / "scenarios" / "policies" / "s2.pt"


def test_loading_an_old_optimizer_state_keeps_the_fused_kernel(tmp_path: Path) -> None:
    agent = _filled()
    # a checkpoint as written before issue #6: Adam's default flags (fused / foreach None)
    agent.actor_opt = torch.optim.Adam(agent.actor_params, lr=1e-4)
    agent.critic_opt = torch.optim.Adam(agent.critic_params, lr=1e-4)
    agent.update()
    agent.save(tmp_path / "old.pt", META)
    assert load_checkpoint(tmp_path / "old.pt")["actor_opt"]["param_groups"][0]["fused"] is None
    back = DdpgAgent.load(tmp_path / "old.pt")
    fresh = DdpgAgent(back.config)
    for opt, ref in ((back.actor_opt, fresh.actor_opt), (back.critic_opt, fresh.critic_opt)):
        assert [g["fused"] for g in opt.param_groups] == [g["fused"] for g in ref.param_groups]
    assert back.actor_opt.state_dict()["state"].keys() == agent.actor_opt.state_dict()["state"].keys()
    back.buffer = agent.buffer
    back.update()  # the loaded moments step with the fused kernel
    with pytest.raises(ValueError, match="empty replay buffer"):
        DdpgAgent(back.config).update()


def _policy_file(tmp_path: Path, name: str = "p.pt") -> Path:
    agent = DdpgAgent(DdpgConfig(**SMALL))  # type: ignore[arg-type]
    path = tmp_path / name
    agent.export_policy(path, META)
    return path


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_policy_with_non_finite_weights_is_refused_naming_the_file(tmp_path: Path, value: float) -> None:
    path = _policy_file(tmp_path)
    ck = torch.load(path, weights_only=True)
    ck["actor"]["net.2.weight"][3, 1] = value
    torch.save(ck, path)
    with pytest.raises(CheckpointError, match=r"p\.pt: non-finite weights in actor\.net\.2\.weight"):
        Policy.load(path)


def test_policy_with_wrong_shapes_is_refused_naming_the_file(tmp_path: Path) -> None:
    path = _policy_file(tmp_path)
    ck = torch.load(path, weights_only=True)
    ck["actor"]["net.0.weight"] = torch.zeros(32, 7)  # obs_dim 6 in the config
    torch.save(ck, path)
    with pytest.raises(CheckpointError, match=r"p\.pt: actor weights do not fit"):
        Policy.load(path)
    ck["config"]["hidden"] = "wide"
    torch.save(ck, path)
    with pytest.raises(CheckpointError, match=r"p\.pt"):
        Policy.load(path)


def test_truncated_policy_is_refused_naming_the_file(tmp_path: Path) -> None:
    path = _policy_file(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"p\.pt: not a readable checkpoint"):
        Policy.load(path)


def test_shipped_policies_load() -> None:
    for path in sorted(SHIPPED.parent.glob("s*.pt")):
        pol = Policy.load(path)
        assert pol.obs_dim == 82 and pol.n_aps == 2, path
