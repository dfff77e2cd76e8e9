"""The stable-baselines3 side of `edge.learner`: the DARWIN envs as what SB3 trains on (`_TrainEnv`
for one robot, `RobotsVecEnv` for K robots sharing one actor), the models (DDPG / TD3 / SAC, with
the fine-tuning warm-up that drives the loaded actor), and the copy of a model's deterministic actor
to and from the edge's `edge.ddpg.Actor`. stable-baselines3 is imported lazily, inside the functions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch

from edge.ddpg import Actor
from edge.env import DarwinEnv, DarwinParallelEnv

if TYPE_CHECKING:
    from edge.learner import LearnerConfig

DEVICES = ("auto", "cpu", "cuda")

EnvLike = DarwinEnv | DarwinParallelEnv
EnvFactory = Callable[[], EnvLike]


def resolve_device(name: str) -> str:
    """auto -> cuda where torch sees a GPU, else cpu; cuda without one is a ValueError."""
    if name not in DEVICES:
        raise ValueError(f"unknown device {name!r}; allowed: {', '.join(DEVICES)}")
    has_gpu = torch.cuda.is_available()
    if name == "cuda" and not has_gpu:
        raise ValueError("device cuda asked for, but torch sees no GPU (torch.cuda.is_available() is False)")
    return "cuda" if name == "cuda" or (name == "auto" and has_gpu) else "cpu"


# -- environments ---------------------------------------------------------------------------------


class _TrainEnv(gym.Wrapper):
    """The training view of a DarwinEnv: trials capped at `max_steps` (truncated, so the critic
    still bootstraps) and the reward scaled for the critic."""

    def __init__(self, env: DarwinEnv, max_steps: int, reward_scale: float):
        super().__init__(env)
        self._cap, self._scale, self._t, self._ret = int(max_steps), float(reward_scale), 0, 0.0

    def reset(self, **kw: Any) -> Any:
        self._t, self._ret = 0, 0.0
        return self.env.reset(**kw)

    def step(self, action: np.ndarray) -> Any:
        obs, r, term, trunc, info = self.env.step(action)
        self._t += 1
        self._ret += r
        trunc = trunc or (not term and self._t >= self._cap)
        if term or trunc:  # what SB3's Monitor reports: the trial's unscaled return and length
            info = {**info, "episode": {"r": self._ret, "l": self._t, "t": 0.0}}
        return obs, r * self._scale, term, trunc, info


def _robots_vec_env_class() -> type:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    class RobotsVecEnv(VecEnv):
        """The K robots of one DarwinParallelEnv as K VecEnv entries (parameter sharing: one actor,
        one replay buffer). A robot whose trial ends (arrived, collided, or `max_steps`) is
        respawned alone; the others drive on."""

        def __init__(self, core: DarwinParallelEnv, max_steps: int, reward_scale: float):
            self.core, self.ids = core, list(core.possible_agents)
            self._cap, self._scale = int(max_steps), float(reward_scale)
            super().__init__(
                len(self.ids), core.observation_space(self.ids[0]), core.action_space(self.ids[0])
            )
            self._actions: np.ndarray | None = None
            self._obs: dict[str, np.ndarray] = {}
            self._t = dict.fromkeys(self.ids, 0)
            self._ret = dict.fromkeys(self.ids, 0.0)
            self._seed: int | None = None

        def reset(self) -> np.ndarray:
            obs, _ = self.core.reset(seed=self._seed)
            self._seed = None
            self._obs = dict(obs)
            self._t = dict.fromkeys(self.ids, 0)
            self._ret = dict.fromkeys(self.ids, 0.0)
            return np.stack([self._obs[r] for r in self.ids])

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions)

        def step_wait(self) -> Any:
            assert self._actions is not None
            acts = {rid: self._actions[i] for i, rid in enumerate(self.ids)}
            nxt, rew, term, trunc, info = self.core.step(acts)
            n = len(self.ids)
            obs = np.zeros((n, *self.observation_space.shape), dtype=np.float32)
            rews, dones, infos = np.zeros(n, np.float32), np.zeros(n, bool), []
            for i, rid in enumerate(self.ids):
                self._t[rid] += 1
                self._ret[rid] += rew[rid]
                t_out = bool(trunc[rid]) or (not term[rid] and self._t[rid] >= self._cap)
                inf = dict(info[rid])
                rews[i] = rew[rid] * self._scale
                if term[rid] or t_out:
                    dones[i] = True
                    inf["terminal_observation"] = nxt[rid]
                    inf["TimeLimit.truncated"] = t_out and not term[rid]
                    inf["episode"] = {"r": self._ret[rid], "l": self._t[rid], "t": 0.0}
                    self._obs[rid] = self.core.respawn(rid)
                    self._t[rid], self._ret[rid] = 0, 0.0
                else:
                    self._obs[rid] = nxt[rid]
                obs[i] = self._obs[rid]
                infos.append(inf)
            return obs, rews, dones, infos

        def close(self) -> None:
            self.core.close()

        def seed(self, seed: int | None = None) -> list[int | None]:
            self._seed = seed
            return [seed] * self.num_envs

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            return [getattr(self.core, attr_name, None)] * len(self._idx(indices))

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            setattr(self.core, attr_name, value)

        def env_method(self, method_name: str, *args: Any, indices: Any = None, **kw: Any) -> list[Any]:
            return [getattr(self.core, method_name)(*args, **kw)] * len(self._idx(indices))

        def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
            return [False] * len(self._idx(indices))

        def _idx(self, indices: Any) -> list[int]:
            if indices is None:
                return list(range(self.num_envs))
            return [indices] if isinstance(indices, int) else list(indices)

    return RobotsVecEnv


def _core(env: EnvLike) -> DarwinParallelEnv:
    return env.core if isinstance(env, DarwinEnv) else env


def _vec_env(env: EnvLike, cfg: LearnerConfig) -> Any:
    from stable_baselines3.common.vec_env import DummyVecEnv

    if isinstance(env, DarwinEnv):
        return DummyVecEnv([lambda: _TrainEnv(env, cfg.train_max_steps, cfg.reward_scale)])
    if isinstance(env, DarwinParallelEnv):
        return _robots_vec_env_class()(env, cfg.train_max_steps, cfg.reward_scale)
    raise TypeError(f"the learner trains on a DarwinEnv or a DarwinParallelEnv, got {type(env).__name__}")


# -- the stable-baselines3 models ------------------------------------------------------------------


def _algo_class(algo: str, warm_with_actor: bool = False) -> type:
    from stable_baselines3 import DDPG, SAC, TD3

    base = {"ddpg": DDPG, "td3": TD3, "sac": SAC}[algo]
    if not warm_with_actor:
        return base

    class WarmWithActor(base):  # type: ignore[misc, valid-type]
        """Fine-tuning: the warm-up (learning_starts) drives the loaded actor (+ noise), not uniform
        random actions, so the critic first learns the served policy's own state distribution."""

        def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> Any:
            return super()._sample_action(0, action_noise, n_envs)

    WarmWithActor.__name__ = base.__name__
    return WarmWithActor


