"""The step core of `edge.env`: `DarwinParallelEnv`, K robots and M APs in PettingZoo's
ParallelEnv shape. One step's order is `edge.env`'s module docstring (docs/module3.md, "step
semantics").
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np

from edge.env_config import (
    MIN_START_TARGET_M,
    SPAWN_CLEARANCE_M,
    EnvConfig,
    _configured,
    _NormalsAhead,
    _Robot,
    _wire,
    pose_dict,
)
from edge.policy import Decision, action_size, command_from_action, new_decision
from edge.reward import reward_terms
from edge.state import (
    CAMERA_BINS,
    SLICE_LASER,
    build_state,
    camera_bin_starts,
    pool_camera,
    state_bounds,
    state_size,
)
from edge.strategies import ap_distances_m, choose_ap, closest_ap
from twin.link import LinkTracker, RoamRule, boot_ap_index, roam_ticks
from twin.odometry import Odometry
from twin.replay import RadioTwin
from twin.scenario import Box, Point2D, Pose2D, Scenario
from twin.seeds import stream
from twin.world import World

_min_reduce = np.minimum.reduce  # a.min() without its Python wrapper
_max_reduceat = np.maximum.reduceat
_isfinite = math.isfinite


class DarwinParallelEnv:
    """K robots, M APs, PettingZoo ParallelEnv shape: dicts keyed by robot id."""

    metadata: dict[str, Any] = {"name": "darwin_parallel_v0"}

    def __init__(
        self,
        scenario: Scenario,
        layout: tuple[Box, ...] | None = None,
        config: EnvConfig | None = None,
        robot_ids: list[str] | None = None,
    ):
        self.config = config or EnvConfig()
        self.scenario = _configured(scenario, layout, self.config)
        self.layout = tuple(self.scenario.obstacles)
        sc = self.scenario
        self.possible_agents = list(robot_ids or [r.id for r in sc.robots])
        if len(set(self.possible_agents)) != len(self.possible_agents):
            raise ValueError(f"robot ids must be unique, got {self.possible_agents}")
        self.agents: list[str] = []
        self.n_aps = len(sc.aps)
        self.strategy = sc.ap_strategy
        self.omega = sc.reward.omega
        self.kappa = sc.reward.kappa
        self.outage_db = sc.rf.outage_db
        # a rule without a handover weight of its own takes the floor's ([reward] handover_weight)
        rule = self.config.ap_rule
        self.ap_rule = None if rule is None else rule.resolved(sc.reward.handover_weight)
        # the reward's AP-choice weight (edge.reward.reward_terms): the learned strategy's rule only
        learned_rule = self.ap_rule is not None and self.strategy == "learned"
        self.choice_weight = self.ap_rule.choice_weight if learned_rule else 1.0
        self.outage_weight = self.ap_rule.outage_weight if learned_rule else 0.0
        self.handover_weight = self.ap_rule.handover_weight if learned_rule else 0.0
        # the serving AP in the state (edge.state, with_assoc): what the learned strategy's rule reads
        sa = self.config.state_assoc
        self.state_assoc = self.strategy == "learned" if sa is None else sa
        self.dt_s = sc.dt_s
        self.max_steps = sc.max_steps
        # the robot's command watchdog in ticks (robot_agent.core.RobotCore.watchdog_ticks)
        self.watchdog_ticks = max(1, math.ceil(sc.robot_model.cmd_timeout_s / sc.dt_s - 1e-9))
        # the radio's roaming delay in ticks (robot_agent.core.RobotCore.roam), 0 = off
        self.roam_after_ticks = roam_ticks(sc.rf.roam_after_s, sc.dt_s)
        rm = sc.robot_model
        self.lv_max_mps, self.av_max_radps = rm.lv_max_mps, rm.av_max_radps
        self.map_diagonal_m = math.hypot(sc.map.x_max_m - sc.map.x_min_m, sc.map.y_max_m - sc.map.y_min_m)
        self.ap_xy_m = np.array([[a.x_m, a.y_m] for a in sc.aps], dtype=np.float64)
        lo, hi = state_bounds(self.n_aps, self.state_assoc)
        self._obs_space = gym.spaces.Box(lo, hi, dtype=np.float32)
        n_act = action_size(self.n_aps)
        self._act_space = gym.spaces.Box(
            -np.ones(n_act, np.float32), np.ones(n_act, np.float32), dtype=np.float32
        )
        self._act_shape = self._act_space.shape
        self._no_dist_m = np.zeros(self.n_aps)  # ap_dist_m for strategies that ignore it
        self._target_radius_m = sc.robot_model.target_radius_m
        self.np_random = np.random.default_rng(sc.seed)
        self.stream_seed = sc.seed
        self.world = World(sc, obstacles=self.layout)
        # the camera row's bin starts (edge.state.pool_camera), once per env
        self._camera_columns = self.world.camera_columns
        self._camera_bin_starts = (
            camera_bin_starts(self._camera_columns) if self._camera_columns >= CAMERA_BINS else None
        )
        # The measurement campaign belongs to the scenario file's layout; a different (detected or
        # perturbed) layout changes the map through the propagation model (twin.replay).
        self.radio = RadioTwin(scenario, stream(sc.seed, "rf", "map"))
        if self.layout != tuple(scenario.obstacles):
            self.radio.set_obstacles(self.layout)
        self._robots: dict[str, _Robot] = {}
        self._tick = 0
        self._spawn_cells = self._free_cells()
        share = self.config.dead_zone_targets
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"dead_zone_targets must be in [0, 1], got {share!r}")
        self._dead_cells = self.dead_cells() if share > 0.0 else self._spawn_cells[:0]
        jitter = self.config.layout_jitter_m
        if not 0.0 <= jitter <= 100.0:
            raise ValueError(f"layout_jitter_m must be in [0, 100] m, got {jitter!r}")
        if jitter > 0.0 and len(self.possible_agents) != 1:
            raise ValueError(f"layout_jitter_m needs one robot, got {len(self.possible_agents)}")
        self._base_layout = self.layout  # what layout_jitter_m moves the boxes from

    # -- spaces (PettingZoo style) -------------------------------------------------------------
    def observation_space(self, agent: str) -> gym.spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> gym.spaces.Box:
        return self._act_space

    @property
    def obs_dim(self) -> int:
        return state_size(self.n_aps, self.state_assoc)

    @property
    def act_dim(self) -> int:
        return action_size(self.n_aps)

    @property
    def tick(self) -> int:
        return self._tick

    def robot(self, rid: str) -> _Robot:
        """One robot's live record (pose, link, previous command): for tests and tools."""
        return self._robots[rid]

    # -- free floor ------------------------------------------------------------------------------
    def _free_cells(self, spacing_m: float = 0.05) -> np.ndarray:
        m = self.scenario.map
        c = SPAWN_CLEARANCE_M
        xs = np.arange(m.x_min_m + c, m.x_max_m - c + 1e-9, spacing_m)
        ys = np.arange(m.y_min_m + c, m.y_max_m - c + 1e-9, spacing_m)
        gx, gy = np.meshgrid(xs, ys)
        pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
        ok = np.ones(len(pts), dtype=bool)
        for b in self.layout:
            dx = np.maximum.reduce([b.x_min_m - pts[:, 0], np.zeros(len(pts)), pts[:, 0] - b.x_max_m])
            dy = np.maximum.reduce([b.y_min_m - pts[:, 1], np.zeros(len(pts)), pts[:, 1] - b.y_max_m])
            ok &= dx * dx + dy * dy >= c * c
        if not ok.any():
            raise ValueError(f"{self.scenario.source}: no free floor to place robots on")
        return pts[ok]

    def sample_free_point(
        self, rng: np.random.Generator, away_from: list[tuple[float, float]] = ()
    ) -> Point2D:
        """A point of free floor at least MIN_START_TARGET_M from every point in `away_from`."""
        for _ in range(200):
            x, y = self._spawn_cells[rng.integers(len(self._spawn_cells))]
            if all(math.hypot(x - ax, y - ay) >= MIN_START_TARGET_M for ax, ay in away_from):
                return Point2D(float(x), float(y))
        x, y = self._spawn_cells[rng.integers(len(self._spawn_cells))]
        return Point2D(float(x), float(y))

    def _jitter_layout(self, rng: np.random.Generator) -> None:
        """EnvConfig.layout_jitter_m: every box of the base layout moved by up to the jitter per
        axis, kept on the map."""
        j, m = self.config.layout_jitter_m, self.scenario.map
        boxes = []
        for b in self._base_layout:
            cx = min(max(b.cx_m + rng.uniform(-j, j), m.x_min_m + b.w_m / 2), m.x_max_m - b.w_m / 2)
            cy = min(max(b.cy_m + rng.uniform(-j, j), m.y_min_m + b.h_m / 2), m.y_max_m - b.h_m / 2)
            boxes.append(replace(b, cx_m=float(cx), cy_m=float(cy)))
        self._set_layout(tuple(boxes))

    def _set_layout(self, layout: tuple[Box, ...]) -> None:
        """Another layout for the next trial (called with no robot on the floor, or before reset
        removes them): the world's boxes, the RF map's obstacles and the free cells follow."""
        self.layout = layout
        self.scenario = self.scenario.with_obstacles(layout)
        self.world.set_obstacles(layout)
        self.radio.set_obstacles(layout)
        self._spawn_cells = self._free_cells()
        if self.config.dead_zone_targets > 0.0:
            self._dead_cells = self.dead_cells()

    def dead_cells(self) -> np.ndarray:
        """The free cells where no AP's mean SNR reaches outage_db (twin.replay's map): the dead zones."""
        cells = self._spawn_cells
        ix, iy = self.radio.nearest_indices(cells)  # mean_snr_db's lookup, for every cell at once
        return cells[self.radio.mean_map_db[:, ix, iy].max(axis=0) < self.outage_db]

    def _random_target(self, rng: np.random.Generator, start: Pose2D) -> Point2D:
        """A training target: uniform on the free floor, or with probability dead_zone_targets a
        dead-zone cell at least MIN_START_TARGET_M from the start (EnvConfig). The extra draw
        happens only with a share > 0, so that the default's random stream is unchanged."""
        away = [(start.x_m, start.y_m)]
        dead = self._dead_cells
        if len(dead) and rng.random() < self.config.dead_zone_targets:
            far = dead[np.hypot(dead[:, 0] - start.x_m, dead[:, 1] - start.y_m) >= MIN_START_TARGET_M]
            if len(far):
                x, y = far[rng.integers(len(far))]
                return Point2D(float(x), float(y))
        return self.sample_free_point(rng, away)

    def sample_cover(self, n: int, seed: int, away_from: list[tuple[float, float]] = ()) -> list[Point2D]:
        """`n` points of free floor spread evenly over it: farthest-point sampling of the free cells
        at least MIN_START_TARGET_M from `away_from`, from a first cell drawn with `seed`. Each next
        point is the free cell farthest from those chosen, so corners and wall edges are covered
        as well as the middle (random draws leave the corners out of most 40-target sets)."""
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        cells = self._spawn_cells
        ok = np.ones(len(cells), dtype=bool)
        for ax, ay in away_from:
            ok &= np.hypot(cells[:, 0] - ax, cells[:, 1] - ay) >= MIN_START_TARGET_M
        pool = cells[ok] if ok.any() else cells
        rng = np.random.default_rng(seed)
        i = int(rng.integers(len(pool)))
        out = [pool[i]]
        gap = np.hypot(pool[:, 0] - pool[i, 0], pool[:, 1] - pool[i, 1])
        while len(out) < n:
            i = int(np.argmax(gap))
            out.append(pool[i])
            gap = np.minimum(gap, np.hypot(pool[:, 0] - pool[i, 0], pool[:, 1] - pool[i, 1]))
        return [Point2D(float(x), float(y)) for x, y in out]

    def _initial_ap(self, start: Pose2D) -> int:
        if self.config.initial_ap == "best":
            return boot_ap_index(self.radio.mean_snr_db(start.x_m, start.y_m))
        return closest_ap(ap_distances_m(start.x_m, start.y_m, self.ap_xy_m))

    def _connected_start(self, rng: np.random.Generator, taken: list[tuple[float, float]]) -> Point2D:
        """A random start whose initial link (the initial AP) is not in outage on average: the paper's
        robots start connected (Sec. 5.1), and a robot that starts unreachable never gets a command."""
        p = self.sample_free_point(rng, taken)
        for _ in range(50):
            ap = self._initial_ap(Pose2D(p.x_m, p.y_m, 0.0))
            if self.radio.mean_snr_db(p.x_m, p.y_m)[ap] >= self.outage_db:
                break
            p = self.sample_free_point(rng, taken)
        return p

    def _add_robot(self, rid: str, start: Pose2D, target: Point2D, stream_seed: int) -> _Robot:
        self.world.add_robot(rid, start, target=target)
        assoc = self._initial_ap(start)
        tracker = LinkTracker(self.scenario.aps, self.dt_s, self.outage_db, initial_assoc=assoc)
        return _Robot(
            rid=rid,
            target=target,
            tracker=tracker,
            sensors_rng=stream(stream_seed, "sensors", rid),
            rf_rng=stream(stream_seed, "rf", rid),
            odom=Odometry(self.scenario.robot_model, start),
            odom_rng=_NormalsAhead(stream(stream_seed, "odom", rid)),
            prev=Decision(0.0, 0.0, assoc, False, 0.0, 0.0),
            roam=RoamRule(self.roam_after_ticks, self.outage_db) if self.roam_after_ticks else None,
            pose=start,
            odom_pose=start,
        )

    def respawn(self, rid: str) -> np.ndarray:
        """Training with K robots (edge.learner's VecEnv of robots): robot `rid`, whose trial
        ended, starts a new one alone from a random connected start to a random target, with fresh
        noise streams drawn from the env's generator; the other robots drive on. Returns its state."""
        if rid not in self._robots:
            raise ValueError(f"respawn: unknown robot {rid!r}")
        rng = self.np_random
        self.world.remove_robot(rid)
        if self.config.layout_jitter_m > 0.0:
            self._jitter_layout(rng)
        taken = [(o.pose.x_m, o.pose.y_m) for k, o in self._robots.items() if k != rid]
        p = self._connected_start(rng, taken)
        start = Pose2D(p.x_m, p.y_m, float(rng.uniform(-math.pi, math.pi)))
        target = self._random_target(rng, start)
        r = self._robots[rid] = self._add_robot(rid, start, target, int(rng.integers(2**62)))
        r.last_cmd_tick = self._tick
        self._sense(r, self.world.robot_pose(rid), False)
        r.dist_m = math.hypot(target.x_m - start.x_m, target.y_m - start.y_m)
        self.agents = [a for a in self.possible_agents if not self._robots[a].done]
        return self._state(r)

    # -- reset / step -----------------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Options: `starts` {rid: Pose2D}, `targets` {rid: Point2D}; `random_starts` /
        `random_targets` (bool) override the config for this trial; `stream_seed` (int) names the
        noise streams (default: `seed`, else a fresh draw), so that a live run with that seed and
        the same starts and targets reproduces this trial."""
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        rng = self.np_random
        opts = dict(options or {})
        unknown = set(opts) - {"starts", "targets", "random_starts", "random_targets", "stream_seed"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}")
        if opts.get("stream_seed") is not None:
            self.stream_seed = int(opts["stream_seed"])
        elif seed is not None:
            self.stream_seed = int(seed)
        else:
            self.stream_seed = int(rng.integers(2**62))
        starts: dict[str, Pose2D] = dict(opts.get("starts") or {})
        targets: dict[str, Point2D] = dict(opts.get("targets") or {})
        for name, given in (("starts", starts), ("targets", targets)):
            bad = set(given) - set(self.possible_agents)
            if bad:
                raise ValueError(f"reset option {name!r} names unknown robot(s) {sorted(bad)}")
        rand_start = bool(opts.get("random_starts", self.config.random_starts))
        rand_target = bool(opts.get("random_targets", self.config.random_targets))
        if self.config.layout_jitter_m > 0.0:
            if rand_start and not starts:
                self._jitter_layout(rng)
            elif self.layout != self._base_layout:  # given starts: the env's own layout again
                self._set_layout(self._base_layout)
        spec = {r.id: r for r in self.scenario.robots}
        taken: list[tuple[float, float]] = []
        for rid in list(self.world.robot_ids()):
            self.world.remove_robot(rid)
        self._robots = {}
        self._tick = 0
        for rid in self.possible_agents:
            if rid in starts:
                start = starts[rid]
            elif rand_start or rid not in spec:
                p = self._connected_start(rng, taken)
                start = Pose2D(p.x_m, p.y_m, float(rng.uniform(-math.pi, math.pi)))
            else:
                start = spec[rid].start
            if rid in targets:
                target = targets[rid]
            elif rand_target or rid not in spec:
                target = self._random_target(rng, start)
            else:
                target = spec[rid].target
            for v, what in (
                (start.x_m, "start x"),
                (start.y_m, "start y"),
                (target.x_m, "target x"),
                (target.y_m, "target y"),
            ):
                if not math.isfinite(v):
                    raise ValueError(f"robot {rid}: {what} is not finite ({v})")
            taken.append((start.x_m, start.y_m))
            self._robots[rid] = self._add_robot(rid, start, target, self.stream_seed)
        self.agents = list(self.possible_agents)
        obs: dict[str, np.ndarray] = {}
        infos: dict[str, dict[str, Any]] = {}
        for rid, r in self._robots.items():
            self._sense(r, self.world.robot_pose(rid), False)
            r.dist_m = math.hypot(r.target.x_m - r.pose.x_m, r.target.y_m - r.pose.y_m)
            obs[rid] = self._state(r)
            infos[rid] = {
                "start": pose_dict(r.pose),
                "target": {"x_m": r.target.x_m, "y_m": r.target.y_m},
                "assoc": r.prev.ap_index,
                "stream_seed": self.stream_seed,
            }
        return obs, infos

    def _sense(self, r: _Robot, pose: Pose2D, moved: bool) -> None:
        """Tick `self._tick`: the robot's sensors and odometry, the APs' SNR and the link status.
        `pose` is the robot's true pose now (World.step's result, or World.robot_pose)."""
        r.pose = pose
        # laser noise then camera noise from the robot's one sensor stream (World.sense)
        laser, camera = self.world.sense(r.rid, r.sensors_rng, noiseless=self.config.noiseless_sensors)
        r.laser_m = laser = _wire(laser)
        r.laser_nearest_m = float(_min_reduce(laser, axis=None))
        r.camera_raw_m = camera
        starts = self._camera_bin_starts
        if camera.shape == (self._camera_columns,) and starts is not None:
            r.camera_bins_m = _wire(_max_reduceat(camera, starts))  # pool_camera, its checks done
        else:
            r.camera_bins_m = _wire(pool_camera(camera))
        if moved:
            r.odom_pose = r.odom.update(pose, self.dt_s, r.odom_rng).pose
        r.snr_db = snr = np.asarray(self.radio.snr_db(pose.x_m, pose.y_m, r.rf_rng), dtype=np.float64)
        r.snr_list_db = snr.tolist()
        r.link = link = r.tracker.step(self._tick, snr, r.prev.ap_index)
        if r.roam is not None:  # the radio hears this tick's SNR (robot_agent.core._measure_link)
            r.roam_to = r.roam.observe(link.assoc, r.snr_list_db)

    def _state(self, r: _Robot) -> np.ndarray:
        p = r.odom_pose
        return build_state(
            laser_m=r.laser_m,
            # the pooled bins pool to themselves (one column per bin): the state of the whole row
            camera_m=r.camera_bins_m,
            x_m=p.x_m,
            y_m=p.y_m,
            yaw_rad=p.yaw_rad,
            target_x_m=r.target.x_m,
            target_y_m=r.target.y_m,
            prev_lv_mps=r.prev.lv_mps,
            prev_av_radps=r.prev.av_radps,
            snr_db=r.snr_db,
            lv_max_mps=self.lv_max_mps,
            av_max_radps=self.av_max_radps,
            map_diagonal_m=self.map_diagonal_m,
            with_assoc=self.state_assoc,
            serving_ap=None if r.link is None else r.link.assoc,
        )

    def step(
        self, actions: dict[str, np.ndarray]
    ) -> tuple[
        dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]
    ]:
        active = [rid for rid in self.agents if rid in actions]
        if not active:
            raise ValueError(f"step() needs an action for at least one live agent ({self.agents})")
        shape = self._act_shape
        commands: dict[str, tuple[float, float]] = {}
        pre: dict[str, tuple[Decision, bool, bool]] = {}
        for rid in active:
            r = self._robots[rid]
            a = np.asarray(actions[rid], dtype=np.float64)
            # math.isfinite over the few values: np.isfinite(a).all() without numpy's per-call cost
            if a.shape != shape or not all(map(_isfinite, a.tolist())):
                raise ValueError(f"robot {rid}: action must be {shape} finite values, got {a!r}")
            link = r.link
            assert link is not None
            usable = link.usable
            roamed = False  # a roam needs an outage (RoamRule), so a usable link never roams
            if usable:
                p = r.odom_pose
                d = command_from_action(
                    a,
                    strategy=self.strategy,
                    snr_db=r.snr_db,
                    # only the closest strategy reads the distances (edge.strategies.choose_ap)
                    ap_dist_m=(
                        ap_distances_m(p.x_m, p.y_m, self.ap_xy_m)
                        if self.strategy == "closest"
                        else self._no_dist_m
                    ),
                    laser_m=r.laser_m,
                    lv_max_mps=self.lv_max_mps,
                    av_max_radps=self.av_max_radps,
                    dt_s=self.dt_s,
                    laser_nearest_m=r.laser_nearest_m,
                    # the learned strategy's handover rule runs from the AP the robot is on
                    ap_rule=self.ap_rule,
                    serving_ap=link.assoc,
                    outage_db=self.outage_db,
                )
            else:
                # Sec. 4.3.5: nothing reaches the robot; it repeats its last command (and AP),
                # until the robot's watchdog (cmd_timeout_s without a command) stops it, exactly
                # as robot_agent.core does: at tick t + 1 with t + 1 - last_cmd_tick >= W
                # (the Decision field by field: what dataclasses.replace builds, without its cost)
                q = r.prev
                lv, av, ap = q.lv_mps, q.av_radps, q.ap_index
                if self._tick + 1 - r.last_cmd_tick >= self.watchdog_ticks:
                    lv, av = 0.0, 0.0
                    r.stopped_by_watchdog = True
                if self.config.assoc_control == "edge" and self.strategy != "learned":
                    p = r.odom_pose
                    ap = choose_ap(
                        self.strategy,
                        snr_db=r.snr_db,
                        dist_m=ap_distances_m(p.x_m, p.y_m, self.ap_xy_m),
                        ap_logits=r.snr_db,
                    )
                elif r.roam_to is not None:  # the radio roams by itself (robot_agent.core)
                    ap, roamed = r.roam_to, True
                d = new_decision(lv, av, ap, False, q.proposed_lv_mps, q.proposed_av_radps)
            if usable:
                r.last_cmd_tick = self._tick
                r.stopped_by_watchdog = False
            commands[rid] = (d.lv_mps, d.av_radps)
            pre[rid] = (d, usable, roamed)
        # robots that are done (PettingZoo removes them from `agents`) stay parked where they are
        results = self.world.step(commands, self.dt_s)
        self._tick += 1
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        target_radius_m, tick = self._target_radius_m, self._tick
        for rid in active:
            r = self._robots[rid]
            d, decided, roamed = pre[rid]
            res = results[rid]
            r.prev = d
            self._sense(r, res.pose, True)
            link = r.link
            assert link is not None
            pose, odom, target = r.pose, r.odom_pose, r.target
            prev_dist = r.dist_m
            r.dist_m = dist_m = math.hypot(target.x_m - pose.x_m, target.y_m - pose.y_m)
            arrived = dist_m < target_radius_m
            collided = bool(res.collided)
            handover = bool(link.handover)
            snr_list = r.snr_list_db
            lv, av = d.lv_mps, d.av_radps
            ob = self._state(r)
            terms_ = reward_terms(
                prev_dist_m=prev_dist,
                dist_m=dist_m,
                arrived=arrived,
                min_laser_m=r.laser_nearest_m,
                # the 16 pooled values of the state, range / 3.5 m in [0, 1] (Table 3 "laser"),
                # float32 (reward_terms takes them as float64)
                laser_unit=ob[SLICE_LASER],
                lv_mps=lv,
                av_radps=av,
                # Python floats: the same values as float(snr_db[i]) and float(snr_db.max()) (the
                # replayed SNR is finite, and both take the first of equal values)
                assoc_snr_db=snr_list[link.assoc],
                max_snr_db=max(snr_list),
                handover=handover,
                omega=self.omega,
                kappa=self.kappa,
                choice_weight=self.choice_weight,
                outage=bool(link.outage),
                outage_weight=self.outage_weight,
                handover_weight=self.handover_weight,
            )
            r.steps = steps = r.steps + 1
            terminated = arrived or collided
            truncated = (not terminated) and steps >= self.max_steps
            obs[rid] = ob
            rewards[rid] = float(terms_.total)
            terms[rid] = terminated
            truncs[rid] = truncated
            outage, in_handover = bool(link.outage), bool(link.in_handover)
            infos[rid] = {
                "reward_terms": terms_.as_dict(),
                "arrived": arrived,
                "collided": collided,
                "assoc": int(link.assoc),
                "outage": outage,
                "in_handover": in_handover,
                "handover": handover,
                "roamed": roamed,  # the radio switched to d's AP by itself (twin.link.RoamRule)
                "decided": decided,  # the edge got this tick's frame and sent a command
                "stopped_by_watchdog": r.stopped_by_watchdog,
                "link_usable": not (outage or in_handover),  # the link of the new tick (LinkStatus.usable)
                "safety_stop": d.safety_stop,
                "proposed_lv_mps": d.proposed_lv_mps,
                "proposed_av_radps": d.proposed_av_radps,
                "lv_mps": lv,
                "av_radps": av,
                "snr_db": list(snr_list),
                "dist_m": dist_m,
                "pose": {"x_m": pose.x_m, "y_m": pose.y_m, "yaw_rad": pose.yaw_rad},  # pose_dict, inline
                "odom_pose": {"x_m": odom.x_m, "y_m": odom.y_m, "yaw_rad": odom.yaw_rad},
                "steps": steps,
                "tick": tick,
            }
            if terminated or truncated:
                r.done = True
        self.agents = [rid for rid in self.agents if not self._robots[rid].done]
        return obs, rewards, terms, truncs, infos

    def close(self) -> None:
        pass
