"""The twin instance D_t (Sec. 4.2): tracking across ticks and robots, O(O) storage, Module 2 on it."""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scenarios.experiments.fig9 import loop_pose, move_trials, static_run  # noqa: E402
from tests.golden import (  # noqa: E402
    DATA_DIR,
    Flat,
    Golden,
    Tol,
    digest,
    exact_text,
    flatten_many,
    load_arrays,
    pack_ranges,
    save_arrays,
    unpack_ranges,
)
from twin.detect import Detection, StaticMap, params_for, walls_array  # noqa: E402
from twin.geometry import scene_segments  # noqa: E402
from twin.scenario import Box, load_scenario, with_robot_count  # noqa: E402
from twin.seeds import stream  # noqa: E402
from twin.sensors import SensorRig, scan  # noqa: E402
from twin.similarity import DEFAULT_TOLERANCE, Trigger, compare, iou, similarity  # noqa: E402
from twin.twin_instance import (  # noqa: E402
    LaserView,
    RobotFrame,
    TrackedObstacle,
    TrackerParams,
    TwinInstance,
    _free_space_evidence,
    _pass_through_counts,
    observe,
    update,
)

S2 = load_scenario("s2")
WALLS = StaticMap(walls_array(S2.map.all_walls()))
RIG = SensorRig(1920)
TRUTH = {b.id: b for b in S2.obstacles}


def frame(rid, pose, boxes, rng, circles=None, camera=True):
    segs = scene_segments(S2.map.all_walls(), boxes)
    laser, cam = scan(*pose, segs, circles, RIG, laser_noise_m=0.01, camera_noise_m=0.01, rng=rng)
    return RobotFrame(rid, *pose, laser, cam if camera else None)


def by_truth(inst: TwinInstance) -> dict[str, object]:
    """Confirmed track matched to each true shelf (best IoU)."""
    out = {}
    for b in S2.obstacles:
        best = max(inst.confirmed(), key=lambda t, b=b: iou(t, b), default=None)
        if best is not None and iou(best, b) > 0.5:
            out[b.id] = best
    return out


def test_static_scene_storage_is_one_record_per_obstacle():
    rng = np.random.default_rng(1)
    inst = TwinInstance()
    ids = None
    for tick in range(150):
        inst, _ = observe(inst, [frame("r0", loop_pose(0.022 * tick), S2.obstacles, rng)], tick, WALLS)
        if tick >= 5:
            assert len(inst.tracks) == 2  # O(O): one record per shelf, however many frames
            now = {k: t.id for k, t in by_truth(inst).items()}
            ids = ids or now
            assert now == ids  # ids are stable across ticks
    for oid, t in by_truth(inst).items():
        assert iou(t, TRUTH[oid]) > 0.93
        assert t.confidence == 1.0 and t.last_seen_tick == 149 and t.first_seen_tick == 0


def test_new_track_confirms_after_two_detections_and_a_ghost_never_does():
    d = Detection(0.0, 0.0, 0.5, 0.5, "laser", "improved", 1.0, 10)
    inst = update(TwinInstance(), [d], 0)
    assert inst.tracks[0].confidence < 0.5 and inst.confirmed() == ()
    inst = update(inst, [replace(d, cx_m=0.01)], 1)
    assert len(inst.confirmed()) == 1 and inst.confirmed()[0].hits == 2
    ghost = update(TwinInstance(), [d], 0)
    for tick in range(1, 20):
        ghost = update(ghost, [], tick)
    assert ghost.confirmed() == ()


def test_out_of_view_keeps_record_and_last_seen_tick():
    d = Detection(1.5, -1.0, 0.56, 0.77, "laser", "improved", 1.0, 10)
    inst = TwinInstance()
    for tick in range(3):
        inst = update(inst, [d], tick)
    # Ticks with no detection and no laser view through the shelf are no evidence it is gone.
    for tick in range(3, 50):
        inst = update(inst, [], tick)
    (t,) = inst.confirmed()
    assert t.last_seen_tick == 2 and t.confidence == pytest.approx(1.0)


