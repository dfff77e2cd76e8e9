"""The training env's outputs: a portable golden record of seeded random-action episodes.

Speed work on edge/env.py, edge/state.py, edge/reward.py, edge/safety.py, edge/policy.py,
twin/odometry.py and twin/link.py must not move its outputs: the live edge runs the same
`build_state` and `command_from_action`. This file runs seeded episodes with random actions on S1-S4
(strategies closest / best / learned, K = 1 and 2, outages and handovers at lambda = 15 dB,
edge-side association, noiseless sensors, a moved layout, fixed starts, `DarwinEnv`, actions out of
[-1, 1]). Their inputs are the scenarios and seeds (uniform draws are the same bits on every CPU).
Every step's discrete outputs (terminated, truncated, AP index, decided / held, outage, handover,
safety stop, watchdog, collided, arrived, roamed, tick) must match the record exactly; its floats
(the observation's sum and sum of magnitudes, reward, pose, commands, SNR) within TOLERANCES.
Client-side roaming (twin.link.RoamRule) came later: the cases it would change are pinned to
roam_after_s = 0 (ROAMING_OFF) and `roaming_cases()` record roaming itself. A second set of cases
calls the shared pure functions (build_state, command_from_action, safety_stop, reward_terms,
pool_laser, pool_camera, target_error) on fuzzed float32 (as the edge receives them) and float64
inputs, with every output value recorded.

Each episode also records what the twin gave the env (World.sense, World.step and the SNR replay,
hooked on the env's own instances), so a change of twin/ is told apart from a change of the env.
The record (tests/env_golden.json with tests/data/env_golden_outputs.npz) names the numpy / torch
versions and CPU features it was made with; `pytest -m bitexact` also checks a digest of every
step's pickled outputs (one machine only; the live/in-process equality of tests/test_e2e.py (d) is
checked there, in one run). Re-record only at a commit whose env outputs are known good:

    python -m tests.test_env_golden --record

`--dump FILE` pickles every step's outputs of every case, and `--compare FILE` reports the first
step at which the current code differs from such a dump (both bit for bit, on one machine).
"""

from __future__ import annotations

import argparse
import hashlib
import math
import pickle
import sys
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from edge.env import DarwinEnv, DarwinParallelEnv, EnvConfig  # noqa: E402
from edge.policy import command_from_action  # noqa: E402
from edge.reward import reward_terms  # noqa: E402
from edge.safety import Command, safety_stop  # noqa: E402
from edge.state import IDX_HEADING, build_state, pool_camera, pool_laser, target_error  # noqa: E402
from tests.golden import Flat, Golden, Tol, flatten_many  # noqa: E402
from twin.scenario import Pose2D, load_scenario, with_robot_count  # noqa: E402

GOLDEN = Golden("env_golden")
PICKLE_PROTOCOL = 4  # fixed, so that the bytes do not follow Python's default
# Events that the episode cases together must show at least once (else the record proves little).
EVENTS = (
    "decided",
    "held",
    "outage",
    "handover",
    "in_handover",
    "safety_stop",
    "watchdog",
    "collided",
    "arrived",
    "truncated",
    "roamed",
)


@dataclass(frozen=True)
class EpisodeCase:
    name: str
    scenario: str
    config: EnvConfig = field(default_factory=EnvConfig)
    robots: int = 1
    trials: int = 2
    max_steps: int = 120
    seed: int = 0
    gym: bool = False  # DarwinEnv (single robot, Gymnasium) instead of DarwinParallelEnv
    moved_layout: bool = False  # every obstacle shifted by 0.3 m (a detected layout; RF re-propagated)
    fixed_starts: bool = False  # the scenario's own starts and targets
    action_scale: float = 1.0  # > 1: actions out of [-1, 1] (decode_action clips them)
    float64_actions: bool = False
    # "random": uniform actions; "goto": full speed, turning towards the target read from the
    # observation (heading entry) plus noise, so that trials arrive; "straight": full speed ahead
    actions: str = "random"
    # > 0: every other block of this many ticks from tick 0 on, lambda is raised to 100 dB (the
    # tracker's outage_db, as tests/test_env.py does): long held commands that drive into walls
    outage_burst_ticks: int = 0
    # the robot r0's start in each trial (x_m, y_m, yaw_rad), else random starts
    starts: tuple[tuple[float, float, float], ...] = ()


