"""The examples in examples/ run, and the example scenario files are valid."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from vservo.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("script", sorted(EXAMPLES.glob("*.py")), ids=lambda p: p.name)
def test_example_script_runs(script):
    proc = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, check=False
    )
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_example_scenario_is_valid(path):
    assert load_scenario(path).name


def test_there_are_examples():
    assert list(EXAMPLES.glob("*.py")) and list(EXAMPLES.glob("*.toml"))


@pytest.mark.parametrize("path", sorted((EXAMPLES / "paths").glob("*")), ids=lambda p: p.name)
def test_example_path_is_tracked(path, capsys):
    from vservo.cli import main

    assert main(["robot", "track", "rv-m1", "--path", str(path)]) == 0
    assert "completed" in capsys.readouterr().out