def test_two_robots_merge_into_one_track_per_obstacle_and_mask_each_other():
    rng = np.random.default_rng(2)
    inst = TwinInstance()
    p0, p1 = (0.0, 0.0, 0.0), (0.6, -0.3, math.pi)
    circles = np.array([[p0[0], p0[1], 0.105], [p1[0], p1[1], 0.105]])
    for tick in range(5):
        frames = [
            frame("r0", p0, S2.obstacles, rng, circles[1:]),
            frame("r1", p1, S2.obstacles, rng, circles[:1]),
        ]
        inst, dets = observe(inst, frames, tick, WALLS)
    assert len(inst.tracks) == 2  # each robot sees the other: masked, not an obstacle
    assert set(by_truth(inst)) == {"A", "D"}
    # Without the other robot's pose the robot would be an obstacle.
    seen_robot = observe(TwinInstance(), [frame("r0", p0, S2.obstacles, rng, circles[1:])], 0, WALLS)[1]
    assert len(seen_robot) == 3


def test_move_is_tracked_and_reported_by_the_trigger():
    rng = np.random.default_rng(3)
    inst = TwinInstance()
    pose = (0.0, -0.2, -0.3)
    for tick in range(10):
        inst, _ = observe(inst, [frame("r0", pose, S2.obstacles, rng)], tick, WALLS)
    trig = Trigger()
    assert trig.update(inst) is None
    d_id = by_truth(inst)["D"].id
    moved = tuple(replace(b, cy_m=b.cy_m + 0.2) if b.id == "D" else b for b in S2.obstacles)
    events = []
    for tick in range(10, 16):
        inst, _ = observe(inst, [frame("r0", pose, moved, rng)], tick, WALLS)
        ev = trig.update(inst)
        if ev is not None:
            events.append(ev)
    # The track moves by the gain 0.5 per tick: S falls below 0.86 within two ticks of the move.
    assert events and 10 <= events[0].tick <= 11 and events[0].moved == (d_id,)
    assert events[0].similarity < DEFAULT_TOLERANCE
    assert iou(by_truth(inst)["D"], moved[1]) > 0.9  # the track followed, same id


def test_removed_obstacle_vanishes_after_frames_look_through_it():
    rng = np.random.default_rng(4)
    inst = TwinInstance()
    pose = (0.5, -0.3, -0.3)
    for tick in range(6):
        inst, _ = observe(inst, [frame("r0", pose, S2.obstacles, rng)], tick, WALLS)
    trig = Trigger()
    trig.update(inst)
    d_id = by_truth(inst)["D"].id
    only_a = tuple(b for b in S2.obstacles if b.id != "D")
    fired = None
    for tick in range(6, 12):
        inst, _ = observe(inst, [frame("r0", pose, only_a, rng)], tick, WALLS)
        fired = fired or trig.update(inst)
    assert d_id not in {t.id for t in inst.tracks}
    assert fired is not None and fired.vanished == (d_id,) and fired.tick <= 9


def test_bad_frame_names_the_robot():
    bad = RobotFrame("r7", 0.0, 0.0, 0.0, np.ones(12))
    with pytest.raises(ValueError, match="r7.*shape"):
        observe(TwinInstance(), [bad], 3, WALLS)


def test_trigger_statistics_at_the_default_tolerance():
    """Module 2's two properties on a seeded run (the full 10,000 steps / 1000 trials: fig9)."""
    st = static_run(S2, 300, seed=5)
    assert st["false_triggers"] == 0 and st["s_lowest"] > DEFAULT_TOLERANCE
    mv = move_trials(S2, 20, seed=5)
    assert mv["trials"] >= 18 and mv["caught"] == mv["trials"]
    assert max(mv["s_lowest_after_move"]) < DEFAULT_TOLERANCE
    # The same harness does register a miss: a 2 cm move is below what the tolerance is set to see.
    small = move_trials(S2, 5, seed=5, move_m=0.02)
    assert small["caught"] < small["trials"]


def test_partial_detections_confirm_presence_but_never_shape_or_start_a_track():
    full = Detection(1.5, -1.0, 0.56, 0.77, "laser", "improved", 1.0, 30)
    cut = Detection(1.3, -1.2, 0.2, 0.3, "camera", "improved", 1.0, 40, partial=True)
    assert update(TwinInstance(), [cut], 0).tracks == ()
    inst = update(TwinInstance(), [full], 0)
    before = inst.tracks[0]
    inst = update(inst, [cut], 1)
    after = inst.tracks[0]
    assert (after.cx_m, after.cy_m, after.w_m, after.h_m) == (
        before.cx_m,
        before.cy_m,
        before.w_m,
        before.h_m,
    )
    assert after.last_seen_tick == 1 and after.confidence > before.confidence and after.hits == 2