def _build_model(vec_env: Any, cfg: LearnerConfig, warm_with_actor: bool = False) -> Any:
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    device = resolve_device(cfg.device)
    n_act = int(vec_env.action_space.shape[0])
    kw: dict[str, Any] = dict(
        learning_rate=cfg.lr,
        buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts,
        batch_size=cfg.batch_size,
        tau=cfg.tau,
        gamma=cfg.gamma,
        policy_kwargs={"net_arch": list(cfg.net_arch)},
        seed=cfg.seed,
        device=device,
        verbose=0,
    )
    sigma = np.full(n_act, cfg.noise)
    if cfg.ap_noise is not None:
        sigma[2:] = cfg.ap_noise  # the action is [lv, av, ap_1 .. ap_M] (edge.policy)
    if cfg.algo in ("ddpg", "td3") and sigma.max() > 0:
        mu = np.zeros(n_act)
        # stable-baselines3 keeps one process per VecEnv entry (one per robot) and resets it when
        # that entry's trial ends; dt 1: theta and sigma are per control step
        kw["action_noise"] = (
            OrnsteinUhlenbeckActionNoise(mu, sigma, theta=cfg.ou_theta, dt=1.0)
            if cfg.noise_kind == "ou"
            else NormalActionNoise(mu, sigma)
        )
    return quiet(_algo_class(cfg.algo, warm_with_actor)("MlpPolicy", vec_env, **kw))