# Client-side roaming (twin.link.RoamRule, [rf] roam_after_s, default 1 s) came after this record.
# These cases roam with the default, so they are pinned to roam_after_s = 0 (the paper's literal
# Sec. 4.3.5, the env as recorded); the other cases of the record run with the default and roam on
# no step, so they also check that roaming that does not fire moves no bit. ROAMING_CASES below
# record roaming itself.
ROAMING_OFF = frozenset(
    {
        "s1-closest",
        "s1-learned",
        "s2-best",
        "s2-learned",
        "s3-closest",
        "s3-learned",
        "s4-best",
        "s4-learned",
        "s1-best-k2",
        "s2-learned-k2",
        "s2-learned-outage15",
        "s4-learned-noiseless-closest-start",
        "s1-closest-fixed-starts",
        "s3-learned-goto-outage15-k2",
        "s1-closest-goto-outage12",
        "s2-best-goto-outage-bursts-k2",
        "s4-closest-outage-bursts",
        "s3-learned-gym-float64-clipped",
    }
)


def roaming_cases() -> list[EpisodeCase]:
    """Roaming on (explicitly 1 s, 10 ticks) where robots park in outages and roam."""
    on = 1.0
    return [
        EpisodeCase("s3-learned-roam", "s3", EnvConfig(strategy="learned", roam_after_s=on), seed=201),
        EpisodeCase(
            "s2-learned-outage15-roam-k2",
            "s2",
            EnvConfig(strategy="learned", outage_db=15.0, roam_after_s=on),
            robots=2,
            seed=202,
        ),
        EpisodeCase(
            "s1-closest-goto-outage12-roam",
            "s1",
            EnvConfig(strategy="closest", outage_db=12.0, roam_after_s=on),
            actions="goto",
            trials=4,
            seed=203,
        ),
        EpisodeCase(
            "s4-learned-gym-roam-0.3s",
            "s4",
            EnvConfig(strategy="learned", outage_db=12.0, roam_after_s=0.3),
            gym=True,
            seed=204,
        ),
    ]


def episode_cases() -> list[EpisodeCase]:
    cases = [
        replace(c, config=replace(c.config, roam_after_s=0.0)) if c.name in ROAMING_OFF else c
        for c in _recorded_cases()
    ]
    assert ROAMING_OFF <= {c.name for c in cases}
    return [_argmax_ap(c) for c in cases + roaming_cases()]


def _argmax_ap(case: EpisodeCase) -> EpisodeCase:
    """The learned strategy's handover rule (edge.policy.HandoverRule, EnvConfig.ap_rule) came after
    this record: the learned cases are pinned to ap_rule=None, the plain argmax of the AP outputs
    they were recorded with (tests/test_env.py checks the rule). closest / best never read it."""
    if case.config.strategy != "learned":
        return case
    return replace(case, config=replace(case.config, ap_rule=None))