# ---------------------------------------------------------------------------------------------
# Golden record: the twin instance D_t and Module 2 on frozen inputs, so that speed work on
# `update` and the trigger cannot move their outputs. Seeded runs in S1-S4 and the warehouse with
# 16 robots (robots walking, an obstacle moved, one removed, one added, noisy float32 frames,
# odometry off the truth) were built once through twin.sensors and twin.detect; what `observe`
# hands `update` each tick (the detections and the laser views) is frozen in
# tests/data/twin_golden_inputs.npz, so a change of the sensors, of detection, or a CPU whose `sin`
# rounds otherwise leaves the tracker's inputs alone. Synthetic detections and laser views reach the
# rare branches (partial boxes, groups of new detections, rays along the axes where the slab test
# divides by 0); they are drawn from seeded generators (uniform and normal draws are the same bits
# on every x86-64 CPU). Discrete outputs (track ids, hits, ticks, sources, event ticks, kinds and
# ids) must match exactly, floats within TWIN_TOLERANCES; the record (tests/twin_golden.json with
# tests/data/twin_golden_outputs.npz) names the numpy / torch versions and CPU features it was made
# with. `pytest -m bitexact` checks a digest of every float too (one machine only). Re-record only
# at a commit whose tracker and trigger are known good:
#
#     python -m tests.test_twin_instance --record [--new-inputs] [--dump /tmp/twin_golden.txt]

TWIN_GOLDEN = Golden("twin_golden")
TWIN_INPUTS_PATH = DATA_DIR / "twin_golden_inputs.npz"
GOLDEN_RUNS = {"s1": (2, 50), "s2": (3, 60), "s3": (2, 50), "s4": (2, 50), "warehouse": (16, 30)}
# Inputs are frozen; what moves between CPUs is the tracker's own arithmetic (the slab test's
# divisions are exact IEEE, but numpy reductions and hypot / sqrt kernels follow the SIMD width).
# The track update is a convex blend (gain 0.5), which shrinks an error rather than grows it, so a
# few ulps of a <= 60 m coordinate stay a few ulps over 60 ticks; 1e-9 is 10^5 of those and far
# below the 1 cm a match gate or the 0.86 similarity tolerance can tell. Unitless scores in [0, 1]
# (IoU, similarity, confidence) get the same bound: a few ulps of 1 is 1e-15.
_M = Tol(1e-9, "metres of a convex blend of frozen detections: a few ulps of <= 60 m, far below 1 cm")
_M2 = Tol(1e-9, "areas of boxes <= a few m^2 from the same coordinates: a few ulps, far below 1 cm^2")
_UNIT = Tol(1e-9, "a score in [0, 1] from the same areas: a few ulps of 1, far below the tolerance step")
TWIN_TOLERANCES = {
    "cx_m": _M,
    "cy_m": _M,
    "w_m": _M,
    "h_m": _M,
    "intersection_m2": _M2,
    "union_m2": _M2,
    "confidence": _UNIT,
    "similarity": _UNIT,
    "s_previous": _UNIT,
    "s_reference": _UNIT,
    "worst_iou": _UNIT,
    "mean": _UNIT,
    "pooled": _UNIT,
    "literal": _UNIT,
}


def _triggers() -> list[Trigger]:
    return [
        Trigger(cooldown_ticks=3, settle_ticks=2),  # as the edge runs it, roughly
        Trigger(0.95, form="pooled", per_obstacle_iou=None),
        Trigger(0.2, form="literal", per_obstacle_iou=0.9, cooldown_ticks=1),
    ]


def _step_outputs(triggers: list[Trigger], inst: TwinInstance, prev: TwinInstance) -> dict:
    """D_t, each trigger's scores and event, the changes and the three similarity forms."""
    trig_out = []
    for k, trig in enumerate(triggers):
        ev = trig.update(inst)
        if ev is not None and k == 0:
            trig.rebase(inst.confirmed())  # a deployed retrain, as the edge does
        trig_out.append(
            {
                "s_previous": trig.last_s_previous,
                "s_reference": trig.last_s_reference,
                "worst_iou": trig.last_worst_iou,
                "event": ev,
            }
        )
    old, new = prev.confirmed(), inst.confirmed()
    return {
        "D": (inst.tick, inst.next_id, inst.tracks),
        "triggers": trig_out,
        "changes": compare(old, new),
        "forms": {form: similarity(old, new, form) for form in ("mean", "pooled", "literal")},
    }


