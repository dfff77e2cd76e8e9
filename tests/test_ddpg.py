"""The serving policy's file format: round trip, atomic save, refusal of bad files, old files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import edge.ddpg as ddpg
from edge.ddpg import CheckpointError, load_checkpoint
from edge.policy import Policy, decode_action, encode_action

META = {"n_aps": 2, "lv_max_mps": 0.22, "av_max_radps": 2.84, "strategy": "learned"}
OBS = 82  # edge.state.state_size(2): Policy.load refuses another size for 2 APs


def _policy(seed: int = 0) -> Policy:
    return Policy.untrained(META, obs_dim=OBS, hidden=(32, 32, 32), seed=seed)


def test_policy_file_round_trip(tmp_path: Path) -> None:
    pol = _policy()
    path = tmp_path / "a.pt"
    pol.save(path, seed=5)
    back = Policy.load(path)
    obs = np.random.default_rng(1).normal(size=(5, OBS)).astype(np.float32)
    np.testing.assert_array_equal(pol.raw(obs), back.raw(obs))
    assert back.meta == META and load_checkpoint(path)["config"] == {
        "obs_dim": OBS,
        "act_dim": 4,
        "hidden": [32, 32, 32],
        "seed": 5,
    }
    lv, av, ap = back.act(obs[0], snr_db=np.array([1.0, 2.0]))
    assert 0.0 <= lv <= 0.22 and -2.84 <= av <= 2.84 and ap in (0, 1)
    assert not np.array_equal(_policy(1).raw(obs), pol.raw(obs))  # the seed sets the weights


def test_file_of_the_old_hand_written_ddpg_still_loads(tmp_path: Path) -> None:
    """Files written before edge.learner carry the old learner's settings in "config" and its
    critic, targets and demonstrations: the policy loads from the actor and the shape alone."""
    pol = _policy()
    path = tmp_path / "old.pt"
    pol.save(path)
    ck = torch.load(path, weights_only=True)
    ck["config"].update(actor_lr=1e-4, tau=0.005, bc_weight=0.0, update_dtype="auto", buffer_size=300_000)
    ck.update(critic={}, actor_target=ck["actor"], update_dtype="float32", demos=None)
    torch.save(ck, path)
    obs = np.zeros((1, OBS), np.float32)
    np.testing.assert_array_equal(Policy.load(path).raw(obs), pol.raw(obs))


def test_interrupted_save_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "a.pt"
    _policy(0).save(path)
    old = path.read_bytes()

    def dying_save(obj: object, f: object) -> None:
        f.write(b"partial")  # type: ignore[attr-defined]
        raise KeyboardInterrupt

    monkeypatch.setattr(ddpg.torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        _policy(1).save(path)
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


SHIPPED = Path(__file__).resolve().parents[1] / "scenarios" / "policies" / "s2.pt"


def _policy_file(tmp_path: Path, name: str = "p.pt") -> Path:
    path = tmp_path / name
    _policy().save(path)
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
    ck["actor"]["net.0.weight"] = torch.zeros(32, OBS + 1)  # obs_dim OBS in the config
    torch.save(ck, path)
    with pytest.raises(CheckpointError, match=r"p\.pt: actor weights do not fit"):
        Policy.load(path)
    ck["config"]["hidden"] = "wide"
    torch.save(ck, path)
    with pytest.raises(CheckpointError, match=r"p\.pt"):
        Policy.load(path)


def test_policy_whose_state_size_does_not_fit_its_meta_is_refused(tmp_path: Path) -> None:
    """The state size follows n_aps and state_assoc (the serving AP's one-hot, edge.state): a file
    whose actor reads another size names both."""
    path = _policy_file(tmp_path)
    ck = torch.load(path, weights_only=True)
    ck["meta"]["state_assoc"] = True  # 84 values for 2 APs, the actor reads 82
    torch.save(ck, path)
    with pytest.raises(
        CheckpointError, match=r"p\.pt: inconsistent checkpoint \(obs_dim 82 .* expected 84\)"
    ):
        Policy.load(path)
    ck["meta"]["state_assoc"] = "yes"
    torch.save(ck, path)
    with pytest.raises(CheckpointError, match=r"state_assoc 'yes'"):
        Policy.load(path)
    with_assoc = Policy.untrained({**META, "state_assoc": True}, obs_dim=OBS + 2, hidden=(8,))
    with_assoc.save(path)
    assert Policy.load(path).state_assoc and Policy.load(path).obs_dim == OBS + 2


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


def test_each_shipped_policy_has_the_sidecar_of_its_own_bytes() -> None:
    # the sidecar is what docs/module3.md's table quotes: it must describe this file, not the last
    import hashlib
    import json

    paths = sorted(SHIPPED.parent.glob("s*.pt"))
    assert [p.stem for p in paths] == ["s1", "s2", "s3", "s4"]
    for path in paths:
        side = json.loads(path.with_suffix(".json").read_text())
        assert side["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest(), path
        assert side["eval"]["trials"] == 20 and side["eval"]["collisions"] == 0, path
        assert side["eval"]["success_rate"] >= 0.95, path