def _recorded_cases() -> list[EpisodeCase]:
    cases = []
    for sc in ("s1", "s2", "s3", "s4"):
        for strategy in ("closest", "best", "learned"):
            cases.append(EpisodeCase(f"{sc}-{strategy}", sc, EnvConfig(strategy=strategy), seed=len(cases)))
    return cases + [
        EpisodeCase("s1-best-k2", "s1", EnvConfig(strategy="best"), robots=2, seed=101),
        EpisodeCase("s2-learned-k2", "s2", EnvConfig(strategy="learned"), robots=2, seed=102),
        # lambda = 15 dB: long outages, held commands, watchdog stops
        EpisodeCase("s3-best-outage15", "s3", EnvConfig(strategy="best", outage_db=15.0), seed=103),
        EpisodeCase("s2-learned-outage15", "s2", EnvConfig(strategy="learned", outage_db=15.0), seed=104),
        EpisodeCase(
            "s4-closest-edge-assoc",
            "s4",
            EnvConfig(strategy="closest", outage_db=15.0, assoc_control="edge"),
            seed=105,
        ),
        EpisodeCase(
            "s1-best-edge-assoc-k2",
            "s1",
            EnvConfig(strategy="best", outage_db=15.0, assoc_control="edge"),
            robots=2,
            seed=106,
        ),
        EpisodeCase(
            "s4-learned-noiseless-closest-start",
            "s4",
            EnvConfig(strategy="learned", noiseless_sensors=True, initial_ap="closest"),
            seed=107,
        ),
        EpisodeCase("s2-best-moved-layout", "s2", EnvConfig(strategy="best"), moved_layout=True, seed=108),
        EpisodeCase(
            "s1-closest-fixed-starts",
            "s1",
            EnvConfig(strategy="closest", random_starts=False, random_targets=False),
            fixed_starts=True,
            trials=1,
            max_steps=250,
            seed=109,
        ),
        EpisodeCase("s2-best-goto", "s2", EnvConfig(strategy="best"), actions="goto", trials=4, seed=111),
        EpisodeCase(
            "s3-learned-goto-outage15-k2",
            "s3",
            EnvConfig(strategy="learned", outage_db=15.0),
            robots=2,
            actions="goto",
            trials=3,
            seed=112,
        ),
        EpisodeCase(
            "s1-closest-goto-outage12",
            "s1",
            EnvConfig(strategy="closest", outage_db=12.0),
            actions="goto",
            trials=4,
            seed=113,
        ),
        EpisodeCase(
            "s4-best-goto-edge-assoc",
            "s4",
            EnvConfig(strategy="best", outage_db=14.0, assoc_control="edge"),
            actions="goto",
            trials=4,
            seed=114,
        ),
        EpisodeCase(
            "s2-best-goto-outage-bursts-k2",
            "s2",
            EnvConfig(strategy="best"),
            robots=2,
            actions="goto",
            outage_burst_ticks=12,
            trials=4,
            seed=115,
        ),
        EpisodeCase(
            "s4-closest-outage-bursts",
            "s4",
            EnvConfig(strategy="closest"),
            outage_burst_ticks=9,
            trials=3,
            seed=116,
        ),
        # facing the x = 2.5 m wall from 0.3 m; an outage from the first tick holds the one command
        # that passed the safety stop until the watchdog: the robot hits the wall (a collision)
        EpisodeCase(
            "s1-best-straight-into-wall",
            "s1",
            EnvConfig(strategy="best"),
            actions="straight",
            outage_burst_ticks=1000,
            starts=((2.2, 0.3, 0.0), (2.205, -0.3, 0.0), (-2.2, 0.5, math.pi)),
            trials=3,
            max_steps=60,
            seed=117,
        ),
        EpisodeCase(
            "s3-learned-gym-float64-clipped",
            "s3",
            EnvConfig(strategy="learned"),
            gym=True,
            action_scale=1.5,
            float64_actions=True,
            seed=110,
        ),
    ]


def _step_bytes(out: tuple) -> bytes:
    return pickle.dumps(_without_false_roamed(out), protocol=PICKLE_PROTOCOL)


def _without_false_roamed(out: tuple) -> tuple:
    """A step's outputs without `info["roamed"]` where it is False: the record predates that key
    (client-side roaming, twin.link.RoamRule), and a step without a roam must keep its old bytes;
    a True one (the cases with roaming on) is recorded."""
    if len(out) != 5:
        return out  # reset: (obs, infos)
    info = out[4]
    if "roamed" in info:  # DarwinEnv: one info dict
        return (*out[:4], _drop_false_roamed(info))
    return (*out[:4], {rid: _drop_false_roamed(i) for rid, i in info.items()})


def _drop_false_roamed(info: dict[str, Any]) -> dict[str, Any]:
    if info.get("roamed", True):
        return info
    return {k: v for k, v in info.items() if k != "roamed"}