def _free_xy(sc, boxes, x_m: float, y_m: float, margin_m: float = 0.2) -> bool:
    if not sc.map.contains(x_m, y_m, margin_m):
        return False
    return all(
        abs(x_m - b.cx_m) >= b.w_m / 2 + margin_m or abs(y_m - b.cy_m) >= b.h_m / 2 + margin_m for b in boxes
    )


def _nearest_box(boxes, x_m: float, y_m: float) -> int:
    return int(np.argmin([math.hypot(b.cx_m - x_m, b.cy_m - y_m) for b in boxes]))


TickInput = tuple[list[Detection], list[LaserView]]


def _scenario_inputs(name: str) -> list[TickInput]:
    """What `observe` hands `update` each tick of a seeded live-like run: K robots walking, the scene
    changing (built through twin.sensors and twin.detect; only --new-inputs runs this)."""
    k, ticks = GOLDEN_RUNS[name]
    sc = with_robot_count(load_scenario(name), k)
    sm = StaticMap(walls_array(sc.map.all_walls()))
    dparams = params_for(sc)
    rig = SensorRig(sc.robot_model.camera_columns)
    rng = stream(7, "twin-golden", name)
    boxes = list(sc.obstacles)
    poses = [[r.start.x_m, r.start.y_m, r.start.yaw_rad] for r in sc.robots]
    inst = TwinInstance()
    out: list[TickInput] = []
    for tick in range(ticks):
        if tick == ticks // 4 and boxes:  # move the shelf nearest robot 0 by 25 cm
            j = _nearest_box(boxes, *poses[0][:2])
            boxes[j] = replace(boxes[j], cx_m=boxes[j].cx_m + 0.25)
        if tick == ticks // 2 and boxes:  # remove the one nearest the last robot
            del boxes[_nearest_box(boxes, *poses[-1][:2])]
        if tick == 3 * ticks // 4:  # a new box 1.2 m ahead of robot 0, if the floor is free there
            x, y, yaw = poses[0]
            bx, by = x + 1.2 * math.cos(yaw), y + 1.2 * math.sin(yaw)
            if _free_xy(sc, boxes, bx, by, 0.5):
                boxes.append(Box("NEW", bx, by, 0.4, 0.5, 0.88))
        for p in poses:  # a random walk on free floor
            for _ in range(20):
                yaw = p[2] + float(rng.normal(0.0, 0.3))
                step_m = float(rng.uniform(0.0, 0.12))
                x, y = p[0] + step_m * math.cos(yaw), p[1] + step_m * math.sin(yaw)
                if _free_xy(sc, boxes, x, y) and all(
                    math.hypot(x - q[0], y - q[1]) > 0.3 for q in poses if q is not p
                ):
                    p[:] = [x, y, yaw]
                    break
            else:
                p[2] += 0.5
        segs = scene_segments(sc.map.all_walls(), tuple(boxes))
        circles = np.array([(p[0], p[1], 0.105) for p in poses])
        frames = []
        for i, p in enumerate(poses):
            laser, cam = scan(*p, segs, np.delete(circles, i, axis=0), rig, laser_noise_m=0.01,
                              camera_noise_m=0.01, rng=rng)  # fmt: skip
            laser = laser.astype(np.float32).astype(np.float64)  # the wire carries float32
            cam = cam.astype(np.float32).astype(np.float64) if tick % 7 != 3 else None
            ox, oy, oyaw = (np.array(p) + rng.normal(0.0, 0.01, 3)).tolist()  # odometry, not truth
            frames.append(RobotFrame(f"r{i}", ox, oy, oyaw, laser, cam))
        inst, dets = observe(inst, frames, tick, sm, detect_params=dparams)
        out.append((dets, [LaserView(f.x_m, f.y_m, f.yaw_rad, f.laser_m) for f in frames]))
    return out


_DET_FLOATS = ("cx_m", "cy_m", "w_m", "h_m", "range_m")


