"""Smoke tests of ``vservo move / where / emulate`` through ``vservo.cli.main``."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from vservo.cli import main
from vservo.hardware.emulator import MovemasterEmulator
from vservo.robots import load_robot

ARM = load_robot("rv-m1")
FAST = ["--pacing-s", "0.002", "--reply-timeout-s", "0.5", "--move-timeout-s", "5"]


@pytest.fixture
def emu() -> Iterator[MovemasterEmulator]:
    with MovemasterEmulator(ARM, time_scale=0.01) as e:
        e.start_tcp()
        yield e


def test_move_with_home_then_with_a_state_file(
    emu: MovemasterEmulator, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = tmp_path / "state.json"
    code = main(
        [
            "move",
            "--port",
            emu.url,
            *FAST,
            "--home",
            "--state",
            str(state),
            "--q-deg",
            "10,20,-30,0,5",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    assert "MJ -10.0,20.0,-30.0,0.0,5.0" in out and "agrees" in out
    assert json.loads(state.read_text())["q_deg"] == [10.0, 20.0, -30.0, 0.0, 5.0]
    assert emu.joints_unit_tenths() == (-100, 200, -300, 0, 50)
    n_nest = sum(e.line == "NT" for e in emu.log)
    code = main(
        [
            "move",
            "--port",
            emu.url,
            *FAST,
            "--state",
            str(state),
            "--q-deg=-5,20,-30,0,5",
            "--json",
            "-",
        ]
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["commands"][-1] == "MJ 15.0,0.0,0.0,0.0,0.0"
    assert report["where"]["agrees"] is True
    assert sum(e.line == "NT" for e in emu.log) == n_nest  # no second homing
    assert json.loads(state.read_text())["q_deg"][0] == -5.0


def test_move_without_a_known_state_is_bad_input(
    emu: MovemasterEmulator, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["move", "--port", emu.url, *FAST, "--q-deg", "10,20,-30,0,5"]) == 2
    assert "--home" in capsys.readouterr().err
    missing = tmp_path / "none.json"
    assert (
        main(["move", "--port", emu.url, *FAST, "--state", str(missing), "--q-deg", "1,2,-3,0,0"])
        == 2
    )
    assert emu.log == ()


def test_unsafe_target_is_refused_before_anything_is_sent(
    emu: MovemasterEmulator, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["move", "--port", emu.url, *FAST, "--home", "--q-deg", "0,120,-30,0,0"]) == 1
    assert "shoulder" in capsys.readouterr().err
    assert emu.log == ()


def test_bad_option_values_exit_2() -> None:
    for argv in (
        ["move", "--port", "loop://", "--q-deg", "1,2,3"],
        ["move", "--port", "loop://", "--q-deg", "1,2,3,4,5", "--speed-level", "12"],
        ["emulate", "rv-m1", "--listen", "nonsense"],
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2


def test_stale_state_file_is_refused(
    emu: MovemasterEmulator, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = tmp_path / "state.json"
    assert (
        main(
            [
                "move",
                "--port",
                emu.url,
                *FAST,
                "--home",
                "--state",
                str(state),
                "--q-deg",
                "10,20,-30,0,5",
            ]
        )
        == 0
    )
    data = json.loads(state.read_text())
    data["q_deg"] = [40.0, 20.0, -30.0, 0.0, 5.0]  # not where the arm is
    state.write_text(json.dumps(data))
    capsys.readouterr()
    n = len(emu.log)
    assert (
        main(["move", "--port", emu.url, *FAST, "--state", str(state), "--q-deg", "0,20,-30,0,5"])
        == 1
    )
    assert "disagrees" in capsys.readouterr().err
    assert not any(e.line.startswith(("MJ", "SP")) for e in emu.log[n:])
    state.write_text("{not json")
    assert (
        main(["move", "--port", emu.url, *FAST, "--state", str(state), "--q-deg", "0,20,-30,0,5"])
        == 2
    )


def test_where_json_and_text(
    emu: MovemasterEmulator, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["where", "--port", emu.url, *FAST, "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["q_tracked_deg"] is None and data["agrees"] is None
    assert data["unit_frame"]["x_mm"] == pytest.approx(0.0)
    state = tmp_path / "s.json"
    assert (
        main(
            [
                "move",
                "--port",
                emu.url,
                *FAST,
                "--home",
                "--state",
                str(state),
                "--q-deg",
                "0,0,-90,0,0",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["where", "--port", emu.url, *FAST, "--state", str(state)]) == 0
    out = capsys.readouterr().out
    # The forearm and the wrist hang down: z = 300 - 160 - 72 mm, y = the upper arm.
    assert "y 250.0 mm, z 68.0 mm" in out and "agrees" in out


def test_link_failure_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["where", "--port", "socket://127.0.0.1:1", *FAST]) == 1
    assert "cannot open" in capsys.readouterr().err


def test_emulate_runs_for_a_while_and_logs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "emu.log"
    code = main(
        [
            "emulate",
            "rv-m1",
            "--listen",
            "127.0.0.1:0",
            "--duration-s",
            "0.2",
            "--log",
            str(log),
            "--pty",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "socket://127.0.0.1:" in out and "pseudo-terminal: /dev/" in out
    assert log.exists()


def test_help_states_units(capsys: pytest.CaptureFixture[str]) -> None:
    for cmd in ("move", "where", "emulate"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        text = capsys.readouterr().out
        assert "deg" in text or "s (default" in text