class _TwinTap:
    """Records what the twin hands the env (World.sense, World.step, the SNR replay) by wrapping the
    env's own instances: independent of how the env stores or uses it. `h` hashes it bit for bit;
    `values` keeps it portable (each frame's range sums, each pose, each SNR reading)."""

    def __init__(self, env: DarwinParallelEnv):
        self.h = hashlib.sha256()
        self.values: list[tuple[str, Any]] = []
        world, radio = env.world, env.radio
        sense, step, snr = world.sense, world.step, radio.snr_db

        def tap_sense(*a: Any, **k: Any):
            laser, camera = sense(*a, **k)
            self.h.update(np.ascontiguousarray(laser).tobytes() + np.ascontiguousarray(camera).tobytes())
            self.values.append(("sense", {"laser_fsum_m": _fsum(laser), "camera_fsum_m": _fsum(camera)}))
            return laser, camera

        def tap_step(*a: Any, **k: Any):
            res = step(*a, **k)
            for rid in sorted(res):
                p = res[rid].pose
                self.h.update(repr((rid, p.x_m, p.y_m, p.yaw_rad, bool(res[rid].collided))).encode())
                self.values.append(
                    (
                        "step",
                        {
                            "rid": rid,
                            "x_m": p.x_m,
                            "y_m": p.y_m,
                            "yaw_rad": p.yaw_rad,
                            "collided": bool(res[rid].collided),
                        },
                    )  # fmt: skip
                )
            return res

        def tap_snr(*a: Any, **k: Any):
            v = snr(*a, **k)
            self.h.update(np.asarray(v, dtype=np.float64).tobytes())
            self.values.append(("snr", {"snr_db": np.asarray(v, dtype=np.float64)}))
            return v

        world.sense, world.step, radio.snr_db = tap_sense, tap_step, tap_snr


def _fsum(a: np.ndarray) -> float:
    """The sum in float64 (pairwise: off by <= log2(n) ulps of the sum whatever the SIMD width)."""
    return float(np.sum(a, dtype=np.float64))


# Info entries left out of the portable record (to keep it small): reward_terms add up to the reward,
# odom_pose is in the observation (recorded by its sums), pose and snr_db are what the twin gave the
# env (recorded in the twin/ cases).
_INFO_DERIVED = ("reward_terms", "odom_pose", "pose", "snr_db")


def _robot_step(obs: np.ndarray, rest: tuple) -> dict[str, Any]:
    """One robot's step (or reset) outputs, portable: the observation by its size and exact sums."""
    out: dict[str, Any] = {"obs_n": int(obs.size), "obs_fsum": _fsum(obs), "obs_abs_fsum": _fsum(np.abs(obs))}
    if len(rest) == 4:
        reward, terminated, truncated, info = rest
        out.update(reward=reward, terminated=terminated, truncated=truncated)
    else:
        (info,) = rest
    out["info"] = {k: v for k, v in _without_false_roamed_info(info).items() if k not in _INFO_DERIVED}
    return out


def _without_false_roamed_info(info: dict[str, Any]) -> dict[str, Any]:
    return _drop_false_roamed(info) if "roamed" in info else info


def _portable(out: tuple, gym: bool) -> Any:
    if gym:
        return _robot_step(out[0], out[1:])
    return {rid: _robot_step(out[0][rid], tuple(x[rid] for x in out[1:])) for rid in out[-1]}


def _events(info: dict[str, Any], truncated: bool) -> Iterator[str]:
    if info["decided"]:
        yield "decided"
    else:
        yield "held"
    for k in ("outage", "handover", "in_handover", "safety_stop", "collided", "arrived"):
        if info[k]:
            yield k
    if info["stopped_by_watchdog"]:
        yield "watchdog"
    if truncated:
        yield "truncated"
    if info.get("roamed"):
        yield "roamed"


GOLDEN_CMD_TIMEOUT_S = 1.0