def freeze_twin_inputs() -> None:
    arrays: dict[str, np.ndarray] = {}
    for name in GOLDEN_RUNS:
        ticks = _scenario_inputs(name)
        arrays[f"{name}|ticks"] = np.array(len(ticks))
        for t, (dets, views) in enumerate(ticks):
            key = f"{name}|{t}"
            arrays[f"{key}|det_f"] = np.array([[getattr(d, f) for f in _DET_FLOATS] for d in dets]).reshape(
                -1, 5
            )
            arrays[f"{key}|det_i"] = np.array(
                [[d.n_points, d.partial] for d in dets], dtype=np.int64
            ).reshape(-1, 2)
            arrays[f"{key}|det_s"] = np.array([[d.source, d.method] for d in dets], dtype=np.str_).reshape(
                -1, 2
            )
            arrays[f"{key}|view_pose"] = np.array([[v.x_m, v.y_m, v.yaw_rad] for v in views]).reshape(-1, 3)
            arrays.update(
                pack_ranges(f"{key}|view_laser", np.array([v.ranges_m for v in views]).reshape(-1, 360))
            )
    save_arrays(TWIN_INPUTS_PATH, arrays)


def frozen_twin_inputs(name: str, z: dict[str, np.ndarray]) -> list[TickInput]:
    out = []
    for t in range(int(z[f"{name}|ticks"])):
        key = f"{name}|{t}"
        dets = [
            Detection(*f.tolist()[:4], s[0], s[1], f[4].item(), int(i[0]), partial=bool(i[1]))
            for f, i, s in zip(z[f"{key}|det_f"], z[f"{key}|det_i"], z[f"{key}|det_s"].tolist(), strict=True)
        ]
        laser = unpack_ranges(z, f"{key}|view_laser")
        views = [LaserView(*p.tolist(), laser[j]) for j, p in enumerate(z[f"{key}|view_pose"])]
        out.append((dets, views))
    return out


def _replay(ticks: list[TickInput], params: TrackerParams | None = None) -> list[tuple[str, object]]:
    """`update` and the triggers over the inputs; one labelled output per tick."""
    inst = prev = TwinInstance()
    triggers = _triggers()
    out = []
    for tick, (dets, views) in enumerate(ticks):
        prev, inst = inst, update(inst, dets, tick, views=views, params=params)
        out.append((f"t{tick}", _step_outputs(triggers, inst, prev)))
    return out


def _synthetic_inputs(seed: int) -> list[TickInput]:
    """Random detections around 12 boxes (noise, partial boxes, ghosts, boxes that vanish) and
    random laser views, some along the axes (yaw 0 and pi/2: rays where the slab test divides by 0)."""
    rng = stream(seed, "twin-golden", "synthetic")
    truth = rng.uniform([-4.0, -4.0, 0.2, 0.2], [4.0, 4.0, 1.2, 1.2], (12, 4))
    out: list[TickInput] = []
    for tick in range(160):
        if tick % 40 == 20:
            truth[int(rng.integers(12)), :2] += rng.normal(0.0, 0.3, 2)  # a move
        alive = np.ones(12, dtype=bool)
        alive[int(rng.integers(12))] = tick < 80  # one box gone in the second half
        dets = []
        for j in np.flatnonzero(alive & (rng.uniform(size=12) < 0.6)):
            for _ in range(int(rng.integers(1, 4))):  # seen by several robots or sensors
                cx, cy, w, h = (truth[j] + rng.normal(0.0, [0.03, 0.03, 0.05, 0.05])).tolist()
                partial = bool(rng.uniform() < 0.15)
                dets.append(Detection(cx, cy, abs(w), abs(h), "camera" if partial else "laser", "improved",
                                      1.0, 10, partial=partial))  # fmt: skip
        for _ in range(int(rng.integers(0, 3))):  # ghosts, sometimes in pairs
            cx, cy = rng.uniform(-5.0, 5.0, 2).tolist()
            dets.append(Detection(cx, cy, 0.3, 0.3, "laser", "paper", 1.0, 5))
            if rng.uniform() < 0.5:
                dets.append(Detection(cx + 0.1, cy, 0.3, 0.3, "laser", "paper", 1.0, 5))
        views = []
        for v in range(int(rng.integers(0, 4))):
            x, y = rng.uniform(-5.0, 5.0, 2).tolist()
            yaw = (0.0, math.pi / 2, float(rng.uniform(-math.pi, math.pi)))[v % 3]
            ranges = np.where(rng.uniform(size=360) < 0.5, 3.5, rng.uniform(0.05, 3.5, 360))
            views.append(LaserView(x, y, yaw, ranges))
        out.append((dets, views))
    return out


