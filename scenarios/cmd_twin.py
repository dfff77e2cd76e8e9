"""`darwin twin detect --scenario F --input FRAME.json [--method paper|improved] [--json]`.

Module 1 (Sec. 4.1) on one recorded frame, without processes. FRAME.json holds
{"pose": {"x": m, "y": m, "yaw": rad}, "laser": [360 ranges, ray k at yaw + k degrees CCW],
 "camera": [W z-depths, left to right]} ("camera" optional). The static map comes from the scenario's
walls; its obstacles are NOT used (the twin learns only from sensors), except that their most common
footprint is the improved method's size prior (`twin.detect.params_for`). Prints the obstacles found
beyond the static map: [{"cx", "cy", "d1", "d2", "source"}] with d1 along x and d2 along y.

Bad input (missing file, bad JSON, wrong lengths, non-finite, negative or beyond-cap values, unknown
scenario) prints one line on stderr naming the cause and exits 2. Laser values run 0.12-3.5 m (3.5 =
no hit; 0, a real LDS-01's "no return", is also no hit), camera values 0-100 m (100 = no hit, 0 = no
data), as `twin.sensors` produces them.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from twin.detect import METHODS, Detection, DetectParams, StaticMap, detect_frame, params_for, walls_array
from twin.scenario import ScenarioError, load_scenario
from twin.sensors import CAMERA_MAX_M, LASER_MAX_M, LASER_RAYS

_MAX_COLUMNS = 8192  # RobotModel.camera_columns upper bound


class FrameError(ValueError):
    """FRAME.json is unusable; the message names the cause."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, not usage + line
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(2)


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FrameError(f"{where}: expected a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise FrameError(f"{where}: {value!r} is not finite")
    return float(value)


def _row(
    value: Any, where: str, length: int | None, lo: int = 1, hi: int = 1 << 20, cap: float = math.inf
) -> np.ndarray:
    if not isinstance(value, list):
        raise FrameError(f"{where}: expected a list of numbers, got {type(value).__name__}")
    if length is not None and len(value) != length:
        raise FrameError(f"{where}: {len(value)} values; expected {length}")
    if not lo <= len(value) <= hi:
        raise FrameError(f"{where}: {len(value)} values; expected {lo} to {hi}")
    out = np.array([_number(v, f"{where}[{i}]") for i, v in enumerate(value)], dtype=np.float64)
    bad = np.flatnonzero(out < 0.0)
    if bad.shape[0]:
        raise FrameError(f"{where}[{int(bad[0])}]: negative range {float(out[bad[0]])!r}")
    bad = np.flatnonzero(out > cap + 1e-6)
    if bad.shape[0]:
        raise FrameError(
            f"{where}[{int(bad[0])}]: {float(out[bad[0]])!r} m beyond the sensor's {cap} m cap (no hit = {cap}; units?)"
        )
    return out


def parse_frame(doc: Any) -> tuple[float, float, float, np.ndarray, np.ndarray | None]:
    """Validate a decoded FRAME.json -> (x_m, y_m, yaw_rad, laser (360,), camera (W,) or None)."""
    if not isinstance(doc, dict):
        raise FrameError(f"frame: expected a JSON object, got {type(doc).__name__}")
    unknown = sorted(set(doc) - {"pose", "laser", "camera"})
    if unknown:
        raise FrameError(f"frame: unknown key {unknown[0]!r}; allowed: pose, laser, camera")
    if "pose" not in doc:
        raise FrameError("frame: missing 'pose'")
    if "laser" not in doc:
        raise FrameError("frame: missing 'laser'")
    pose = doc["pose"]
    if not isinstance(pose, dict):
        raise FrameError(f"pose: expected an object with x, y, yaw, got {type(pose).__name__}")
    for key in ("x", "y", "yaw"):
        if key not in pose:
            raise FrameError(f"pose: missing {key!r}")
    x, y, yaw = (_number(pose[k], f"pose.{k}") for k in ("x", "y", "yaw"))
    laser = _row(doc["laser"], "laser", LASER_RAYS, cap=LASER_MAX_M)
    camera = None
    if doc.get("camera") is not None:
        camera = _row(doc["camera"], "camera", None, 8, _MAX_COLUMNS, cap=CAMERA_MAX_M)
    return x, y, yaw, laser, camera


def detect_file(
    scenario: str, frame_path: str | Path, method: str = "improved", params: DetectParams | None = None
) -> list[Detection]:
    """Load the scenario's static map and one frame file and run Module 1 on it."""
    sc = load_scenario(scenario)
    path = Path(frame_path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FrameError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FrameError(f"{path}: cannot read: {exc}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FrameError(f"{path}: not valid JSON: {exc}") from None
    except RecursionError:
        raise FrameError(f"{path}: JSON nested too deeply (a frame is an object of flat lists)") from None
    try:
        x, y, yaw, laser, camera = parse_frame(doc)
    except FrameError as exc:
        raise FrameError(f"{path}: {exc}") from None
    walls = StaticMap(walls_array(sc.map.all_walls()))
    p = params if params is not None else params_for(sc)  # the scenario's shelf size as the prior
    return detect_frame(x, y, yaw, laser, camera, walls, method=method, params=p)  # type: ignore[arg-type]


def main(argv: list[str]) -> int:
    parser = _Parser(prog="darwin twin", description="Module 1 detection on one frame, without processes")
    sub = parser.add_subparsers(dest="action", required=True, parser_class=_Parser)
    det = sub.add_parser("detect", help="obstacles in one laser (+ camera) frame")
    det.add_argument("--scenario", required=True, help="scenario file or shipped name (s1..s4)")
    det.add_argument("--input", required=True, help="FRAME.json: pose, laser[360], camera[W] (optional)")
    det.add_argument("--method", choices=METHODS, default="improved", help="default: improved")
    det.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    try:
        found = detect_file(args.scenario, args.input, args.method)
    except ScenarioError as exc:
        print(f"darwin twin detect: {exc.problems[0] if exc.problems else exc}", file=sys.stderr)
        return 2
    except FrameError as exc:
        print(f"darwin twin detect: {exc}", file=sys.stderr)
        return 2
    rows = [d.as_dict() for d in found]
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"{'cx':>8} {'cy':>8} {'d1':>7} {'d2':>7}  source")
        for r in rows:
            print(f"{r['cx']:8.3f} {r['cy']:8.3f} {r['d1']:7.3f} {r['d2']:7.3f}  {r['source']}")
        print(f"{len(rows)} obstacle(s), method {args.method}")
    return 0