def run_episode_case(case: EpisodeCase, on_step: Callable[[bytes], None] | None = None) -> dict[str, Any]:
    """Runs one case; returns its bit-exact env and twin digests, its portable outputs (env and twin),
    step count and event counts."""
    sc = load_scenario(case.scenario)
    # the record was written when S1-S4 had a 1 s watchdog (now 5 s, so an outage holds the last
    # command through a dead zone, Sec. 4.3.5): the cases keep the watchdog they were recorded with
    sc = replace(sc, robot_model=replace(sc.robot_model, cmd_timeout_s=GOLDEN_CMD_TIMEOUT_S))
    if case.robots != len(sc.robots):
        sc = with_robot_count(sc, case.robots)
    layout = None
    if case.moved_layout:
        layout = tuple(replace(b, cx_m=b.cx_m + 0.3, cy_m=b.cy_m - 0.3) for b in sc.obstacles)
    cfg = replace(case.config, max_steps=case.max_steps)
    rng = np.random.default_rng(1000 + case.seed)
    h = hashlib.sha256()
    events: Counter[str] = Counter()
    steps = 0
    portable: list[tuple[str, Any]] = []

    def record(out: tuple) -> None:
        b = _step_bytes(out)
        h.update(b)
        portable.append((f"#{len(portable)}", _portable(out, case.gym)))
        if on_step is not None:
            on_step(b)

    def action(n: int, obs: np.ndarray) -> np.ndarray:
        a = rng.uniform(-case.action_scale, case.action_scale, n)
        if case.actions == "goto":
            a[0] = 1.0 - 0.2 * abs(a[0])
            a[1] = min(max(3.0 * float(obs[IDX_HEADING]) + 0.3 * a[1], -1.0), 1.0)
        elif case.actions == "straight":
            a[0], a[1] = 1.0, 0.0
        return a if case.float64_actions else a.astype(np.float32)

    if case.gym:
        genv = DarwinEnv(sc, layout, cfg)
        tap = _TwinTap(genv.core)
        for trial in range(case.trials):
            first = genv.reset(seed=case.seed + trial if trial == 0 else None)
            record(first)
            obs, done = first[0], False
            while not done:
                out = genv.step(action(genv.core.act_dim, obs))
                record(out)
                obs = out[0]
                steps += 1
                events.update(_events(out[4], out[3]))
                done = out[2] or out[3]
    else:
        env = DarwinParallelEnv(sc, layout, cfg)
        tap = _TwinTap(env)
        for trial in range(case.trials):
            options = None
            if case.fixed_starts:
                options = {"starts": {r.id: r.start for r in sc.robots}}
            if case.starts:
                options = {"starts": {"r0": Pose2D(*case.starts[trial])}}
            first = env.reset(seed=case.seed if trial == 0 else None, options=options)
            record(first)
            obs = first[0]
            while env.agents:
                if case.outage_burst_ticks:
                    burst = (env.tick // case.outage_burst_ticks) % 2 == 0
                    for rid in env.agents:
                        env.robot(rid).tracker.outage_db = 100.0 if burst else env.outage_db
                out = env.step({rid: action(env.act_dim, obs[rid]) for rid in env.agents})
                record(out)
                obs = out[0]
                for rid in out[4]:
                    steps += 1
                    events.update(_events(out[4][rid], out[3][rid]))
    return {
        "env": h.hexdigest(),
        "twin": tap.h.hexdigest(),
        "steps": steps,
        "events": dict(events),
        "env_outputs": flatten_many(portable),
        "twin_outputs": flatten_many(tap.values),
    }


# -- the shared pure functions on fuzzed inputs -----------------------------------------------------


def _laser(rng: np.random.Generator, kind: str) -> np.ndarray:
    scan = np.full(360, 3.5)
    if kind == "open":
        return scan
    if kind == "wall":  # a wall in front at 0.2-0.6 m: many returns within reach
        d = rng.uniform(0.2, 0.6)
        ang = np.deg2rad(np.arange(360))
        c = np.cos(ang)
        with np.errstate(divide="ignore"):
            r = np.where(c > 0.05, d / np.maximum(c, 1e-9), 3.5)
        return np.minimum(r, 3.5)
    if kind == "few":  # a post: a handful of near returns
        k = int(rng.integers(0, 360))
        w = int(rng.integers(1, 12))
        scan[np.arange(k, k + w) % 360] = rng.uniform(0.12, 0.45, w)
        return scan
    if kind == "min":  # returns clamped at the 0.12 m minimum
        scan[rng.integers(0, 360, 30)] = 0.12
        return scan
    return rng.uniform(0.12, 3.5, 360)  # "random"


def function_cases() -> dict[str, list[tuple]]:
    """Inputs and outputs of the shared functions, per function (seeded)."""
    rng = np.random.default_rng(6)
    out: dict[str, list[tuple]] = {k: [] for k in ("state", "command", "safety", "reward", "pool")}
    kinds = ("open", "wall", "few", "min", "random")
    widths = (60, 61, 97, 640, 1920)
    for i in range(400):
        kind = kinds[i % len(kinds)]
        laser = _laser(rng, kind)
        if rng.random() < 0.5:
            laser = laser + rng.normal(0.0, 0.01, 360) * (laser < 3.5)
        width = widths[i % len(widths)]
        camera = rng.uniform(0.1, 8.0, width)
        camera[rng.random(width) < 0.3] = 100.0
        n_aps = 1 + i % 3
        snr = rng.uniform(-5.0, 45.0, n_aps)
        wire = i % 2 == 0  # what the edge receives: float32 arrays
        if wire:
            laser_in, camera_in = laser.astype(np.float32), camera.astype(np.float32)
        else:
            laser_in, camera_in = laser, camera
        x, y, yaw = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-4, 4)
        tx, ty = rng.uniform(-3, 3), rng.uniform(-3, 3)
        lv_max, av_max = 0.22, 2.84 if i % 4 else 1.5
        prev_lv, prev_av = rng.uniform(-0.05, 0.3), rng.uniform(-3.0, 3.0)
        obs = build_state(
            laser_m=laser_in,
            camera_m=camera_in,
            x_m=x,
            y_m=y,
            yaw_rad=yaw,
            target_x_m=tx,
            target_y_m=ty,
            prev_lv_mps=prev_lv,
            prev_av_radps=prev_av,
            snr_db=snr if i % 3 else snr.tolist(),
            lv_max_mps=lv_max,
            av_max_radps=av_max,
            map_diagonal_m=float(rng.uniform(3.0, 12.0)),
        )
        out["state"].append((obs,))
        out["pool"].append((pool_laser(laser_in), pool_camera(camera_in), target_error(x, y, yaw, tx, ty)))
        action = rng.uniform(-1.3, 1.3, 2 + n_aps)
        if i % 2:
            action = action.astype(np.float32)
        for strategy in ("closest", "best", "learned"):
            d = command_from_action(
                action,
                strategy=strategy,
                snr_db=snr,
                ap_dist_m=rng.uniform(0.5, 6.0, n_aps),
                laser_m=laser_in,
                lv_max_mps=lv_max,
                av_max_radps=av_max,
                dt_s=0.1,
            )
            out["command"].append((strategy, d))
        for lv, av in ((0.22, 0.0), (0.1, 1.0), (0.0, 2.0), (-0.1, 0.3), (0.2, -2.5), (1e-12, 1e-12)):
            out["safety"].append((lv, av, safety_stop(laser_in, Command(lv, av), 0.1)))
        lu = np.clip(pool_laser(laser_in) / 3.5, 0.0, 1.0)
        t = reward_terms(
            prev_dist_m=float(rng.uniform(0, 5)),
            dist_m=float(rng.uniform(0, 5)),
            arrived=bool(rng.random() < 0.1),
            min_laser_m=float(laser_in.min()),
            laser_unit=lu if i % 2 else lu.astype(np.float32),
            lv_mps=float(rng.uniform(0, 0.22)),
            av_radps=float(rng.uniform(-2.84, 2.84)),
            assoc_snr_db=float(snr[0]),
            max_snr_db=float(snr.max()),
            handover=bool(i % 5 == 0),
            omega=float(rng.uniform(0, 2)),
            kappa=float(rng.uniform(0, 2)),
        )
        out["reward"].append((t, t.as_dict()))
    return out


