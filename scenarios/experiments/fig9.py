"""`darwin experiment fig9`: Module 1 accuracy along a trajectory (Fig. 9) and Module 2 calibration.

Part "iou" (Fig. 9, Sec. 5.3): the robot starts at the origin of S2 and follows a trajectory through
the floor; at every pose the laser and the camera (both methods, paper and improved) detect the
shelves, and each detection's IoU (Eq. 13) against the true box is recorded with the robot's
distance from the origin and from the shelf. Reported: IoU per obstacle, sensor and method against
distance, the max and median per sensor and obstacle, IoU against range in 0.25 m bins (the
switch-over range of the fusion, Sec. 4.1.3, is where the improved laser's median falls below the
improved camera's), printed beside the paper's maxima (laser 0.9693, camera 0.6127).

Part "trigger" (Module 2, Sec. 4.2): (a) a static S2 scene, the robot driving a loop with noisy
sensors for `--static-steps` ticks, tracked by the twin (`twin.twin_instance.observe`); the lowest
S seen bounds the tolerance from above (no false trigger); (b) `--trials` trials from random points
of the loop: the twin warms up, then one shelf within sensor range moves by `--move-m` (20 cm) in a
random direction; the trial succeeds when S drops below the tolerance within 5 ticks. The default
tolerance (`twin.similarity.DEFAULT_TOLERANCE`) is chosen from these figures; the run then checks
both properties with the real `Trigger` at that tolerance.

The functions here are pure and seeded (tests call them with small sizes); `main` does the I/O.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from twin.detect import METHODS, DetectParams, StaticMap, detect_camera, detect_laser, params_for, walls_array
from twin.geometry import scene_segments
from twin.scenario import Box, Scenario, ScenarioError, load_scenario
from twin.seeds import stream
from twin.sensors import LASER_MAX_M, PreparedSegments, SensorRig, scan
from twin.similarity import DEFAULT_PER_OBSTACLE_IOU, DEFAULT_TOLERANCE, Trigger, iou
from twin.twin_instance import RobotFrame, TwinInstance, observe

PAPER_MAX_IOU = {"laser": 0.9693, "camera": 0.6127}  # Sec. 5.3, Fig. 9
# our median IoU goals (the paper reaches <= 0.969 with the laser, <= 0.613 with the camera far)
GOALS = {"laser_within_1_5_m": 0.97, "camera_far_improved": 0.80}
DETECT_WITHIN_TICKS = 5  # our goal: a real move is caught within 5 ticks (0.5 s at dt = 0.1 s)
SPEED_MPS = 0.22  # TurtleBot3 Burger max linear speed (scenario [robot] lv_max_mps)


# ---------------------------------------------------------------------------------------------
# Trajectories


def loop_pose(s_m: float, half_x_m: float = 2.0, amp_y_m: float = 0.35) -> tuple[float, float, float]:
    """The point at arc length ~s_m on a figure-eight x = X sin(u), y = Y sin(2u) through S2's aisle.

    It starts at the origin heading +x, passes both shelves' open sides (0.27 m clear of D's and A's
    near faces, more than the robot radius) and sees them from every side the aisle allows. The
    parameter advances by s / (mean speed of u), close enough to arc length for sensing purposes.
    """
    mean_len = 4.0 * math.hypot(half_x_m, 2.0 * amp_y_m) * 1.05 / (2.0 * math.pi)
    u = s_m / mean_len
    x = half_x_m * math.sin(u)
    y = amp_y_m * math.sin(2.0 * u)
    yaw = math.atan2(2.0 * amp_y_m * math.cos(2.0 * u), half_x_m * math.cos(u))
    return x, y, yaw


def fig9_trajectory(step_m: float = 0.05) -> list[tuple[float, float, float]]:
    """Fig. 9's run: from the origin east to (2, 0) (the S2 target), around, and west to (-2, 0).

    A quarter turn of the figure-eight east, back through the origin and a quarter turn west, so
    both shelves are seen near and far, from one face and from two.
    """
    mean_len = 4.0 * math.hypot(2.0, 0.7) * 1.05 / (2.0 * math.pi)
    total_m = 2.0 * math.pi * mean_len  # one full figure-eight
    n = int(total_m / step_m)
    return [loop_pose(k * step_m) for k in range(n + 1)]


# ---------------------------------------------------------------------------------------------
# Fig. 9: IoU along the trajectory


def _box_range_m(x_m: float, y_m: float, b: Box) -> float:
    dx = max(b.x_min_m - x_m, 0.0, x_m - b.x_max_m)
    dy = max(b.y_min_m - y_m, 0.0, y_m - b.y_max_m)
    return math.hypot(dx, dy)


def iou_along_trajectory(
    sc: Scenario,
    poses: Sequence[tuple[float, float, float]],
    *,
    seed: int,
    laser_noise_m: float = 0.01,
    camera_noise_m: float = 0.01,
    columns: int = 1920,
) -> list[dict[str, Any]]:
    """One row per (pose, obstacle, sensor, method) with a detection near the obstacle: IoU vs truth.

    A detection belongs to the obstacle it overlaps most; an obstacle the sensor saw nothing of at a
    pose gives no row (it was out of range or out of the camera's field of view).
    """
    rng = stream(seed, "fig9", "iou")
    params = params_for(sc)
    walls = StaticMap(walls_array(sc.map.all_walls()))
    segs = PreparedSegments(scene_segments(sc.map.all_walls(), sc.obstacles))
    rig = SensorRig(columns)
    rows: list[dict[str, Any]] = []
    for x, y, yaw in poses:
        laser, camera = scan(
            x, y, yaw, segs, None, rig, laser_noise_m=laser_noise_m, camera_noise_m=camera_noise_m, rng=rng
        )
        for method in METHODS:
            found = {
                "laser": detect_laser(x, y, yaw, laser, walls, method=method, params=params),
                "camera": detect_camera(x, y, yaw, camera, walls, method=method, params=params),
            }
            for sensor, dets in found.items():
                for b in sc.obstacles:
                    scored = [(iou(d, b), d) for d in dets]
                    scored = [
                        sd for sd in scored if sd[0] > 0.0 or _box_range_m(sd[1].cx_m, sd[1].cy_m, b) < 0.3
                    ]
                    if not scored:
                        continue
                    v, _ = max(scored, key=lambda sd: sd[0])
                    rows.append(
                        {
                            "x": x,
                            "y": y,
                            "yaw": yaw,
                            "dist_origin_m": math.hypot(x, y),
                            "range_m": _box_range_m(x, y, b),
                            "obstacle": b.id,
                            "sensor": sensor,
                            "method": method,
                            "iou": float(v),
                        }
                    )
    return rows


def summarise_iou(rows: Sequence[dict[str, Any]], bin_m: float = 0.25) -> dict[str, Any]:
    """Max and median per (sensor, method, obstacle); median per range bin; the switch-over range."""
    out: dict[str, Any] = {"per_obstacle": {}, "by_range": {}, "goals": {}}
    keys = sorted({(r["sensor"], r["method"], r["obstacle"]) for r in rows})
    for sensor, method, obstacle in keys:
        v = np.array(
            [
                r["iou"]
                for r in rows
                if (r["sensor"], r["method"], r["obstacle"]) == (sensor, method, obstacle)
            ]
        )
        out["per_obstacle"][f"{sensor}/{method}/{obstacle}"] = {
            "max": float(v.max()),
            "median": float(np.median(v)),
            "n": int(v.shape[0]),
        }
    edges = np.arange(0.0, LASER_MAX_M + bin_m, bin_m)
    for sensor in ("laser", "camera"):
        for method in METHODS:
            sel = [r for r in rows if r["sensor"] == sensor and r["method"] == method]
            med = []
            for lo, hi in zip(edges[:-1], edges[1:], strict=True):
                v = [r["iou"] for r in sel if lo <= r["range_m"] < hi]
                med.append(float(np.median(v)) if len(v) >= 3 else None)
            out["by_range"][f"{sensor}/{method}"] = med
    out["range_bins_m"] = [float(e) for e in edges]
    lz, cz = out["by_range"]["laser/improved"], out["by_range"]["camera/improved"]
    # The switch-over: the nearest bin from which on the camera's median is at least the laser's in
    # every bin where both saw the shelf (None: the laser is better out to its 3.5 m range).
    both = [k for k, (lv, cv) in enumerate(zip(lz, cz, strict=True)) if lv is not None and cv is not None]
    switch = None
    for k in reversed(both):
        if cz[k] < lz[k]:
            break
        switch = float(edges[k])
    out["switch_range_m"] = switch

    def sel(sensor: str, method: str, lo: float, hi: float) -> list[float]:
        return [
            r["iou"]
            for r in rows
            if r["sensor"] == sensor and r["method"] == method and lo <= r["range_m"] < hi
        ]

    near = sel("laser", "improved", 0.0, 1.5)
    far = sel("camera", "improved", 1.5, 100.0)
    out["goals"] = {
        "laser_improved_within_1_5_m_median": float(np.median(near)) if near else None,
        "laser_improved_within_1_5_m_p10": float(np.percentile(near, 10)) if near else None,
        "camera_improved_far_median": float(np.median(far)) if far else None,
        "camera_improved_far_p10": float(np.percentile(far, 10)) if far else None,
    }
    for sensor in ("laser", "camera"):
        for method in METHODS:
            v = [r["iou"] for r in rows if r["sensor"] == sensor and r["method"] == method]
            out[f"max_{sensor}_{method}"] = float(max(v)) if v else None
            out[f"median_{sensor}_{method}"] = float(np.median(v)) if v else None
    return out


# ---------------------------------------------------------------------------------------------
# Module 2: trigger calibration


@dataclass
class _Sim:
    """One robot driving the loop in a (possibly edited) S2 with noisy sensors, tracked by the twin."""

    sc: Scenario
    rng: np.random.Generator
    laser_noise_m: float
    camera_noise_m: float
    rig: SensorRig
    walls: StaticMap
    boxes: tuple[Box, ...]
    segs: PreparedSegments
    s_m: float
    tick: int = 0
    instance: TwinInstance = TwinInstance()
    params: DetectParams | None = None

    @classmethod
    def start(
        cls, sc: Scenario, rng: np.random.Generator, s_m: float, noise: tuple[float, float], columns: int
    ):
        return cls(
            sc,
            rng,
            noise[0],
            noise[1],
            SensorRig(columns),
            StaticMap(walls_array(sc.map.all_walls())),
            sc.obstacles,
            PreparedSegments(scene_segments(sc.map.all_walls(), sc.obstacles)),
            s_m,
            params=params_for(sc),
        )

    def pose(self) -> tuple[float, float, float]:
        return loop_pose(self.s_m)

    def set_boxes(self, boxes: tuple[Box, ...]) -> None:
        self.boxes = boxes
        self.segs = PreparedSegments(scene_segments(self.sc.map.all_walls(), boxes))

    def step(self) -> TwinInstance:
        x, y, yaw = self.pose()
        laser, camera = scan(
            x,
            y,
            yaw,
            self.segs,
            None,
            self.rig,
            laser_noise_m=self.laser_noise_m,
            camera_noise_m=self.camera_noise_m,
            rng=self.rng,
        )
        frame = RobotFrame("r0", x, y, yaw, laser, camera)
        self.instance, _ = observe(self.instance, [frame], self.tick, self.walls, detect_params=self.params)
        self.tick += 1
        self.s_m += SPEED_MPS * self.sc.dt_s
        return self.instance


def _s_min(trigger: Trigger) -> float:
    return min(trigger.last_s_previous, trigger.last_s_reference)


def static_run(
    sc: Scenario,
    steps: int,
    *,
    seed: int,
    tolerance: float = DEFAULT_TOLERANCE,
    per_obstacle_iou: float | None = DEFAULT_PER_OBSTACLE_IOU,
    warmup_ticks: int = 20,
    noise: tuple[float, float] = (0.01, 0.01),
    columns: int = 1920,
) -> dict[str, Any]:
    """(a) A static scene for `steps` ticks after warm-up: false triggers at `tolerance`, lowest S.

    The lowest S is taken against the first reference (never rebased, since a rebase happens only
    on a firing), so it bounds from above every tolerance that gives no false trigger.
    """
    rng = stream(seed, "fig9", "static")
    sim = _Sim.start(sc, rng, float(rng.uniform(0.0, 20.0)), noise, columns)
    for _ in range(warmup_ticks):
        sim.step()
    probe = Trigger(0.0, per_obstacle_iou=None)  # never fires: records S against the fixed first reference
    real = Trigger(tolerance, per_obstacle_iou=per_obstacle_iou)
    s_lowest, worst_iou, events = 1.0, 1.0, []
    for _ in range(steps):
        inst = sim.step()
        probe.update(inst)
        s_lowest = min(s_lowest, _s_min(probe))
        worst_iou = min(worst_iou, probe.last_worst_iou)
        ev = real.update(inst)
        if ev is not None:
            events.append(ev)
    return {
        "steps": steps,
        "tolerance": tolerance,
        "per_obstacle_iou": per_obstacle_iou,
        "false_triggers": len(events),
        "first_false_trigger": None if not events else _event_dict(events[0]),
        "s_lowest": s_lowest,
        "worst_obstacle_iou": float(worst_iou),
        "obstacles_tracked": len(sim.instance.confirmed()),
    }


def _event_dict(ev: Any) -> dict[str, Any]:
    return {
        "tick": ev.tick,
        "similarity": ev.similarity,
        "against": ev.against,
        "appeared": list(ev.appeared),
        "vanished": list(ev.vanished),
        "moved": list(ev.moved),
    }


def _moved_box(b: Box, dx: float, dy: float) -> Box:
    return replace(b, cx_m=b.cx_m + dx, cy_m=b.cy_m + dy)


def _fits(
    sc: Scenario, b: Box, others: Sequence[Box], path: Sequence[tuple[float, float, float]], r_m: float
) -> bool:
    m = sc.map
    if b.x_min_m < m.x_min_m or b.x_max_m > m.x_max_m or b.y_min_m < m.y_min_m or b.y_max_m > m.y_max_m:
        return False
    if any(_box_range_m(x, y, b) < r_m + 0.05 for x, y, _ in path):
        return False  # the robot would drive into it (the twin has no physics)
    return all(iou(b, o) == 0.0 for o in others)


def move_trials(
    sc: Scenario,
    trials: int,
    *,
    seed: int,
    tolerance: float = DEFAULT_TOLERANCE,
    per_obstacle_iou: float | None = DEFAULT_PER_OBSTACLE_IOU,
    move_m: float = 0.20,
    warmup_ticks: int = 20,
    within_ticks: int = DETECT_WITHIN_TICKS,
    max_range_m: float = 3.0,
    noise: tuple[float, float] = (0.01, 0.01),
    columns: int = 1920,
) -> dict[str, Any]:
    """(b) Move one shelf within sensor range by move_m after a warm-up; caught within `within_ticks`?

    Each trial starts a fresh twin at a random point of the loop. "Within sensor range": the shelf's
    nearest point is within `max_range_m` of the robot before and after the move (the laser reaches
    3.5 m; a shelf at 3.4 m returns a handful of grazing rays). Also records the lowest S reached
    in the window (against the pre-move reference) so that any tolerance can be evaluated, and
    whether the trigger fired before the move (a false trigger during warm-up).
    """
    rng = stream(seed, "fig9", "move")
    r_robot = sc.robot_model.radius_m if hasattr(sc, "robot_model") else 0.105
    caught, early, lowest, worst, delays, details = 0, 0, [], [], [], []
    for trial in range(trials):
        sim = _Sim.start(sc, rng, float(rng.uniform(0.0, 40.0)), noise, columns)
        for _ in range(warmup_ticks // 2):
            sim.step()
        trig = Trigger(tolerance, per_obstacle_iou=per_obstacle_iou)
        probe = Trigger(0.0, per_obstacle_iou=None)
        fired_early = False
        for _ in range(warmup_ticks - warmup_ticks // 2):
            inst = sim.step()
            probe.update(inst)
            fired_early |= trig.update(inst) is not None
        early += fired_early
        x, y, _ = sim.pose()
        window = [loop_pose(sim.s_m + k * SPEED_MPS * sc.dt_s) for k in range(within_ticks + 1)]
        cand = [b for b in sim.boxes if _box_range_m(x, y, b) <= max_range_m]
        move = None
        for _ in range(200):
            if not cand:
                break
            b = cand[int(rng.integers(len(cand)))]
            a = float(rng.uniform(-math.pi, math.pi))
            nb = _moved_box(b, move_m * math.cos(a), move_m * math.sin(a))
            others = [o for o in sim.boxes if o.id != b.id]
            if _box_range_m(x, y, nb) <= max_range_m and _fits(sc, nb, others, window, r_robot):
                move = (b, nb, a)
                break
        if move is None:
            details.append({"trial": trial, "skipped": "no shelf within range could move"})
            continue
        b, nb, a = move
        sim.set_boxes(tuple(nb if o.id == b.id else o for o in sim.boxes))
        # A fresh trigger per trial whose reference is the pre-move twin (a false trigger during the
        # warm-up is counted above; it must not pre-empt the move's event).
        trig = Trigger(tolerance, reference=trig.reference, per_obstacle_iou=per_obstacle_iou)
        trig.previous = probe.previous
        s_low, w_low, delay = 1.0, 1.0, None
        for k in range(1, within_ticks + 1):
            inst = sim.step()
            probe.update(inst)
            s_low = min(s_low, _s_min(probe))
            w_low = min(w_low, probe.last_worst_iou)
            if trig.update(inst) is not None and delay is None:
                delay = k
        lowest.append(s_low)
        worst.append(w_low)
        if delay is not None:
            caught += 1
            delays.append(delay)
        details.append(
            {
                "trial": trial,
                "obstacle": b.id,
                "angle_rad": a,
                "range_m": _box_range_m(x, y, nb),
                "s_lowest": s_low,
                "delay_ticks": delay,
            }
        )
    done = len(lowest)
    return {
        "trials": done,
        "skipped": trials - done,
        "tolerance": tolerance,
        "move_m": move_m,
        "within_ticks": within_ticks,
        "caught": caught,
        "caught_ratio": caught / done if done else None,
        "false_triggers_in_warmup": early,
        "delay_ticks_hist": {str(k): delays.count(k) for k in range(1, within_ticks + 1)},
        "s_lowest_after_move": lowest,
        "worst_obstacle_iou_after_move": worst,
        "details": details,
    }


def choose_tolerance(
    s_static_lowest: float, s_move_lowest: Sequence[float], quantile: float = 0.995
) -> dict[str, Any]:
    """The tolerance halfway between the static floor and the move ceiling (2 decimals).

    No false trigger needs tol <= s_static_lowest; catching a share q of the moves needs
    tol > the q-quantile of the lowest S the moves reached. Halfway leaves equal margin to both.
    """
    ceiling = float(np.quantile(np.asarray(s_move_lowest), quantile)) if len(s_move_lowest) else 0.0
    mid = 0.5 * (s_static_lowest + ceiling)
    return {
        "static_floor": s_static_lowest,
        "move_ceiling": ceiling,
        "quantile": quantile,
        "feasible": ceiling < s_static_lowest,
        "tolerance": math.floor(mid * 100.0) / 100.0,
    }


# ---------------------------------------------------------------------------------------------
# CLI


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="darwin experiment fig9", description=(__doc__ or "").split("\n")[0])
    p.add_argument("--scenario", default="s2", help="scenario (default s2, the paper's Fig. 9)")
    p.add_argument("--json", default=None, help="write the result JSON here")
    p.add_argument("--plot", default=None, help="write the figure (PNG) here")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--part", choices=("iou", "trigger", "all"), default="all")
    p.add_argument("--step-m", type=float, default=0.05, help="trajectory sampling (m), part iou")
    p.add_argument("--static-steps", type=int, default=10_000, help="part trigger (a)")
    p.add_argument("--trials", type=int, default=1000, help="part trigger (b)")
    p.add_argument("--move-m", type=float, default=0.20, help="part trigger (b): the real move (m)")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE, help="tolerance to verify")
    p.add_argument(
        "--per-obstacle-iou",
        type=float,
        default=-1.0 if DEFAULT_PER_OBSTACLE_IOU is None else DEFAULT_PER_OBSTACLE_IOU,
        help="per-obstacle guard to verify (negative: off)",
    )
    p.add_argument("--laser-noise-m", type=float, default=0.01, help="1 sigma (LDS-01: 0.01)")
    p.add_argument("--camera-noise-m", type=float, default=0.01, help="1 sigma")
    p.add_argument("--quick", action="store_true", help="small sizes: 1000 static steps, 50 trials")
    return p


def _check(args: argparse.Namespace) -> None:
    for flag, v, lo, hi in (
        ("--step-m", args.step_m, 0.005, 1.0),
        ("--static-steps", args.static_steps, 1, 1_000_000),
        ("--trials", args.trials, 1, 100_000),
        ("--move-m", args.move_m, 0.01, 1.0),
        ("--tolerance", args.tolerance, 0.0, 1.0),
        ("--per-obstacle-iou", args.per_obstacle_iou, -1.0, 1.0),
        ("--laser-noise-m", args.laser_noise_m, 0.0, 0.5),
        ("--camera-noise-m", args.camera_noise_m, 0.0, 0.5),
    ):
        if not (lo <= v <= hi):
            raise ValueError(f"{flag} {v!r} out of range [{lo}, {hi}]")


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    try:
        _check(args)
        sc = load_scenario(args.scenario)
    except (ValueError, ScenarioError) as exc:
        msg = exc.problems[0] if isinstance(exc, ScenarioError) and exc.problems else str(exc)
        print(f"darwin experiment fig9: error: {msg}", file=sys.stderr)
        return 2
    if args.quick:
        args.static_steps, args.trials = min(args.static_steps, 1000), min(args.trials, 50)
    noise = (args.laser_noise_m, args.camera_noise_m)
    result: dict[str, Any] = {"experiment": "fig9", "scenario": sc.name, "seed": args.seed, "noise_m": noise}
    t0 = time.perf_counter()
    if args.part in ("iou", "all"):
        poses = fig9_trajectory(args.step_m)
        rows = iou_along_trajectory(
            sc, poses, seed=args.seed, laser_noise_m=noise[0], camera_noise_m=noise[1]
        )
        summ = summarise_iou(rows)
        result["iou"] = {"poses": len(poses), "summary": summ, "rows": rows}
        _print_iou(summ)
    if args.part in ("trigger", "all"):
        st = static_run(sc, args.static_steps, seed=args.seed, tolerance=args.tolerance, noise=noise)
        mv = move_trials(
            sc, args.trials, seed=args.seed, tolerance=args.tolerance, move_m=args.move_m, noise=noise
        )
        choice = choose_tolerance(st["s_lowest"], mv["s_lowest_after_move"])
        choice_obstacle = choose_tolerance(st["worst_obstacle_iou"], mv["worst_obstacle_iou_after_move"])
        result["trigger"] = {
            "static": st,
            "move": mv,
            "choice": choice,
            "choice_per_obstacle": choice_obstacle,
        }
        _print_trigger(st, mv, choice, choice_obstacle)
    result["wall_s"] = time.perf_counter() - t0
    if args.json:
        from scenarios.experiments.common import write_json

        write_json(args.json, result)
    if args.plot and "iou" in result:
        plot(result["iou"]["rows"], result["iou"]["summary"], args.plot)
    return 0


def _fmt(v: float | None) -> str:
    return "  -  " if v is None else f"{v:.3f}"


def _print_iou(summ: dict[str, Any]) -> None:
    print("Fig. 9: IoU of detections against the true shelves along the trajectory")
    print(f"{'sensor/method/obstacle':<26} {'max':>6} {'median':>7} {'n':>5}   paper max")
    for key, v in summ["per_obstacle"].items():
        sensor, method = key.split("/")[:2]
        paper = f"{PAPER_MAX_IOU[sensor]:.4f}" if method == "paper" else ""
        print(f"{key:<26} {v['max']:6.3f} {v['median']:7.3f} {v['n']:5d}   {paper}")
    g = summ["goals"]
    print(
        f"laser improved within 1.5 m: median {_fmt(g['laser_improved_within_1_5_m_median'])} "
        f"(goal >= {GOALS['laser_within_1_5_m']}); camera improved far (>= 1.5 m): median "
        f"{_fmt(g['camera_improved_far_median'])} (goal >= {GOALS['camera_far_improved']})"
    )
    bins = summ["range_bins_m"]
    print("median IoU by range (m):   " + " ".join(f"{b:5.2f}" for b in bins[:-1]))
    for key, med in summ["by_range"].items():
        print(f"  {key:<24}" + " ".join(f"{_fmt(m):>5}" for m in med))
    print(
        f"camera's median >= the laser's from {summ['switch_range_m']} m on; "
        f"fusion switch (DetectParams.switch_range_m): {DetectParams().switch_range_m} m"
    )


def _print_trigger(
    st: dict[str, Any], mv: dict[str, Any], choice: dict[str, Any], choice_obstacle: dict[str, Any]
) -> None:
    print(f"Module 2 trigger at tolerance {st['tolerance']}, per-obstacle guard {st['per_obstacle_iou']}:")
    print(
        f"  (a) static scene: {st['false_triggers']} false trigger(s) in {st['steps']} noisy steps; "
        f"lowest S {st['s_lowest']:.4f}, worst obstacle IoU {st['worst_obstacle_iou']:.4f}"
    )
    ratio = mv["caught_ratio"]
    print(
        f"  (b) {mv['move_m'] * 100:.0f} cm move within range: caught within {mv['within_ticks']} ticks "
        f"in {mv['caught']}/{mv['trials']} trials ({_fmt(ratio)}); delays {mv['delay_ticks_hist']}; "
        f"false triggers in warm-up: {mv['false_triggers_in_warmup']}"
    )
    print(
        f"  choice: static floor {choice['static_floor']:.4f}, move ceiling (q={choice['quantile']}) "
        f"{choice['move_ceiling']:.4f} -> tolerance {choice['tolerance']:.2f}"
        + ("" if choice["feasible"] else "  (INFEASIBLE: the ranges overlap)")
    )
    c = choice_obstacle
    print(
        f"  per-obstacle: static floor {c['static_floor']:.4f}, move ceiling {c['move_ceiling']:.4f} "
        f"-> guard {c['tolerance']:.2f}" + ("" if c["feasible"] else "  (INFEASIBLE)")
    )


def plot(rows: Sequence[dict[str, Any]], summ: dict[str, Any], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    colours = {"A": "tab:blue", "D": "tab:orange"}
    for ax, sensor in zip(axes[:2], ("laser", "camera"), strict=True):
        for method, marker in (("paper", "x"), ("improved", ".")):
            for ob in sorted({r["obstacle"] for r in rows}):
                sel = [
                    r for r in rows if r["sensor"] == sensor and r["method"] == method and r["obstacle"] == ob
                ]
                ax.scatter(
                    [r["dist_origin_m"] for r in sel],
                    [r["iou"] for r in sel],
                    s=8,
                    marker=marker,
                    color=colours.get(ob),
                    label=f"{ob} {method}",
                    alpha=0.7,
                )
        ax.axhline(PAPER_MAX_IOU[sensor], color="grey", ls="--", lw=0.8, label="paper max")
        ax.set_title(f"{sensor}: IoU vs distance from the origin")
        ax.set_xlabel("distance from origin (m)")
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=7)
    ax = axes[2]
    edges = summ["range_bins_m"]
    mids = [(a + b) / 2 for a, b in zip(edges[:-1], edges[1:], strict=True)]
    for key, med in summ["by_range"].items():
        ax.plot(
            [m for m, v in zip(mids, med, strict=True) if v is not None],
            [v for v in med if v is not None],
            marker="o",
            label=key,
        )
    if summ["switch_range_m"] is not None:
        ax.axvline(summ["switch_range_m"], color="k", ls=":", lw=0.8, label="camera median >= laser")
    ax.axvline(DetectParams().switch_range_m, color="k", ls="--", lw=0.8, label="fusion switch (default)")
    ax.set_title("median IoU vs range to the shelf")
    ax.set_xlabel("range (m)")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
