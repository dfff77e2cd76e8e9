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


def test_acting_is_fp32_and_the_plain_mlp_whatever_the_update_dtype() -> None:
    """Issue #6 made the update bf16 where AMX exists; inference must stay the fp32 MLP it was."""
    obs = np.random.default_rng(0).random((20, 82), dtype=np.float32)
    for dtype in ddpg.UPDATE_DTYPES:
        agent = DdpgAgent.load(SHIPPED, update_dtype=dtype)
        with torch.no_grad():
            plain = torch.tanh(agent.actor.net(torch.from_numpy(obs))).numpy()  # the pre-#6 forward
        np.testing.assert_array_equal(agent.act(obs), plain)
        np.testing.assert_array_equal(Policy.load(SHIPPED).raw(obs), plain)


def test_bf16_update_tracks_fp32_and_the_dtype_is_recorded(tmp_path: Path) -> None:
    losses = {}
    for dtype in ("float32", "bfloat16"):
        agent = DdpgAgent(DdpgConfig(**{**SMALL, "hidden": (256, 256)}, update_dtype=dtype, seed=5))  # type: ignore[arg-type]
        agent.buffer = _filled(5).buffer
        assert agent.update_dtype == getattr(torch, dtype)
        losses[dtype] = [agent.update() for _ in range(3)]
        agent.save(tmp_path / f"{dtype}.pt", META)
        ck = load_checkpoint(tmp_path / f"{dtype}.pt")
        assert ck["config"]["update_dtype"] == dtype and ck["update_dtype"] == dtype
        assert DdpgAgent.load(tmp_path / f"{dtype}.pt").update_dtype == getattr(torch, dtype)
    for lf, lb in zip(losses["float32"], losses["bfloat16"], strict=True):
        # bf16 keeps 8 mantissa bits in the hidden layers; the fp32 output layers keep Q exact enough
        assert lb["critic_loss"] == pytest.approx(lf["critic_loss"], rel=0.05)
        assert lb["q_mean"] == pytest.approx(lf["q_mean"], rel=0.05, abs=1e-3)
    with pytest.raises(ValueError, match="update_dtype 'fp8' is not one of auto, float32, bfloat16"):
        DdpgConfig(obs_dim=6, act_dim=4, update_dtype="fp8")
    # "auto": bf16 only where the CPU runs it natively and the layers are wide enough to gain
    small = ddpg.resolve_update_dtype("auto", (64, 64))
    wide = ddpg.resolve_update_dtype("auto", (500, 500, 500))
    assert small == torch.float32
    assert wide == (torch.bfloat16 if ddpg.bf16_is_native() else torch.float32)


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


def _reference_update(agent: DdpgAgent, opts: tuple[torch.optim.Adam, torch.optim.Adam]) -> None:
    """The plain fp32 autograd DDPG update (as before issue #6), on the agent's own batches."""
    c, actor_opt, critic_opt = agent.config, *opts
    obs, act, rew, nxt, term = agent.buffer.sample(c.batch_size, agent.rng)
    with torch.no_grad():
        y = c.reward_scale * rew + c.gamma * (1.0 - term) * agent.critic_target(nxt, agent.actor_target(nxt))
    critic_opt.zero_grad()
    torch.nn.functional.mse_loss(agent.critic(obs, act), y).backward()
    critic_opt.step()
    actor_opt.zero_grad()
    q_pi = agent.critic(obs, agent.actor(obs))
    if c.bc_weight > 0.0 and agent.demo_obs is not None and agent.demo_act is not None:
        idx = torch.from_numpy(agent.rng.integers(0, agent.demo_obs.shape[0], size=c.batch_size))
        bc = torch.nn.functional.mse_loss(agent.actor(agent.demo_obs[idx]), agent.demo_act[idx])
        (-q_pi.mean() / q_pi.detach().abs().mean().clamp_min(1e-6) + c.bc_weight * bc).backward()
    else:
        (-q_pi.mean()).backward()
    actor_opt.step()
    with torch.no_grad():
        for net, tgt in ((agent.actor, agent.actor_target), (agent.critic, agent.critic_target)):
            for p, pt in zip(net.parameters(), tgt.parameters(), strict=True):
                pt.lerp_(p, c.tau)


def _rel_err(x: torch.Tensor, ref: torch.Tensor) -> float:
    return float((x - ref).norm() / ref.norm().clamp_min(1e-30))


