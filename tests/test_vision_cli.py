"""CLI smoke tests: vservo render / detect / pose / calibrate camera / calibrate handeye."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from vservo.cli import build_parser, main
from vservo.geometry import invert
from vservo.scenario import load_scenario
from vservo.vision.render import RenderOptions, render_checkerboard, render_target


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_render_detect_pose_round_trip(tmp_path: Path, capsys) -> None:
    img = tmp_path / "start.png"
    code, out, _ = _run(capsys, "render", "thesis-pose1", "--out", str(img), "--noise", "2")
    assert code == 0 and img.is_file(), out
    code, out, _ = _run(
        capsys, "detect", str(img), "--json", "-", "--annotate", str(tmp_path / "a.png")
    )
    assert code == 0
    rep = json.loads(out)
    assert set(rep["circles"]) == {"red", "green", "blue", "yellow"}
    sc = load_scenario("thesis-pose1")
    uv, _, _ = sc.features(sc.T_base_cam_start)
    for i, c in enumerate(sc.target.colors):
        assert np.linalg.norm(np.array(rep["circles"][c]["centre_px"]) - uv[i]) < 0.3
    assert (tmp_path / "a.png").is_file()
    code, out, _ = _run(capsys, "pose", str(img), "--scenario", "thesis-pose1", "--json", "-")
    assert code == 0
    rep = json.loads(out)
    T_true = invert(sc.T_base_cam_start) @ sc.T_base_object
    assert np.allclose(np.array(rep["T_camera_object"]["matrix"])[:3, 3], T_true[:3, 3], atol=2e-3)
    assert rep["reprojection_error_px"] < 0.3


def test_render_at_joints_and_camera_pose(tmp_path: Path, capsys) -> None:
    code, out, _ = _run(
        capsys,
        "render",
        "thesis-pose1",
        "--q-deg",
        "0,16,-63,-43,0",
        "--out",
        str(tmp_path / "g.png"),
    )
    assert code == 0, out
    code, _, err = _run(
        capsys,
        "render",
        "thesis-pose1",
        "--camera-pose",
        "0,0.35,0.2,180,0,0",
        "--out",
        str(tmp_path / "c.png"),
    )
    assert code == 0, err
    code, _, err = _run(
        capsys, "render", "thesis-pose1", "--q-deg", "0,16", "--out", str(tmp_path / "x.png")
    )
    assert code == 2 and "--q-deg" in err


def test_detect_names_the_missing_colour(tmp_path: Path, capsys) -> None:
    sc = load_scenario("thesis-pose1")
    T = invert(sc.T_base_cam_goal) @ sc.T_base_object
    img = render_target(sc.camera, T, sc.target, options=RenderOptions(hidden_colors=("green",)))
    path = tmp_path / "nogreen.png"
    cv2.imwrite(str(path), img)
    code, _, err = _run(capsys, "detect", str(path))
    assert code == 1
    assert "green circle not found" in err


def test_detect_bad_file(tmp_path: Path, capsys) -> None:
    (tmp_path / "x.png").write_text("not an image")
    code, _, err = _run(capsys, "detect", str(tmp_path / "x.png"))
    assert code == 2 and "cannot read image" in err


def test_calibrate_camera_cli(tmp_path: Path, capsys) -> None:
    from test_vision_calibrate import TRUE_CAMERA, board_views  # type: ignore[import-not-found]

    rng = np.random.default_rng(3)
    paths = []
    for i, T in enumerate(board_views(rng, 6)):
        p = tmp_path / f"v{i}.png"
        cv2.imwrite(
            str(p), render_checkerboard(TRUE_CAMERA, T, (9, 6), 0.025, noise_sigma=1.0, rng=rng)
        )
        paths.append(str(p))
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640, 3), 128, np.uint8))
    out_toml = tmp_path / "camera.toml"
    code, _, err = _run(
        capsys,
        "calibrate",
        "camera",
        *paths,
        str(blank),
        "--pattern",
        "9x6",
        "--square-mm",
        "25",
        "--detector",
        "classic",
        "--out",
        str(out_toml),
        "--plots",
        str(tmp_path / "plots"),
        "--json",
        str(tmp_path / "cal.json"),
    )
    assert code == 0, err
    assert "rejected" in err and "blank.png" in err
    rep = json.loads((tmp_path / "cal.json").read_text())
    assert rep["camera"]["fx_px"] == pytest.approx(TRUE_CAMERA.fx, rel=0.01)
    assert rep["rms_px"] < 0.5
    assert "fx_px" in out_toml.read_text()
    assert (tmp_path / "plots" / "distortion.png").stat().st_size > 1000
    # The written camera file is a valid scenario [camera] section.
    from vservo.vision.calibrate import load_camera

    assert load_camera(out_toml).fy == pytest.approx(rep["camera"]["fy_px"])


def test_calibrate_handeye_cli(tmp_path: Path, capsys) -> None:
    from test_vision_calibrate import stations  # type: ignore[import-not-found]

    flange, board = stations(np.random.default_rng(8), 8)
    from vservo.geometry import xyz_rpy_from_pose

    lines = []
    for Tf, Tc in zip(flange, board, strict=True):
        a, b = xyz_rpy_from_pose(Tf)
        c, d = xyz_rpy_from_pose(Tc)
        lines += [
            "[[station]]",
            f"base_to_flange = {{ xyz_m = {a.tolist()}, rpy_deg = {np.degrees(b).tolist()} }}",
            f"camera_to_board = {{ xyz_m = {c.tolist()}, rpy_deg = {np.degrees(d).tolist()} }}",
        ]
    data = tmp_path / "he.toml"
    data.write_text("\n".join(lines) + "\n")
    code, out, err = _run(
        capsys,
        "calibrate",
        "handeye",
        "--data",
        str(data),
        "--method",
        "all",
        "--json",
        "-",
        "--out",
        str(tmp_path / "x.toml"),
    )
    assert code == 0, err
    rep = json.loads(out)
    assert set(rep["results"]) == {"tsai", "park", "horaud", "andreff", "daniilidis"}
    assert "flange_to_camera" in (tmp_path / "x.toml").read_text()
    # Degenerate: two stations.
    data.write_text("\n".join(lines[:6]) + "\n")
    code, _, err = _run(capsys, "calibrate", "handeye", "--data", str(data))
    assert code == 1 and "at least 3 stations" in err


#: Every numeric option of the vision commands and the unit its --help must state.
UNITS = {
    ("render", "--q-deg"): "(deg)",
    ("render", "--camera-pose"): "(m)",
    ("render", "--noise"): "grey levels",
    ("render", "--blur-px"): "(px",
    ("render", "--brightness"): "dimensionless",
    ("camera", "--square-mm"): "(mm)",
    ("camera", "--pattern"): "INNER corners",
    ("camera", "--plots"): "px",
    ("camera", "--out"): "px",
}


def test_every_numeric_option_states_its_unit() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    cal = next(a for a in sub.choices["calibrate"]._actions if a.dest == "calibrate_command")
    parsers = {"render": sub.choices["render"], "camera": cal.choices["camera"]}
    for (cmd, opt), unit in UNITS.items():
        action = next(a for a in parsers[cmd]._actions if opt in a.option_strings)
        assert unit in (action.help or ""), f"{cmd} {opt}: {action.help!r}"
    handeye = cal.choices["handeye"].format_help()
    assert "(deg, mm)" in handeye


def test_simulate_with_rendered_vision(capsys) -> None:
    """--vision rendered swaps the measurement: NMT's final error is no longer exactly 0."""
    code, out, err = _run(
        capsys, "simulate", "thesis-pose1", "--controller", "nmt", "--vision", "rendered"
    )
    assert code == 0, err
    m = re.search(r"final pixel error ([0-9.]+) px", out)
    assert m is not None and 0.0 < float(m.group(1)) < 1.0
    code, out, _ = _run(capsys, "simulate", "thesis-pose1", "--controller", "nmt")
    m = re.search(r"final pixel error ([0-9.]+) px", out)
    assert code == 0 and m is not None and float(m.group(1)) < 1e-3
