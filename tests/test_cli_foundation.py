"""The command line of the foundation: --version, robot show/fk/ik, scenario check, demo."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import vservo
from vservo.cli import main


def run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert vservo.__version__ in capsys.readouterr().out


def test_console_script_runs():
    proc = subprocess.run(
        [sys.executable, "-m", "vservo", "robot", "show", "rv-m1"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "waist" in proc.stdout


def test_robot_show_json(capsys):
    code, out, _ = run(["robot", "show", "rv-m1", "--json", "-"], capsys)
    assert code == 0
    data = json.loads(out)
    assert data["name"] == "rv-m1" and data["dof"] == 5
    assert set(data["dh"][0]) == {"a_m", "alpha_rad", "d_m", "offset_rad"}
    assert data["dh"][0]["d_m"] == 0.3
    assert data["q_min_rad"][2] == pytest.approx(math.radians(-110))
    for key in ("q_max_rad", "qd_max_rad_s", "qdd_max_rad_s2"):
        assert len(data[key]) == 5


def test_robot_fk_json(capsys):
    code, out, _ = run(["robot", "fk", "rv-m1", "--q-deg", "0,0,0,0,0", "--json", "-"], capsys)
    assert code == 0
    T = np.array(json.loads(out)["T_base_flange"])
    np.testing.assert_allclose(T[:3, 3], [0, 0.482, 0.3], atol=1e-12)


def test_robot_ik_json(capsys):
    code, out, _ = run(
        ["robot", "ik", "rv-m1", "--pose", "0.05,0.33,0.18,180,0,0", "--json", "-"], capsys
    )
    assert code == 0
    data = json.loads(out)
    assert len(data["solutions"]) == 4
    assert data["dropped_rotation_rad"] == pytest.approx(0.0, abs=1e-12)
    arm = vservo.load_robot("rv-m1")
    T = arm.fk(np.array(data["q_rad"]))
    np.testing.assert_allclose(T[:3, 3], [0.05, 0.33, 0.18], atol=1e-9)


def test_robot_ik_reports_dropped_rotation(capsys):
    # approach (sin 150, 0, cos 150) deg: 30 deg out of the arm plane (the y-z plane here)
    code, out, _ = run(
        ["robot", "ik", "rv-m1", "--pose", "0,0.35,0.2,0,150,0", "--json", "-"], capsys
    )
    assert code == 0
    assert json.loads(out)["dropped_rotation_rad"] == pytest.approx(math.pi / 6, abs=1e-9)


def test_exit_codes(capsys):
    code, _, err = run(["robot", "ik", "rv-m1", "--pose", "0,0.9,0.3,0,0,0"], capsys)
    assert code == 1 and "out of reach" in err and err.count("\n") == 1
    code, _, err = run(["robot", "fk", "rv-m1", "--q-deg", "0,0,0"], capsys)
    assert code == 2 and "--q-deg: expected 5 numbers, got 3" in err
    code, _, err = run(["robot", "fk", "rv-m1", "--q-deg", "0,0,20,0,0"], capsys)
    assert code == 1 and "joint 3 (elbow)" in err
    code, _, err = run(["scenario", "check", "no-such-scenario"], capsys)
    assert code == 2 and "unknown scenario 'no-such-scenario'" in err
    with pytest.raises(SystemExit) as info:
        main(["robot", "frobnicate"])
    assert info.value.code == 2


def test_scenario_check(capsys, tmp_path):
    code, out, _ = run(["scenario", "check", "thesis-pose1"], capsys)
    assert code == 0 and "valid" in out and "reachable" in out
    code, out, _ = run(["scenario", "check", "thesis-pose2", "--json", "-"], capsys)
    data = json.loads(out)
    assert data["valid"] and all(data["start"]["visible"]) and data["goal"]["ik_reproduces_goal"]
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot]\nmodel = 'rv-m1'\n")
    code, _, err = run(["scenario", "check", str(bad)], capsys)
    assert code == 2 and str(bad) in err and "missing" in err


def test_every_command_has_help_with_units(capsys):
    for argv in (["robot", "fk", "--help"], ["robot", "ik", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
        out = capsys.readouterr().out
        assert "deg" in out
