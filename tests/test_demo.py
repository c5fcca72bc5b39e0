"""The `mrt demo` CLI (mrt_deploy.demo): files, metrics, bad input; the classical controllers and
what it does where no policy is bundled. The bundled policies themselves: tests/test_bundled.py."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import mrt_deploy.bundled as bundled
from mrt_deploy.demo import main
from mrt_envs.mission import run_mission

SEED = 3


@pytest.fixture(scope="module")
def result():
    return run_mission(SEED)


@pytest.fixture
def no_bundles(tmp_path, monkeypatch):
    """An empty bundle folder: nothing is shipped."""
    empty = tmp_path / "bundled"
    empty.mkdir()
    monkeypatch.setattr(bundled, "BUNDLE_DIR", empty)
    return empty


def _image_ok(path) -> np.ndarray:
    img = cv2.imread(str(path))
    assert img is not None and img.size > 0 and img.std() > 1.0
    return img


def test_cli_demo_writes_the_four_files(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--classical", "--seed", str(SEED), "--out", str(out), "--quiet", "--fps", "30"]) == 0
    printed = capsys.readouterr().out
    assert str(out / "metrics.json") in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["success"] and metrics["seed"] == SEED
    assert {"phases", "formation_line_error_mm", "collisions", "safety", "path_length_mm"} <= set(metrics)
    assert {k: metrics["policies"][k] for k in ("planner", "path_follower", "point_follower")} == {
        "planner": "astar", "path_follower": "purepursuit", "point_follower": "kanayama"}
    assert metrics["planner"] == {"learned": False, "spec": "astar"}
    assert "classical" not in metrics and "comparison" not in metrics  # --classical: nothing to compare
    safety = metrics["safety"]
    assert safety["broken"] is None and safety["too_close_steps"] == 0 and safety["outside_steps"] == 0
    assert safety["min_robot_distance_mm"] >= 100.0 and safety["min_wall_distance_mm"] >= 50.0
    assert "min robot distance" in printed
    assert _image_ok(out / "phases.png").shape[1] > 800
    _image_ok(out / "formation_errors.png")
    video = out / metrics["files"]["video"].split("/")[-1]
    assert video.suffix in (".mp4", ".gif") and video.stat().st_size > 0
    cap = cv2.VideoCapture(str(video))
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.size > 0


def test_cli_demo_without_video_and_with_disturbance(tmp_path):
    out = tmp_path / "d"
    assert main(["demo", "--classical", "--seed", "1", "--out", str(out), "--quiet", "--no-video", "--disturbance"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["formation_errors.png", "metrics.json", "phases.png"]
    assert json.loads((out / "metrics.json").read_text())["disturbance"] is True


def test_demo_without_bundles_uses_the_classical_controllers_and_says_so(no_bundles, tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["demo", "--seed", str(SEED), "--out", str(out), "--quiet", "--no-video"]) == 0
    printed = capsys.readouterr().out
    for names, role, classical in (("planner", "planner", "astar"), ("path_follower", "path follower", "purepursuit"),
                                   ("formation or point_follower", "point follower", "kanayama")):
        assert f"no bundled {names} policy is shipped: the {role} is {classical} (classical)" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["policies"]["planner"] == "astar" and len(metrics["policies"]["not_bundled"]) == 3
    assert "comparison" not in metrics  # every role classical: nothing to compare with
    with_disturbance = tmp_path / "dd"
    assert main(["demo", "--seed", str(SEED), "--out", str(with_disturbance), "--quiet", "--no-video",
                 "--disturbance", "--no-compare"]) == 0
    assert "no bundled path_follower_dist policy" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--out", "x", "--bogus"],
        ["demo"],  # --out is required
        ["demo", "--out", "x", "--seed", "-1"],
        ["demo", "--out", "x", "--seed", "abc"],
        ["demo", "--out", "x", "--fps", "0"],
        ["demo", "--out", "x", "--planner-fallback", "dijkstra"],
        ["demo", "--out", "x", "--planner-decoding", "beam"],
        ["fly"],
        [],
    ],
)
def test_cli_rejects_bad_input(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--planner", "dijkstra"], "--planner 'dijkstra': use one of ['astar'], bundled[:NAME] or checkpoint:PATH"),
        (["--path-follower", "checkpoint:{tmp}/nope.torchrl"], "nope.torchrl does not exist"),
        (["--point-follower", "bundled:planner"], "the point follower bundles are"),
        (["--point-follower", "bundled:"], "name the bundle"),
        (["--path-follower", "bundled"], "no path_follower policy is bundled"),
        (["--planner", "bundled:planner"], "no planner policy is bundled"),
        (["--classical", "--planner", "astar"], "--classical picks the classical controller of every role; leave out --planner"),
        (["--classical", "--planner-decoding", "loop_free"], "only a learned planner has Q-values to decode"),
    ],
)
def test_bad_policy_spec_exits_2_with_one_line_before_anything_runs(argv, fragment, no_bundles, tmp_path, capsys):
    out = tmp_path / "out"
    argv = [a.format(tmp=tmp_path) for a in argv]
    assert main(["demo", "--out", str(out), "--quiet", "--no-video", *argv]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mrt demo: error: ") and fragment in lines[0], captured.err
    assert "Traceback" not in captured.err and not out.exists()  # refused before the folder or a mission


def test_cli_out_must_be_a_folder(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--out", str(f), "--quiet"])
    assert exc.value.code == 2 and "not a folder" in capsys.readouterr().err


def test_video_falls_back_to_gif(tmp_path, monkeypatch, result):
    import mrt_deploy.figures as figures

    readable = figures._video_readable
    monkeypatch.setattr(figures, "_video_readable", lambda p: False if p.suffix == ".mp4" else readable(p))
    path = figures.write_video(result, tmp_path, fps=20.0, progress=False)
    assert path.name == "mission.gif" and path.stat().st_size > 0
    assert not (tmp_path / "mission.mp4").exists()
