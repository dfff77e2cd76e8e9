"""The Module 3 training environment, built from twin/ (world, sensors, RF replay, link rules).

`DarwinParallelEnv` runs K robots and M APs in PettingZoo's ParallelEnv shape (without depending on
pettingzoo); `DarwinEnv` is the single-robot Gymnasium `Env` over the same core. Both are built
once per layout and reset cheaply: `reset(seed=..., options=...)` only moves robots and targets.
The step core is `edge.env_core`, the configuration and per-robot state `edge.env_config`; every
name stays importable from here.

One step of one robot, in the live system's order (docs/module3.md, "step semantics"). The
robot's state is read at tick t (sensors and odometry after its motion of tick t, SNR of every AP at
its true pose, the link status of tick t for its current association):

1. if the link of tick t is usable (no outage, Eq. 12: SNR of the associated AP >= lambda; no
   handover running), the edge decides: `edge.policy.command_from_action` decodes the action
   (lv, av, AP by the strategy: closest / best (Eq. 8) / learned, the last through
   `EnvConfig.ap_rule` from the AP in use) and applies the 25 cm safety stop;
   otherwise the uplink never reaches the edge and no command is sent: the robot repeats its previous
   command, AP included (Sec. 4.3.5), unless its radio roams (`twin.link.RoamRule`, [rf]
   roam_after_s: after that long in outage it switches itself to the strongest AP not in outage of
   tick t, exactly as robot_agent.core does; `info["roamed"]`);
2. the world moves every robot by one dt with what it executes (tick t + 1);
3. the robot senses (laser then camera noise from stream(seed, "sensors", rid)), the world is cast
   to float32 as the wire does, odometry integrates (stream(seed, "odom", rid)), the AP side draws
   SNR at the true pose (stream(seed, "rf", rid)) and the link tracker steps with the AP of the
   command just applied: a changed AP starts a handover on tick t + 1 (Phi applies on that step);
4. the reward (Table 3, Eq. 6-10) with every term in `info["reward_terms"]`; Omega is the SNR of
   the AP in use on tick t + 1;
5. terminated = arrived (true distance < the scenario's arrival radius) or collided; truncated = the
   step limit (scenario.max_steps, 2,000 in Sec. 5.2) reached without either.

The initial association is the strongest AP at the start (`twin.link.boot_ap_index`, as the live
robot's radio does; the paper's robots start connected), or with `EnvConfig(initial_ap="closest")`
the closest one.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from edge.env_config import (  # noqa: F401 - re-exported
    MIN_START_TARGET_M,
    SPAWN_CLEARANCE_M,
    EnvConfig,
    _configured,
    _NormalsAhead,
    _Robot,
    _wire,
    pose_dict,
)
from edge.env_core import DarwinParallelEnv
from twin.scenario import Box, Scenario


class DarwinEnv(gym.Env):
    """Single-robot Gymnasium environment over the same core (the scenario's first robot)."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        scenario: Scenario,
        layout: tuple[Box, ...] | None = None,
        config: EnvConfig | None = None,
        robot_id: str | None = None,
    ):
        super().__init__()
        rid = robot_id or scenario.robots[0].id
        self.core = DarwinParallelEnv(scenario, layout, config, robot_ids=[rid])
        self.robot_id = rid
        self.observation_space = self.core.observation_space(rid)
        self.action_space = self.core.action_space(rid)

    @property
    def scenario(self) -> Scenario:
        return self.core.scenario

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None or not hasattr(self, "_seeded"):
            self._seeded = True
            core_seed = int(self.np_random.integers(2**63 - 1))
        else:
            core_seed = None
        opts = dict(options or {})
        if "start" in opts:
            opts["starts"] = {self.robot_id: opts.pop("start")}
        if "target" in opts:
            opts["targets"] = {self.robot_id: opts.pop("target")}
        obs, infos = self.core.reset(seed=core_seed, options=opts)
        return obs[self.robot_id], infos[self.robot_id]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.core.agents:
            raise RuntimeError("step() after the trial ended; call reset()")
        obs, rew, term, trunc, info = self.core.step({self.robot_id: np.asarray(action)})
        rid = self.robot_id
        return obs[rid], rew[rid], term[rid], trunc[rid], info[rid]