@pytest.mark.parametrize(
    ("dtype", "bc_weight", "tol"), [("float32", 0.0, 1e-4), ("float32", 2.0, 1e-4), ("bfloat16", 0.0, 0.3)]
)
def test_hand_written_update_matches_autograd(dtype: str, bc_weight: float, tol: float) -> None:
    """Issue #6: the update's forward and backward are written out (ManualMlp). Same seed, same
    batches, 5 updates: how far every tensor of the four nets moved matches the plain fp32
    autograd update, relative to that move (measured: fp32 <= 3e-6, bf16 0.01-0.15, where Adam
    turns the rounding of near-zero gradients into whole steps)."""
    cfg = {**SMALL, "hidden": (256, 256), "bc_weight": bc_weight}
    fast = DdpgAgent(DdpgConfig(**cfg, update_dtype=dtype, seed=5))  # type: ignore[arg-type]
    ref = DdpgAgent(DdpgConfig(**cfg, update_dtype="float32", seed=5))  # type: ignore[arg-type]
    fast.buffer = ref.buffer = _filled(5).buffer
    demos = np.random.default_rng(2).uniform(-1, 1, size=(40, 10)).astype(np.float32)
    for agent in (fast, ref):  # the BC term (edge.training.demonstrate) when bc_weight > 0
        agent.set_demonstrations(demos[:, :6], demos[:, 6:])
    opts = (
        torch.optim.Adam(ref.actor.parameters(), lr=1e-4),
        torch.optim.Adam(ref.critic.parameters(), lr=1e-4),
    )
    names = ("actor", "critic", "actor_target", "critic_target")
    start = {n: [p.detach().clone() for p in getattr(fast, n).parameters()] for n in names}
    for _ in range(5):
        fast.update()
        _reference_update(ref, opts)
    for n in names:
        params = zip(getattr(fast, n).parameters(), getattr(ref, n).parameters(), start[n], strict=True)
        for p, q, s0 in params:
            assert _rel_err(p.detach() - s0, q.detach() - s0) < tol, n
    actor_before = [p.detach().clone() for p in fast.actor.parameters()]
    fast.update(actor=False)  # critic only (the warm-up after behaviour cloning)
    assert all(torch.equal(p, q) for p, q in zip(fast.actor.parameters(), actor_before, strict=True))


def test_bf16_gradients_match_fp32_autograd() -> None:
    """One backward pass of a 3-layer critic in bf16 against fp32 autograd: every weight, bias and
    input gradient within 10% (relative norm; measured 0.6-6%, as the autocast update had)."""
    torch.manual_seed(0)
    net = ddpg.mlp(10, (256, 256), 1)
    kernel = ddpg.ManualMlp(net, torch.bfloat16)
    x = torch.randn(64, 10)
    d_out = torch.randn(64, 1)
    out, acts = kernel.forward(x.t())  # feature-major: a column per sample
    d_in = kernel.backward(acts, d_out.t(), weight_grads=True, input_rows=slice(6, None))
    xr = x.clone().requires_grad_(True)
    expect = net(xr)
    assert _rel_err(out.t(), expect.detach()) < 0.02
    *grads, gx = torch.autograd.grad((expect * d_out).sum(), [*net.parameters(), xr])
    assert d_in is not None and _rel_err(d_in.t(), gx[:, 6:]) < 0.1
    for g, ref in zip(kernel.grads, grads, strict=True):
        assert _rel_err(g, ref) < 0.1


def test_update_sees_weights_changed_outside_it() -> None:
    """The bf16 shadow weights follow their fp32 masters: after a load_state_dict (a retraining
    swap, fine-tuning) or another optimizer's step (torch's fused Adam bumps no version counter)
    the next update computes with the new weights, exactly as an agent built with them."""
    cfg = {**SMALL, "hidden": (256, 256)}
    a = DdpgAgent(DdpgConfig(**cfg, update_dtype="bfloat16", seed=1))  # type: ignore[arg-type]
    b = DdpgAgent(DdpgConfig(**cfg, update_dtype="bfloat16", seed=2))  # type: ignore[arg-type]
    a.buffer = b.buffer = _filled(1).buffer
    a.update()  # a's shadows now hold a's weights
    x = torch.from_numpy(np.random.default_rng(0).normal(size=(16, 6)).astype(np.float32))
    bc = torch.optim.Adam(b.actor.parameters(), lr=1e-2, fused=True)
    b.actor(x).square().sum().backward()
    bc.step()
    for name in ("actor", "critic", "actor_target", "critic_target"):
        getattr(a, name).load_state_dict(getattr(b, name).state_dict())
    a.rng, b.rng = np.random.default_rng(9), np.random.default_rng(9)
    a.actor_opt, a.critic_opt = b.actor_opt, b.critic_opt  # b's fresh moments on a's parameters too
    a.actor_opt.param_groups[0]["params"] = a.actor_params
    a.critic_opt.param_groups[0]["params"] = a.critic_params
    first = a.update()
    b2 = DdpgAgent(DdpgConfig(**cfg, update_dtype="bfloat16", seed=2))  # type: ignore[arg-type]
    b2.buffer = b.buffer
    b2.actor.load_state_dict(b.actor.state_dict())
    b2.rng = np.random.default_rng(9)
    assert first == b2.update()
    opt = torch.optim.Adam(a.actor.parameters(), lr=1e-2, fused=True)
    a.actor(x).square().sum().backward()
    opt.step()  # in place, no version bump
    out, _ = a._manual("actor").forward(x.t())
    with torch.no_grad():
        assert torch.allclose(out.t(), a.actor.net(x), atol=0.02 * float(a.actor.net(x).abs().max()))
