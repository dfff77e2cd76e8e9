"""`darwin twin detect`: the library's answer on one frame file; bad input exits 2 naming the cause."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from scenarios.cmd_twin import main as twin_main
from tests.helpers import REPO
from twin.detect import StaticMap, detect_frame, walls_array
from twin.geometry import scene_segments
from twin.scenario import load_scenario
from twin.sensors import camera_depth, laser_scan

S2 = load_scenario("s2")
SEGMENTS = scene_segments(S2.map.all_walls(), S2.obstacles)
WALLS = StaticMap(walls_array(S2.map.all_walls()))


def write_frame(tmp_path, pose, camera=True, name="frame.json", **override):
    rng = np.random.default_rng(0)
    doc = {
        "pose": {"x": pose[0], "y": pose[1], "yaw": pose[2]},
        "laser": laser_scan(*pose, SEGMENTS, None, noise_m=0.01, rng=rng).tolist(),
    }
    if camera:
        doc["camera"] = camera_depth(*pose, SEGMENTS, None, columns=640).tolist()
    doc.update(override)
    path = tmp_path / name
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path, doc


def run_main(capsys, *argv):
    rc = twin_main(["detect", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("method", ["improved", "paper"])
def test_main_prints_what_the_library_returns(tmp_path, capsys, method):
    pose = (1.0, -0.2, -0.8)
    path, doc = write_frame(tmp_path, pose)
    rc, out, err = run_main(capsys, "--scenario", "s2", "--input", str(path), "--method", method, "--json")
    assert rc == 0, err
    got = json.loads(out)
    lib = detect_frame(*pose, np.array(doc["laser"]), np.array(doc["camera"]), WALLS, method=method)
    assert got == [d.as_dict() for d in lib]
    assert len(got) == 2 and {r["source"] for r in got} <= {"laser", "camera"}
    assert set(got[0]) == {"cx", "cy", "d1", "d2", "source"}


def test_one_face_case_paper_vs_improved(tmp_path, capsys):
    path, _ = write_frame(tmp_path, (0.75, -1.25, 0.0), camera=False)
    _, out, _ = run_main(capsys, "--scenario", "s2", "--input", str(path), "--method", "paper", "--json")
    paper = json.loads(out)
    _, out, _ = run_main(capsys, "--scenario", "s2", "--input", str(path), "--json")
    improved = json.loads(out)
    near_d = [r for r in paper if abs(r["cx"] - 1.22) < 0.05]
    assert near_d and near_d[0]["d1"] < 0.06  # the slim box of Sec. 5.3 (its depth is 1 cm noise x 3 sigma)
    d = min(improved, key=lambda r: abs(r["cx"] - 1.5) + abs(r["cy"] + 1.0))
    assert d["d1"] == pytest.approx(0.56, abs=0.02) and d["cx"] == pytest.approx(1.5, abs=0.02)


def test_subprocess_matches_main(tmp_path, capsys):
    path, _ = write_frame(tmp_path, (0.0, 0.0, 0.0))
    rc, out, _ = run_main(capsys, "--scenario", "s2", "--input", str(path), "--json")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "scenarios.cli",
            "twin",
            "detect",
            "--scenario",
            "s2",
            "--input",
            str(path),
            "--json",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == rc == 0, proc.stderr
    assert json.loads(proc.stdout) == json.loads(out)
    table = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "twin", "detect", "--scenario", "s2", "--input", str(path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert table.returncode == 0 and "2 obstacle(s), method improved" in table.stdout


def test_bad_input_exits_2_naming_the_cause(tmp_path, capsys):
    good, doc = write_frame(tmp_path, (0.0, 0.0, 0.0))
    cases = {
        "not valid JSON": "{pose: 1",
        "laser: 359 values; expected 360": json.dumps({**doc, "laser": doc["laser"][:-1]}),
        "laser[5]: nan is not finite": json.dumps(
            {**doc, "laser": doc["laser"][:5] + [float("nan")] + doc["laser"][6:]}
        ),
        "laser[0]: expected a number, got str": json.dumps({**doc, "laser": ["1"] + doc["laser"][1:]}),
        "laser[2]: 3500.0 m beyond": json.dumps(
            {**doc, "laser": doc["laser"][:2] + [3500.0] + doc["laser"][3:]}
        ),
        "pose: missing 'yaw'": json.dumps({**doc, "pose": {"x": 0, "y": 0}}),
        "camera: 3 values; expected 8 to": json.dumps({**doc, "camera": [1.0, 2.0, 3.0]}),
        "unknown key 'lidar'": json.dumps({**doc, "lidar": []}),
        "expected a JSON object": "[1, 2]",
    }
    cases["pose.x: expected a number, got bool"] = json.dumps({**doc, "pose": {"x": True, "y": 0, "yaw": 0}})
    for i, (cause, text) in enumerate(cases.items()):
        path = tmp_path / f"bad{i}.json"
        path.write_text(text, encoding="utf-8")
        rc, out, err = run_main(capsys, "--scenario", "s2", "--input", str(path))
        assert rc == 2 and out == "", cause
        assert cause in err and str(path) in err and len(err.strip().splitlines()) == 1, (cause, err)
    rc, _, err = run_main(capsys, "--scenario", "nope", "--input", str(good))
    assert rc == 2 and "nope: no such scenario file" in err
    rc, _, err = run_main(capsys, "--scenario", "s2", "--input", str(tmp_path / "missing.json"))
    assert rc == 2 and "no such file" in err
    with pytest.raises(SystemExit) as exc:
        twin_main(["detect", "--scenario", "s2", "--input", str(good), "--method", "magic"])
    assert exc.value.code == 2 and "magic" in capsys.readouterr().err


def test_fig9_experiment_json_plot_and_bad_args(tmp_path, capsys):
    from scenarios.experiments.fig9 import main as fig9

    out, png = tmp_path / "fig9.json", tmp_path / "fig9.png"
    rc = fig9(["--part", "iou", "--step-m", "0.4", "--json", str(out), "--plot", str(png)])
    assert rc == 0 and png.stat().st_size > 10_000
    res = json.loads(out.read_text())
    summ = res["iou"]["summary"]
    assert {"laser/paper/A", "laser/improved/D", "camera/paper/D", "camera/improved/A"} <= set(
        summ["per_obstacle"]
    )
    assert summ["max_laser_improved"] > 0.97 and summ["max_laser_improved"] >= summ["max_laser_paper"]
    printed = capsys.readouterr().out
    assert "0.9693" in printed and "0.6127" in printed  # the paper's maxima beside ours
    rc = fig9(["--part", "trigger", "--static-steps", "30", "--trials", "3", "--json", str(out)])
    trig = json.loads(out.read_text())["trigger"]
    assert (
        rc == 0 and trig["static"]["false_triggers"] == 0 and trig["move"]["caught"] == trig["move"]["trials"]
    )
    capsys.readouterr()
    for argv, cause in (
        (["--step-m", "0"], "--step-m"),
        (["--scenario", "nope"], "nope"),
        (["--tolerance", "2"], "--tolerance"),
    ):
        assert fig9(argv) == 2
        err = capsys.readouterr().err
        assert cause in err and len(err.strip().splitlines()) == 1


def test_a_deeply_nested_frame_is_one_line_not_a_traceback(tmp_path, capsys):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    rc, out, err = run_main(capsys, "--scenario", "s2", "--input", str(path))
    assert rc == 2 and out == ""
    assert (
        err.strip()
        == f"darwin twin detect: {path}: JSON nested too deeply (a frame is an object of flat lists)"
    )