def golden_runs() -> dict[str, tuple[Flat, str, str]]:
    """case -> (portable outputs, bit-exact digest, exact text)."""
    z = load_arrays(TWIN_INPUTS_PATH)
    runs = {name: _replay(frozen_twin_inputs(name, z)) for name in GOLDEN_RUNS}
    runs["synthetic/default"] = _replay(_synthetic_inputs(1), TrackerParams())
    runs["synthetic/tuned"] = _replay(
        _synthetic_inputs(2), TrackerParams(gain=0.3, min_pass_rays=1, pass_margin_m=0.0)
    )
    out = {}
    for name, labelled in runs.items():
        text = "\n".join(f"{k}={exact_text(v)}" for k, v in labelled)
        out[name] = (flatten_many(labelled), digest(text), text)
    return out


@pytest.fixture(scope="module")
def twin_now() -> dict[str, tuple[Flat, str, str]]:
    return golden_runs()


def test_twin_and_trigger_outputs_match_the_golden_record(twin_now):
    TWIN_GOLDEN.assert_matches(
        {k: f for k, (f, _, _) in twin_now.items()},
        TWIN_TOLERANCES,
        "the twin instance or the trigger changed (re-record only at a known good commit, see above)",
    )
    text = "\n".join(line for f, _, _ in twin_now.values() for line in f.lines)
    # the record exercises events of every kind
    assert "TriggerEvent(" in text and "'vanished'" in text and "'appeared'" in text


@pytest.mark.bitexact
def test_twin_and_trigger_outputs_bit_identical(twin_now):
    problems = TWIN_GOLDEN.check_exact({k: d for k, (_, d, _) in twin_now.items()})
    assert not problems, problems[0]


def test_free_space_evidence_matches_the_full_slab_test():
    """The cut by distance and the early exit against every track in every view, on random
    scenes beyond the seeded runs: far and near tracks, thin and zero cores, axis-aligned rays,
    long ranges, NaN ranges."""
    rng = np.random.default_rng(11)
    for trial in range(300):
        n = int(rng.integers(1, 30))
        tracks = [
            replace(TrackedObstacle("T", 0.0, 0.0, 0.0, 0.0, 0.5, 0, 0, 1, "laser"),
                    cx_m=float(x), cy_m=float(y), w_m=float(w), h_m=float(h))
            for x, y, w, h in rng.uniform([-8, -8, 0.0, 0.0], [8, 8, 1.5, 1.5], (n, 4))
        ]  # fmt: skip
        views = []
        for v in range(int(rng.integers(1, 5))):
            yaw = (0.0, math.pi / 2, -math.pi, float(rng.uniform(-4, 4)))[v % 4]
            ranges = rng.uniform(0.0, (3.5, 12.0)[trial % 2], 360)
            if trial % 17 == 0:
                ranges[int(rng.integers(360))] = np.nan
            views.append(LaserView(*rng.uniform(-6, 6, 2).tolist(), yaw, ranges))
        params = TrackerParams(
            min_pass_rays=int(rng.integers(1, 4)), pass_margin_m=float(rng.choice([0.0, 0.1]))
        )
        candidates = sorted(rng.choice(n, int(rng.integers(0, n + 1)), replace=False).tolist())
        full = [_pass_through_counts(tracks, v, params) for v in views]
        want = {i for i in candidates if any(c[i] >= params.min_pass_rays for c in full)}
        assert _free_space_evidence(tracks, candidates, views, params) == want


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="record, check or dump the twin golden record")
    p.add_argument("--record", "--write", action="store_true", help=f"re-record {TWIN_GOLDEN.json_path.name}")
    p.add_argument("--new-inputs", action="store_true", help="rebuild the frozen inputs via sensors + detect")
    p.add_argument("--dump", type=Path, help="write every case's exact text to this file")
    args = p.parse_args(argv)
    if args.new_inputs:
        freeze_twin_inputs()
        print(f"froze the inputs in {TWIN_INPUTS_PATH}")
    now = golden_runs()
    if args.dump:
        args.dump.write_text("\n".join(f"== {k}\n{t}" for k, (_, _, t) in now.items()), encoding="utf-8")
    return TWIN_GOLDEN.record_or_check(
        {k: f for k, (f, _, _) in now.items()},
        {k: d for k, (_, d, _) in now.items()},
        TWIN_TOLERANCES,
        args.record,
    )


if __name__ == "__main__":
    sys.exit(main())