# What moves between CPUs is numpy's sin / cos / exp kernels (AVX-512, AVX2 and x86-64-v2 differ by
# an ulp or a few) and the order of additions in SIMD reductions, inside World.sense, build_state and
# the reward; pymunk and the RF replay are scalar C / Python. Measured: AVX2 and x86-64-v2 give the
# same bits, and the record made on an AVX-512 Xeon matched here bit for bit
# (docs/notes/2026-12-22-portability.md). The bounds below leave room for a few ulps per value and
# for an episode's closed loop carrying them over 250 steps, and stay far below what the env's
# thresholds (0.12 m collision, 0.2 m arrival, 1 dB SNR) or a regression would move.
_M = Tol(1e-9, "pymunk poses and distances, float64: a few ulps of <= 5 m carried over <= 250 steps")
_RAD = Tol(1e-9, "float64 angles: a few ulps of pi carried over <= 250 steps")
_CMD = Tol(1e-9, "commands decoded from seeded actions in float64: a few ulps of <= 2.84")
_DB = Tol(1e-9, "SNR replayed from the campaign (float64 arithmetic): a few ulps of <= 60 dB")
_UNIT32 = Tol(1e-6, "float32 state entries in [-1, 1]: a few float32 ulps (6e-8 at 1)")
_OBS_SUM = Tol(1e-4, "sum of <= 100 float32 state entries, each a few float32 ulps off at most")
_REWARD = Tol(1e-6, "float64 reward terms of magnitude <= ~300 from float32 laser inputs: far below 1e-3")
TOLERANCES = {
    # episodes
    "obs_fsum": _OBS_SUM,
    "obs_abs_fsum": _OBS_SUM,
    "reward": _REWARD,
    "x_m": _M,
    "y_m": _M,
    "dist_m": _M,
    "yaw_rad": _RAD,
    "lv_mps": _CMD,
    "av_radps": _CMD,
    "proposed_lv_mps": _CMD,
    "proposed_av_radps": _CMD,
    "snr_db": _DB,
    # what the twin gave the env: sums of a frame's ranges (360 of <= 3.5 m, or up to 1920 of <= 100 m,
    # each a few ulps off at most; the float64 sum adds log2(n) ulps of the sum, <= 3e-10 m)
    "laser_fsum_m": Tol(1e-9, "sum of 360 ranges <= 3.5 m, each a few ulps off at most"),
    "camera_fsum_m": Tol(1e-7, "sum of <= 1920 ranges <= 100 m, each a few ulps off at most"),
    # the shared functions
    "obs": _UNIT32,
    "pooled_laser_m": Tol(1e-6, "a minimum over float32 or float64 ranges: the input itself, a few ulps"),
    "pooled_camera_m": Tol(1e-5, "a minimum over float32 or float64 ranges <= 100 m: a few float32 ulps"),
    "target_error": _M,
    "lv_in": _CMD,
    "av_in": _CMD,
    **{
        k: _REWARD
        for k in (
            "progress",
            "arrival",
            "obstacle",
            "laser",
            "linear",
            "angular",
            "omega",
            "phi",
            "nav",
            "network",
            "total",
            "omega_db",
            "phi_db",
            "total_db",
        )
    },  # fmt: skip
}


