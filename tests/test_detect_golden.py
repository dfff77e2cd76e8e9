"""Module 1's outputs on a few hundred frozen frames: a portable golden record of twin.detect.

Speed work on twin/detect/ must not move its outputs: the trigger's tolerance was
calibrated on them. The frames were built once with twin.sensors in S1-S4 and the warehouse (noisy
and clean, float32 as the wire carries them and float64, other robots in view, one-face views,
empty, zero-reading and camera-less frames, a narrow camera, explicit column angles) and are frozen
in tests/data/detect_golden_inputs.npz (ranges in whole mm), so a change of twin.sensors, or a CPU whose `sin` rounds
otherwise, leaves twin.detect's inputs alone. Every public entry runs on them (detect_frame as the
edge calls it with `params_for(scenario)`, both methods, each sensor alone, the clusters); the
discrete outputs (box counts, sources, methods, point counts, partial flags, cluster index arrays)
must match exactly and the floats within TOLERANCES (tests/golden.py). The record,
tests/detect_golden.json with tests/data/detect_golden_outputs.npz, names the numpy / torch versions
and CPU features it was made with. A bit-exact digest of every float (float.hex) is checked only by
`pytest -m bitexact`, for speed work on one machine.

Re-record the outputs (only at a commit whose detection is known good) from the frozen inputs:

    python -m tests.test_detect_golden --record [--new-inputs] [--dump /tmp/golden.txt]

`--new-inputs` rebuilds the frames through twin.sensors first (new cases); `--dump` writes every
case's exact text, to diff two versions line by line.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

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
from twin import detect  # noqa: E402
from twin.detect import (  # noqa: E402
    DetectParams,
    StaticMap,
    camera_objects,
    detect_camera,
    detect_frame,
    detect_laser,
    laser_objects,
    params_for,
    walls_array,
)
from twin.geometry import scene_segments  # noqa: E402
from twin.scenario import Scenario, load_scenario  # noqa: E402
from twin.seeds import stream  # noqa: E402
from twin.sensors import CAMERA_MAX_M, LASER_MAX_M, PreparedSegments, SensorRig, scan  # noqa: E402

SCENARIOS = ("s1", "s2", "s3", "s4", "warehouse")
RANDOM_FRAMES = {"s1": 30, "s2": 60, "s3": 45, "s4": 45, "warehouse": 70}
ROBOT_RADIUS_M = 0.105


@dataclass(frozen=True)
class Case:
    name: str
    scenario: str
    x_m: float
    y_m: float
    yaw_rad: float
    laser_m: np.ndarray
    camera_m: np.ndarray | None
    circles: np.ndarray | None
    angles_rad: np.ndarray | None = None


def _free(sc: Scenario, x_m: float, y_m: float, margin_m: float) -> bool:
    """Outside every obstacle (plus margin) and inside the map (minus margin)."""
    if not sc.map.contains(x_m, y_m, margin_m):
        return False
    for b in sc.obstacles:
        if abs(x_m - b.cx_m) < b.w_m / 2 + margin_m and abs(y_m - b.cy_m) < b.h_m / 2 + margin_m:
            return False
    return True


def _free_point(sc: Scenario, rng: np.random.Generator, near: tuple[float, float] | None = None):
    for _ in range(1000):
        if near is None:
            x = rng.uniform(sc.map.x_min_m, sc.map.x_max_m)
            y = rng.uniform(sc.map.y_min_m, sc.map.y_max_m)
        else:
            x, y = near[0] + rng.uniform(-1.5, 1.5), near[1] + rng.uniform(-1.5, 1.5)
        if _free(sc, x, y, 0.15):
            return float(x), float(y)
    raise RuntimeError(f"no free point in {sc.name}")


def _frame(sc, segs, rig, pose, circles, laser_noise_m, camera_noise_m, rng, wire_f32):
    laser, camera = scan(
        *pose, segs, circles, rig, laser_noise_m=laser_noise_m, camera_noise_m=camera_noise_m, rng=rng
    )
    if wire_f32:  # the edge decodes '<f4' and casts to float64
        laser = laser.astype(np.float32).astype(np.float64)
        camera = camera.astype(np.float32).astype(np.float64)
    return laser, camera


def _cases_of(name: str) -> Iterator[Case]:
    sc = load_scenario(name)
    segs = PreparedSegments(scene_segments(sc.map.all_walls(), sc.obstacles))
    rig = SensorRig(sc.robot_model.camera_columns)
    rng = stream(5, "detect-golden", name)
    for i in range(RANDOM_FRAMES[name]):
        if name == "warehouse" and i % 2 == 0:  # near a rack, so that the laser sees it
            b = sc.obstacles[int(rng.integers(len(sc.obstacles)))]
            x, y = _free_point(sc, rng, (b.cx_m + rng.uniform(-2.0, 2.0), b.cy_m + rng.uniform(-3.0, 3.0)))
        else:
            x, y = _free_point(sc, rng)
        yaw = float(rng.uniform(-math.pi, math.pi))
        n_others = int(rng.integers(0, 3))
        others = [_free_point(sc, rng, (x, y)) for _ in range(n_others)]
        others = [o for o in others if math.hypot(o[0] - x, o[1] - y) > 2.5 * ROBOT_RADIUS_M]
        circles = np.array([(ox, oy, ROBOT_RADIUS_M) for ox, oy in others]).reshape(-1, 3) if others else None
        laser_noise = (0.0, 0.01, 0.01, 0.03)[i % 4]
        camera_noise = (0.0, 0.01, 0.03)[i % 3]
        laser, camera = _frame(
            sc, segs, rig, (x, y, yaw), circles, laser_noise, camera_noise, rng, i % 5 != 0
        )
        # The edge detects from the odometry pose, a little off the true one.
        dx, dy, dyaw = (rng.normal(0.0, 0.01, 3) * (i % 3 != 0)).tolist()
        yield Case(f"{name}/random{i}", name, x + dx, y + dy, yaw + dyaw, laser, camera, circles)
    # One-face and square-on views: the robot faces each obstacle's faces from 0.4-2.5 m.
    for j, b in enumerate(sc.obstacles[:6]):
        for k, (ux, uy) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1))):
            dist = 0.4 + 0.7 * ((j + k) % 4)
            x = b.cx_m + ux * (b.w_m / 2 + dist) + 0.1 * uy * (k - 1.5)
            y = b.cy_m + uy * (b.h_m / 2 + dist) + 0.1 * ux * (k - 1.5)
            if not _free(sc, x, y, 0.15):
                continue
            yaw = math.atan2(b.cy_m - y, b.cx_m - x) + 0.2 * (k - 1.5)
            laser, camera = _frame(sc, segs, rig, (x, y, yaw), None, 0.01, 0.01, rng, True)
            yield Case(f"{name}/face{j}.{k}", name, x, y, yaw, laser, camera, None)
    # The robot at the scenario start: laser only, then with explicit column angles.
    r0 = sc.robots[0].start
    laser, camera = _frame(sc, segs, rig, (r0.x_m, r0.y_m, r0.yaw_rad), None, 0.01, 0.0, rng, True)
    yield Case(f"{name}/start-laser-only", name, r0.x_m, r0.y_m, r0.yaw_rad, laser, None, None)
    yield Case(
        f"{name}/start-angles", name, r0.x_m, r0.y_m, r0.yaw_rad, laser, camera, None, rig.column_angles()
    )


def _special_cases() -> Iterator[Case]:
    sc = load_scenario("s2")
    segs = PreparedSegments(scene_segments(sc.map.all_walls(), sc.obstacles))
    rig = SensorRig(sc.robot_model.camera_columns)
    rng = stream(5, "detect-golden", "special")
    empty_l, empty_c = np.full(360, LASER_MAX_M), np.full(rig.columns, CAMERA_MAX_M)
    yield Case("special/empty", "s2", 0.0, 0.0, 0.0, empty_l, empty_c, None)
    yield Case("special/empty-laser-only", "s2", 0.0, 0.0, 0.0, empty_l, None, None)
    # The paper's one-visible-face case (Sec. 5.3): D's west face from (0.75, -1.25).
    for noise in (0.0, 0.01, 0.03):
        laser, camera = _frame(sc, segs, rig, (0.75, -1.25, 0.0), None, noise, noise, rng, True)
        yield Case(f"special/one-face-D-{noise}", "s2", 0.75, -1.25, 0.0, laser, camera, None)
        # LDS-01 "no return" zeros and RealSense "no data" zeros sprinkled in.
        lz, cz = laser.copy(), camera.copy()
        lz[rng.choice(360, 40, replace=False)] = 0.0
        cz[rng.choice(rig.columns, 300, replace=False)] = 0.0
        yield Case(f"special/zeros-{noise}", "s2", 0.75, -1.25, 0.0, lz, cz, None)
    # An object across ray 0 (the scan's wrap), looking straight at shelf C from the west.
    laser, camera = _frame(sc, segs, rig, (0.6, 1.0, 0.0), None, 0.01, 0.01, rng, True)
    yield Case("special/wrap-C", "s2", 0.6, 1.0, 0.0, laser, camera, None)
    # A robot right beside the observer, and several in view.
    circles = np.array([[0.3, 0.1, ROBOT_RADIUS_M], [-0.4, -0.5, ROBOT_RADIUS_M], [0.9, 0.6, ROBOT_RADIUS_M]])
    laser, camera = _frame(sc, segs, rig, (0.0, 0.0, 0.3), circles, 0.01, 0.01, rng, True)
    yield Case("special/robots", "s2", 0.0, 0.0, 0.3, laser, camera, circles)
    # A narrow camera (64 columns): the small-array paths.
    narrow = SensorRig(64)
    for k, pose in enumerate(((0.0, 0.0, 0.0), (0.75, -1.25, 0.0), (-0.3, 0.2, 2.6))):
        laser, camera = _frame(sc, segs, narrow, pose, None, 0.01, 0.01, rng, True)
        yield Case(f"special/narrow{k}", "s2", *pose, laser, camera, None)


def all_cases() -> list[Case]:
    out = [c for name in SCENARIOS for c in _cases_of(name)]
    out.extend(_special_cases())
    return out


INPUTS_PATH = DATA_DIR / "detect_golden_inputs.npz"
GOLDEN = Golden("detect_golden")

# Inputs are frozen, so what moves between CPUs is only twin.detect's own arithmetic: numpy's
# sin / cos / arctan2 / hypot kernels (AVX-512, AVX2 and x86-64-v2 differ by up to a few ulps) and
# reductions whose order the SIMD width sets, on coordinates of at most ~60 m (ulp 7e-15 m).
# Boxes are min / max / means of such points, so their error stays a few ulps of the coordinate;
# 1e-9 m is 10^5 of those and a million times below the 1 mm that any threshold in twin.detect
# (gaps, merge distances, priors) could care about. Measured AVX2 vs x86-64-v2: see
# docs/notes/2026-12-22-portability.md.
_LENGTH = Tol(1e-9, "metres from sin/cos/hypot of frozen ranges: a few ulps of <= 60 m, far below 1 mm")
TOLERANCES = {
    "cx_m": _LENGTH,
    "cy_m": _LENGTH,
    "w_m": _LENGTH,
    "h_m": _LENGTH,
    "range_m": _LENGTH,
    "max_range_m": _LENGTH,
    # min / max / mean of up to 1920 points: the mean sums n values, so n ulps at most (~1e-11 m)
    "points_m": _LENGTH,
    # edge directions are arctan2 of the same points: a few ulps of pi (4e-16), bound far below
    # the 1 mrad (a tenth of a camera column) at which a silhouette test could flip
    "edge_lo_rad": Tol(1e-12, "arctan2 of frozen points: a few ulps of pi, far below a camera column"),
    "edge_hi_rad": Tol(1e-12, "arctan2 of frozen points: a few ulps of pi, far below a camera column"),
}


def freeze_inputs(cases: list[Case]) -> None:
    arrays: dict[str, np.ndarray] = {"names": np.array([c.name for c in cases], dtype=np.str_)}
    for c in cases:
        arrays[f"{c.name}|scenario"] = np.array(c.scenario)
        arrays[f"{c.name}|pose"] = np.array([c.x_m, c.y_m, c.yaw_rad])
        for key in ("laser_m", "camera_m"):
            if getattr(c, key) is not None:
                arrays.update(pack_ranges(f"{c.name}|{key}", getattr(c, key)))
        for key in ("circles", "angles_rad"):  # few values: kept exactly
            if getattr(c, key) is not None:
                arrays[f"{c.name}|{key}"] = np.asarray(getattr(c, key), dtype=np.float64)
    save_arrays(INPUTS_PATH, arrays)


def frozen_cases() -> list[Case]:
    """The frames the record was made on, as float64 arrays (ranges in whole mm, see pack_ranges)."""
    z = load_arrays(INPUTS_PATH)
    out = []
    for name in z["names"].tolist():
        x, y, yaw = z[f"{name}|pose"].tolist()
        laser, camera = unpack_ranges(z, f"{name}|laser_m"), unpack_ranges(z, f"{name}|camera_m")
        circles, angles = (z.get(f"{name}|{k}") for k in ("circles", "angles_rad"))
        out.append(Case(name, str(z[f"{name}|scenario"]), x, y, yaw, laser, camera, circles, angles))
    return out


def _cluster(c) -> dict:
    """A cluster with its points summarised (bounds and mean per axis): the boxes come from these."""
    pts = np.asarray(c.points, dtype=np.float64).reshape(-1, 2)
    summary = np.concatenate([pts.min(0), pts.max(0), pts.mean(0)]) if len(pts) else np.zeros(0)
    return {
        "n": len(pts),
        "index": np.asarray(c.index),
        "points_m": summary,
        "edge_lo_rad": c.edge_lo_rad,
        "edge_hi_rad": c.edge_hi_rad,
        "lo_nohit": c.lo_nohit,
        "hi_nohit": c.hi_nohit,
        "max_range_m": c.max_range_m,
    }


def case_outputs(case: Case, walls: StaticMap, params: DetectParams) -> list[tuple[str, object]]:
    """Every output of twin.detect on the case, labelled."""
    pose = (case.x_m, case.y_m, case.yaw_rad)
    kw = {"exclude_circles": case.circles}
    out: list[tuple[str, object]] = []
    for method in ("improved", "paper"):
        fused = detect_frame(
            *pose,
            case.laser_m,
            case.camera_m,
            walls,
            method=method,
            params=params,
            angles_rad=case.angles_rad,
            **kw,
        )
        out.append((f"frame.{method}", fused))
        out.append(
            (f"laser.{method}", detect_laser(*pose, case.laser_m, walls, method=method, params=params, **kw))
        )
        if case.camera_m is not None:
            cam = detect_camera(
                *pose, case.camera_m, walls, method=method, params=params, angles_rad=case.angles_rad, **kw
            )
            out.append((f"camera.{method}", cam))
    # The default parameters (S1-S4's shelf prior) too, and the clusters behind the boxes.
    out.append(
        (
            "frame.default",
            detect_frame(*pose, case.laser_m, case.camera_m, walls, angles_rad=case.angles_rad, **kw),
        )
    )
    exact_clusters = []
    lc = laser_objects(*pose, case.laser_m, walls, params, case.circles)
    out.append(("laser.clusters", [_cluster(c) for c in lc]))
    exact_clusters.append(lc)
    if case.camera_m is not None:
        cc = camera_objects(*pose, case.camera_m, walls, params, case.circles, case.angles_rad)
        out.append(("camera.clusters", [_cluster(c) for c in cc]))
        exact_clusters.append(cc)
    # the bit-exact digest sees every point of every cluster, not only the summary
    out.append(("clusters.exact", [[(c.points, c.index) for c in cl] for cl in exact_clusters]))
    return out


def compute(cases: list[Case] | None = None) -> dict[str, tuple[Flat, str, str]]:
    """case name -> (portable outputs, bit-exact digest, exact text)."""
    maps: dict[str, tuple[StaticMap, DetectParams]] = {}
    out = {}
    for case in frozen_cases() if cases is None else cases:
        if case.scenario not in maps:
            sc = load_scenario(case.scenario)
            maps[case.scenario] = (StaticMap(walls_array(sc.map.all_walls())), params_for(sc))
        walls, params = maps[case.scenario]
        labelled = case_outputs(case, walls, params)
        text = "\n  ".join(f"{k}={exact_text(v)}" for k, v in labelled)
        portable = flatten_many([(k, v) for k, v in labelled if k != "clusters.exact"])
        out[case.name] = (portable, digest(text), text)
    return out


@pytest.fixture(scope="module")
def now() -> dict[str, tuple[Flat, str, str]]:
    return compute()  # a few seconds: computed once for the tests below


def test_detect_outputs_match_the_golden_record(now):
    GOLDEN.assert_matches(
        {k: f for k, (f, _, _) in now.items()},
        TOLERANCES,
        "twin.detect outputs changed (re-record only at a known good commit: see the docstring)",
    )


@pytest.mark.bitexact
def test_detect_outputs_bit_identical(now):
    problems = GOLDEN.check_exact({k: d for k, (_, d, _) in now.items()})
    assert not problems, problems[0]


def test_golden_covers_the_hard_cases(now):
    # The record is only as good as what it exercises: objects, partial boxes, several per frame.
    lines = [line for f, _, _ in now.values() for line in f.lines]
    laser = [ln for ln in lines if ln.startswith("laser.improved:")]
    camera = [ln for ln in lines if ln.startswith("camera.improved:")]
    assert (
        sum(ln.count("Detection(") for ln in laser) > 300
        and sum(ln.count("Detection(") for ln in camera) > 300
    )
    assert any("partial= bool:True" in ln for ln in lines)  # partial boxes
    assert "frame.improved: list[0]( )" in lines  # empty frames


# ---------------------------------------------------------------------------------------------
# The shortcuts of the fast paths against the plain rules they replace, on random inputs beyond
# what the seeded frames reach (parameters where gap_min > gap_max, dense rows of tiny pieces).


def _reference_runs(xy: np.ndarray, idx: np.ndarray, ranges: np.ndarray, step_rad: float, p: DetectParams):
    """The adaptive-gap split, vectorised over every pair (the rule `_segment_runs` shortcuts)."""
    d = xy[:, 1:] - xy[:, :-1]
    jump2 = d[0] * d[0] + d[1] * d[1]
    gap = detect._gap_m(np.maximum(ranges[:-1], ranges[1:]), step_rad, p)
    cut = (np.flatnonzero(((idx[1:] - idx[:-1]) != 1) | (jump2 > gap * gap)) + 1).tolist()
    return [0, *cut], [*cut, xy.shape[1]]


@pytest.mark.parametrize(
    "params",
    [DetectParams(), DetectParams(gap_min_m=0.5, gap_max_m=0.3), DetectParams(gap_min_m=0.0, noise_m=0.0)],
)
def test_segment_runs_match_the_vectorised_rule(params):
    rng = np.random.default_rng(3)
    for trial in range(200):
        n = int(rng.integers(1, 80))
        idx = np.cumsum(rng.choice([1, 1, 1, 2, 5], n))
        ranges = rng.uniform(0.1, 12.0, n)
        xy = np.cumsum(rng.normal(0.0, (0.02, 0.1, 0.3)[trial % 3], (2, n)), axis=1)
        step = (detect._LASER_STEP_RAD, detect.CAMERA_FOV_RAD / 1920)[trial % 2]
        assert detect._segment_runs(xy, idx, ranges, step, params) == _reference_runs(
            xy, idx, ranges, step, params
        )


def _reference_merge(boxes, merge_m, line_tol_m, line_gap_m):
    """Every pair tested, unions in index order (what `_merge_boxes` prunes)."""
    parent = list(range(len(boxes)))

    def find(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            a, b = boxes[i], boxes[j]
            gx = max(a[0] - b[1], b[0] - a[1], 0.0)
            gy = max(a[2] - b[3], b[2] - a[3], 0.0)
            if math.hypot(gx, gy) < merge_m or (
                line_gap_m > 0.0
                and (
                    detect._continues(a, b, 0, line_tol_m, gy, line_gap_m)
                    or detect._continues(a, b, 2, line_tol_m, gx, line_gap_m)
                )
            ):
                parent[find(i)] = find(j)
    groups: dict[int, list[int]] = {}
    for i in range(len(boxes)):
        groups.setdefault(find(i), []).append(i)
    return list(groups.values())


def test_merge_boxes_matches_all_pairs():
    rng = np.random.default_rng(4)
    for trial in range(300):
        n = int(rng.integers(1, 60)) if trial % 4 else int(rng.integers(40, 400))  # both code paths
        # Pieces along a few lines (thin across them), points and larger boxes, as noisy rows give.
        x0 = rng.choice([0.0, 0.5, 3.0], n) + rng.normal(0.0, 0.02, n) + rng.uniform(0, 3.0, n) * (trial % 2)
        y0 = rng.uniform(-2.0, 2.0, n)
        w = rng.choice([0.0, 0.01, 0.05, 0.4], n)
        h = rng.choice([0.0, 0.02, 0.3], n)
        boxes = [
            (a, a + b, c, c + d)
            for a, b, c, d in zip(x0.tolist(), w.tolist(), y0.tolist(), h.tolist(), strict=True)
        ]
        merge_m, line_tol_m, line_gap_m = ((0.06, 0.06, 0.45), (0.3, 0.0, 0.0), (0.01, 0.2, 0.1))[trial % 3]
        got = detect._merge_boxes(boxes, merge_m, line_tol_m, line_gap_m)
        assert got == _reference_merge(boxes, merge_m, line_tol_m, line_gap_m), trial


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="record, check or dump the golden record of twin.detect")
    ap.add_argument("--record", "--write", action="store_true", help=f"re-record {GOLDEN.json_path.name}")
    ap.add_argument("--new-inputs", action="store_true", help="rebuild the frozen frames via twin.sensors")
    ap.add_argument("--dump", default=None, help="write every case's exact text to this file")
    args = ap.parse_args(argv)
    if args.new_inputs:
        freeze_inputs(all_cases())
        print(f"froze the inputs in {INPUTS_PATH}")
    now = compute()
    if args.dump:
        Path(args.dump).write_text("".join(f"{k}\n  {t}\n" for k, (_, _, t) in now.items()), encoding="utf-8")
    return GOLDEN.record_or_check(
        {k: f for k, (f, _, _) in now.items()},
        {k: d for k, (_, d, _) in now.items()},
        TOLERANCES,
        args.record,
    )


if __name__ == "__main__":
    sys.exit(main())