def quiet(model: Any) -> Any:
    """A logger with no output on `model`: stable-baselines3's default one makes a directory
    under the temp dir at every learn() (tempdir/SB3-<date>, hundreds of empty ones a day of
    experiments); nothing here reads what it logs."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _actor_linears(model: Any, algo: str) -> list[torch.nn.Linear]:
    """The deterministic actor's Linear layers in order (hidden ..., output)."""
    if algo == "sac":
        mods = list(model.actor.latent_pi) + [model.actor.mu]
    else:
        mods = list(model.actor.mu)
    return [m for m in mods if isinstance(m, torch.nn.Linear)]


def _target_actor_linears(model: Any, algo: str) -> list[torch.nn.Linear]:
    if algo == "sac":
        return []
    return [m for m in model.actor_target.mu if isinstance(m, torch.nn.Linear)]


def actor_from_model(model: Any, algo: str, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> Actor:
    """The model's deterministic actor as the edge's `edge.ddpg.Actor` (fp32, CPU).

    The copy is built under a forked RNG: a new Linear layer draws its initial weights from
    torch's global generator, which TD3's target smoothing and SAC's sampling also draw from. So
    without the fork, each evaluation, and each new best actor kept, would shift the training that
    follows, and the same seed would train differently under another selection set or cadence."""
    with torch.random.fork_rng(devices=[]):
        actor = Actor(obs_dim, act_dim, hidden)
    dst = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
    src = _actor_linears(model, algo)
    if len(src) != len(dst):
        raise ValueError(f"actor has {len(src)} layers, the serving actor {len(dst)}")
    with torch.no_grad():
        for d, s in zip(dst, src, strict=True):
            d.weight.copy_(s.weight.detach().cpu().float())
            d.bias.copy_(s.bias.detach().cpu().float())
    actor.eval()
    return actor


def critic_state(model: Any) -> dict[str, torch.Tensor]:
    """A CPU copy of the model's critic weights (TD3's two Q nets, DDPG's one, SAC's two): what a
    policy file keeps beside its actor so that fine-tuning starts from the critic that trained it."""
    return {k: v.detach().cpu().clone() for k, v in model.critic.state_dict().items()}


def load_critic_into_model(model: Any, state: dict[str, torch.Tensor]) -> str:
    """Copy `state` (a `critic_state`) into the model's critic and target critic. Returns "" when
    it was loaded, else why not (another algorithm's critic: other Q nets or shapes)."""
    own = model.critic.state_dict()
    if set(own) != set(state):
        return f"critic has Q nets {sorted(own)[:2]}..., the policy file's {sorted(state)[:2]}..."
    bad = [k for k in own if own[k].shape != state[k].shape]
    if bad:
        return f"critic shapes differ at {bad[0]}: {tuple(own[bad[0]].shape)} vs {tuple(state[bad[0]].shape)}"
    for net in (model.critic, model.critic_target):
        net.load_state_dict({k: v.to(own[k].device) for k, v in state.items()})
    return ""


def load_actor_into_model(model: Any, algo: str, actor: Actor) -> None:
    """Copy a serving actor's weights into the model's actor (and target actor)."""
    src = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
    for dst in (_actor_linears(model, algo), _target_actor_linears(model, algo)):
        if not dst:
            continue
        if len(dst) != len(src) or any(
            d.weight.shape != s.weight.shape for d, s in zip(dst, src, strict=False)
        ):
            raise ValueError("the policy's network does not fit the learner's net_arch")
        with torch.no_grad():
            for d, s in zip(dst, src, strict=True):
                d.weight.copy_(s.weight.to(d.weight.device))
                d.bias.copy_(s.bias.to(d.bias.device))