# The names of each shared function's recorded values (the quantities their tolerances are stated for).
_FUNCTION_OUTPUTS = {
    "state": ("obs",),
    "pool": ("pooled_laser_m", "pooled_camera_m", "target_error"),
    "command": ("strategy", "decision"),
    "safety": ("lv_in", "av_in", "stopped"),
    "reward": ("terms", "as_dict"),
}


def compute(on_step: Callable[[str, bytes], None] | None = None) -> dict[str, Any]:
    """{"cases": {name: Flat}, "exact": {name: digest}, "summary": {...}}: every episode twice (its
    env outputs and what the twin gave it) and every shared function."""
    cases: dict[str, Flat] = {}
    exact: dict[str, str] = {}
    summary: dict[str, Any] = {"episodes": {}}
    for case in episode_cases():
        cb = None if on_step is None else (lambda b, n=case.name: on_step(n, b))
        r = run_episode_case(case, cb)
        cases[f"episode/{case.name}"], exact[f"episode/{case.name}"] = r["env_outputs"], r["env"][:24]
        cases[f"twin/{case.name}"], exact[f"twin/{case.name}"] = r["twin_outputs"], r["twin"][:24]
        summary["episodes"][case.name] = {"steps": r["steps"], "events": r["events"]}
    for name, values in function_cases().items():
        keys = _FUNCTION_OUTPUTS[name]
        cases[f"function/{name}"] = flatten_many(
            (f"#{i}", dict(zip(keys, v, strict=True))) for i, v in enumerate(values)
        )
        exact[f"function/{name}"] = hashlib.sha256(b"".join(_step_bytes(v) for v in values)).hexdigest()[:24]
    return {"cases": cases, "exact": exact, "summary": summary}


