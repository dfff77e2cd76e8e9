"""Module 1's outputs, bit for bit: a golden record of twin.detect on a few hundred seeded frames.

Speed work on twin/detect.py must not move a single bit (issue 5): the trigger's tolerance was
calibrated on exact outputs. This file builds seeded frames in S1-S4 and the warehouse (noisy and
clean, float32 as the wire carries them and float64, other robots in view, one-face views, empty,
zero-reading and camera-less frames, a narrow camera, explicit column angles), runs every public
entry (detect_frame as the edge calls it with `params_for(scenario)`, both methods, each sensor
alone, the clusters) and compares a SHA-256 of each case's outputs, every float as float.hex and
its Python type, with the digests in tests/detect_golden.json.

Each case also records a digest of its inputs, so a change of twin.sensors (which builds the
frames) is told apart from a change of twin.detect. Regenerate only at a commit whose detection is
known good:

    .venv/bin/python tests/test_detect_golden.py --write [--dump /tmp/golden.txt]

`--dump` writes every case's canonical text, to diff two versions line by line.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from twin import detect  # noqa: E402
from twin.detect import (  # noqa: E402
    Detection,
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

GOLDEN_PATH = Path(__file__).resolve().parent / "detect_golden.json"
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


def _num(v: object) -> str:
    """A value exactly, with its type: a float as float.hex (np.float64 would show as such)."""
    if isinstance(v, bool | np.bool_):
        return f"{type(v).__name__}:{bool(v)}"
    if isinstance(v, float):  # includes np.float64, whose type name differs
        return f"{type(v).__name__}:{float(v).hex()}"
    return f"{type(v).__name__}:{v}"


def _det_text(d: Detection) -> str:
    fields = (d.cx_m, d.cy_m, d.w_m, d.h_m, d.range_m, d.n_points, d.partial)
    return f"{d.source}/{d.method}(" + ",".join(_num(v) for v in fields) + ")"


def _arr_text(a: np.ndarray) -> str:
    return f"{a.dtype.str}{a.shape}:{hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]}"


def _cluster_text(c) -> str:
    fields = (c.edge_lo_rad, c.edge_hi_rad, c.lo_nohit, c.hi_nohit, c.max_range_m)
    return f"cl({_arr_text(c.points)},{_arr_text(c.index)}," + ",".join(_num(v) for v in fields) + ")"


def case_text(case: Case, walls: StaticMap, params: DetectParams) -> str:
    """Every output of twin.detect on the case, canonical and exact."""
    pose = (case.x_m, case.y_m, case.yaw_rad)
    kw = {"exclude_circles": case.circles}
    parts = []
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
        parts.append(f"frame.{method}=[" + ";".join(_det_text(d) for d in fused) + "]")
        lsr = detect_laser(*pose, case.laser_m, walls, method=method, params=params, **kw)
        parts.append(f"laser.{method}=[" + ";".join(_det_text(d) for d in lsr) + "]")
        if case.camera_m is not None:
            cam = detect_camera(
                *pose, case.camera_m, walls, method=method, params=params, angles_rad=case.angles_rad, **kw
            )
            parts.append(f"camera.{method}=[" + ";".join(_det_text(d) for d in cam) + "]")
    # The default parameters (S1-S4's shelf prior) too, and the clusters behind the boxes.
    dflt = detect_frame(*pose, case.laser_m, case.camera_m, walls, angles_rad=case.angles_rad, **kw)
    parts.append("frame.default=[" + ";".join(_det_text(d) for d in dflt) + "]")
    lc = laser_objects(*pose, case.laser_m, walls, params, case.circles)
    parts.append("laser.clusters=[" + ";".join(_cluster_text(c) for c in lc) + "]")
    if case.camera_m is not None:
        cc = camera_objects(*pose, case.camera_m, walls, params, case.circles, case.angles_rad)
        parts.append("camera.clusters=[" + ";".join(_cluster_text(c) for c in cc) + "]")
    return "\n  ".join(parts)


def input_digest(case: Case) -> str:
    h = hashlib.sha256()
    h.update(np.array([case.x_m, case.y_m, case.yaw_rad]).tobytes())
    for a in (case.laser_m, case.camera_m, case.circles, case.angles_rad):
        h.update(b"none" if a is None else np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:24]


def compute() -> dict[str, tuple[str, str, str]]:
    """case name -> (input digest, output digest, output text)."""
    maps: dict[str, tuple[StaticMap, DetectParams]] = {}
    out = {}
    for case in all_cases():
        if case.scenario not in maps:
            sc = load_scenario(case.scenario)
            maps[case.scenario] = (StaticMap(walls_array(sc.map.all_walls())), params_for(sc))
        walls, params = maps[case.scenario]
        text = case_text(case, walls, params)
        out[case.name] = (input_digest(case), hashlib.sha256(text.encode()).hexdigest()[:24], text)
    return out


@pytest.fixture(scope="module")
def now() -> dict[str, tuple[str, str, str]]:
    return compute()  # a few seconds: computed once for both tests


def test_detect_outputs_bit_identical(now):
    golden = json.loads(GOLDEN_PATH.read_text(encoding="utf-8"))["cases"]
    assert sorted(now) == sorted(golden), "the set of golden cases changed: regenerate (see the docstring)"
    moved_inputs = [k for k, (inp, _, _) in now.items() if inp != golden[k][0]]
    assert not moved_inputs, (
        f"{len(moved_inputs)} cases have new inputs (twin.sensors or the scenarios changed, e.g. "
        f"{moved_inputs[:3]}): regenerate at a commit whose twin.detect is known good (see the docstring)"
    )
    moved = [k for k, (_, out, _) in now.items() if out != golden[k][1]]
    assert not moved, f"twin.detect outputs changed in {len(moved)} of {len(now)} cases, e.g. {moved[:5]}"


def test_golden_covers_the_hard_cases(now):
    # The record is only as good as what it exercises: objects, partial boxes, several per frame.
    text = "\n".join(t for _, _, t in now.values())
    assert text.count("laser/improved(") > 300 and text.count("camera/improved(") > 300
    assert "bool:True)" in text  # partial boxes
    assert "frame.improved=[]" in text  # empty frames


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
    ap = argparse.ArgumentParser(description="write or dump the golden record of twin.detect")
    ap.add_argument("--write", action="store_true", help=f"overwrite {GOLDEN_PATH.name}")
    ap.add_argument("--dump", default=None, help="write every case's canonical text to this file")
    args = ap.parse_args(argv)
    now = compute()
    if args.dump:
        Path(args.dump).write_text("".join(f"{k}\n  {t}\n" for k, (_, _, t) in now.items()), encoding="utf-8")
    if args.write:
        doc = {"cases": {k: [inp, out] for k, (inp, out, _) in now.items()}}
        GOLDEN_PATH.write_text(json.dumps(doc, indent=0, sort_keys=True) + "\n", encoding="utf-8")
        print(f"wrote {len(now)} cases to {GOLDEN_PATH}")
    elif GOLDEN_PATH.exists():
        golden = json.loads(GOLDEN_PATH.read_text(encoding="utf-8"))["cases"]
        moved = [k for k, (_, out, _) in now.items() if golden.get(k, [None, None])[1] != out]
        print(f"{len(now)} cases, {len(moved)} differ from the golden record: {moved[:10]}")
        return 1 if moved else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