_HOW = "re-record with `python -m tests.test_env_golden --record` only at a known good commit"


@pytest.fixture(scope="module")
def env_now() -> dict[str, Any]:
    return compute()


def test_env_outputs_match_the_golden_record(env_now) -> None:
    problems, _ = GOLDEN.check(env_now["cases"], TOLERANCES)
    twin = [p for p in problems if p.startswith("twin/")]
    assert not twin, (
        f"the twin (World.sense / World.step / SNR replay) gives the env other values: a change in twin/, "
        f"not in the env; {_HOW}:\n" + "\n".join(twin[:10])
    )
    assert not problems, (
        f"env or shared-function outputs differ from the golden record; {_HOW}:\n" + "\n".join(problems[:10])
    )


@pytest.mark.bitexact
def test_env_outputs_bit_identical(env_now) -> None:
    problems = GOLDEN.check_exact(env_now["exact"])
    assert not problems, problems[0]


def test_golden_covers_the_hard_cases() -> None:
    episodes = GOLDEN.doc()["summary"]["episodes"]
    seen: Counter[str] = Counter()
    for g in episodes.values():
        seen.update(g["events"])
    missing = [e for e in EVENTS if seen[e] == 0]
    assert not missing, f"no episode case shows {missing}"
    assert sum(g["steps"] for g in episodes.values()) >= 2000


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="record, check, dump or compare the env's golden record")
    ap.add_argument("--record", "--write", action="store_true", help=f"re-record {GOLDEN.json_path.name}")
    ap.add_argument("--dump", type=Path, help="pickle every step's outputs of every case to this file")
    ap.add_argument("--compare", type=Path, help="report the first step that differs from a --dump file")
    args = ap.parse_args(argv)
    steps: list[tuple[str, bytes]] = []
    now = compute(lambda name, b: steps.append((name, b)))
    for name, g in now["summary"]["episodes"].items():
        ev = ", ".join(f"{k} {v}" for k, v in sorted(g["events"].items()))
        print(f"{name:38s} {g['steps']:4d} robot-steps  {ev}")
    if args.dump:
        args.dump.write_bytes(pickle.dumps(steps, protocol=PICKLE_PROTOCOL))
        print(f"dumped {len(steps)} steps to {args.dump}")
    if args.compare:
        ref: list[tuple[str, bytes]] = pickle.loads(args.compare.read_bytes())
        bad = [(i, a[0]) for i, (a, b) in enumerate(zip(ref, steps, strict=False)) if a != b]
        if len(ref) != len(steps):
            print(f"step count differs: {len(ref)} in the dump, {len(steps)} now")
        if bad:
            i, name = bad[0]
            print(f"{len(bad)} step(s) differ; first: #{i} of case {name}")
            print("  dump:", pickle.loads(ref[i][1]))
            print("  now: ", pickle.loads(steps[i][1]))
            return 1
        print("identical to the dump" if len(ref) == len(steps) else "")
    return GOLDEN.record_or_check(now["cases"], now["exact"], TOLERANCES, args.record, now["summary"])


if __name__ == "__main__":
    sys.exit(main())
