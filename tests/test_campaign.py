"""``vservo campaign``: engines agree, kill and resume, export reproduces rows, bad inputs.

The campaigns are small (a few starts of thesis-pose1 with realistic errors and a 1.2 s
horizon, so the slow schemes time out early) and the expected rows are never written down:
each test compares two independent ways of getting the same rows.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from vservo.campaign.plan import (
    CampaignParams,
    draw_start,
    load_campaign_scenario,
    load_error_model,
    realistic_errors,
    run_scenario,
)
from vservo.campaign.runner import run_campaign
from vservo.campaign.store import finished_chunks, read_results
from vservo.cli import main
from vservo.geometry import rotation_angle

CONTROLLERS = ("ibvs", "pbvs", "hvs", "nmt", "fast")
STARTS = 3
SEED = 7


def _short_scenario(path: Path) -> Path:
    text = resources.files("vservo.scenarios").joinpath("thesis-pose1.toml").read_text()
    path.write_text(text.replace("max_time_s = 60.0", "max_time_s = 1.2"))
    return path


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _short_scenario(tmp_path_factory.mktemp("sc") / "short.toml")


def _params(scenario_file: Path, *, starts: int = STARTS, chunk_starts: int = 2):
    scenario, text, base = load_campaign_scenario(str(scenario_file))
    params = CampaignParams(
        scenario_ref=str(scenario_file),
        scenario_text=text,
        controllers=CONTROLLERS,
        starts=starts,
        spread_deg=10.0,
        spread_m=0.0,
        errors=realistic_errors(),
        seed=SEED,
        chunk_starts=chunk_starts,
        scenario_base_dir=base,
    )
    return params, scenario


@pytest.fixture(scope="module")
def reference(scenario_file: Path, tmp_path_factory: pytest.TempPathFactory):
    """The campaign run in this process (workers = 1): its directory and rows."""
    params, scenario = _params(scenario_file)
    out = tmp_path_factory.mktemp("ref") / "camp"
    outcome = run_campaign(params, scenario, out, workers=1)
    assert outcome.ran == params.n_runs == len(CONTROLLERS) * STARTS and not outcome.failed
    return out, read_results(out).to_pylist()


def test_rows_cover_every_run_once_with_the_documented_columns(reference) -> None:
    from vservo.campaign.rows import COLUMNS

    _, rows = reference
    assert [r["run_index"] for r in rows] == list(range(len(CONTROLLERS) * STARTS))
    assert list(rows[0]) == list(COLUMNS)
    for r in rows:
        assert r["controller"] == CONTROLLERS[r["run_index"] // STARTS]
        assert r["start_index"] == r["run_index"] % STARTS
    # Same start, same errors and same seed for every controller at one start index.
    for s in range(STARTS):
        at = [r for r in rows if r["start_index"] == s]
        for key in ("q_start_rad", "intrinsics_scale", "hand_eye_rotation_error_rad", "seed"):
            assert all(r[key] == at[0][key] for r in at), key
    nmt = [r for r in rows if r["controller"] == "nmt" and r["trajectory_duration_s"]]
    assert nmt and all(r["minimum_time_bound_s"] > 0 for r in nmt)
    assert all(r["trajectory_duration_s"] is None for r in rows if r["controller"] == "ibvs")


def test_local_one_and_two_workers_and_dask_give_identical_rows(
    scenario_file: Path, reference, tmp_path: Path
) -> None:
    from distributed import LocalCluster

    _, ref_rows = reference
    params, scenario = _params(scenario_file)
    run_campaign(params, scenario, tmp_path / "two", workers=2)
    assert read_results(tmp_path / "two").to_pylist() == ref_rows
    with LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        run_campaign(
            params, scenario, tmp_path / "dask", engine="dask", scheduler=cluster.scheduler_address
        )
    assert read_results(tmp_path / "dask").to_pylist() == ref_rows


def test_draws_depend_on_seed_and_start_index_only(scenario_file: Path) -> None:
    params, scenario = _params(scenario_file)
    a = [draw_start(params, scenario, i) for i in (0, 1, 2)]
    b = [draw_start(params, scenario, i) for i in (2, 1, 0)][::-1]
    assert a == b
    other = draw_start(CampaignParams(**{**params.__dict__, "seed": SEED + 1}), scenario, 0)
    assert other.q_start_deg != a[0].q_start_deg


def test_realistic_errors_have_the_documented_magnitudes_and_starts_stay_inside(
    scenario_file: Path,
) -> None:
    params, scenario = _params(scenario_file, starts=6)
    arm = scenario.arm
    for i in range(6):
        d = draw_start(params, scenario, i)
        e = run_scenario(scenario, d).errors
        assert abs(abs(e.intrinsics_scale - 1.0) - 0.03) < 1e-12
        assert abs(float(np.linalg.norm(e.principal_point_offset_px)) - 2.0) < 1e-9
        assert abs(float(np.linalg.norm(e.T_flange_cam_error[:3, 3])) - 0.005) < 1e-12
        angle = rotation_angle(e.T_flange_cam_error[:3, :3])
        assert abs(angle - math.radians(2.0)) < 1e-9
        assert e.pixel_noise_px == 0.5
        q = np.radians(np.array(d.q_start_deg))
        assert np.all(np.abs(q - scenario.q_start) <= math.radians(10.0) + 1e-12)
        assert np.all(q >= arm.q_min) and np.all(q <= arm.q_max)
        _, visible, _ = scenario.features(arm.fk(q) @ scenario.T_flange_cam)
        assert visible.all()


def _campaign_args(scenario_file: Path, starts: int, chunk_starts: int) -> list[str]:
    """The command-line arguments of the campaign :func:`_params` describes (no --out)."""
    return [
        str(scenario_file),
        "--controllers",
        ",".join(CONTROLLERS),
        "--starts",
        str(starts),
        "--start-spread-deg",
        "10",
        "--errors",
        "realistic",
        "--seed",
        str(SEED),
        "--chunk-starts",
        str(chunk_starts),
        "--workers",
        "1",
        "--quiet",
    ]


def _without_chunk_starts(args: list[str]) -> list[str]:
    i = args.index("--chunk-starts")
    return args[:i] + args[i + 2 :]


def _cli(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "vservo", *args]


def test_killed_campaign_resumed_equals_the_uninterrupted_one(
    scenario_file: Path, tmp_path: Path
) -> None:
    params, scenario = _params(scenario_file, starts=4, chunk_starts=1)
    ref_dir = tmp_path / "ref"
    run_campaign(params, scenario, ref_dir, workers=1)
    ref_rows = read_results(ref_dir).to_pylist()
    n_chunks = len(finished_chunks(ref_dir))
    out = tmp_path / "killed"
    args = ["campaign", *_campaign_args(scenario_file, 4, 1), "--out", str(out)]
    proc = subprocess.Popen(_cli(args), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(finished_chunks(out)) < 3 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = finished_chunks(out)
    assert 3 <= len(done) < n_chunks, "the campaign should have been killed part way"
    partial = read_results(out).to_pylist()
    assert partial == [r for r in ref_rows if r["run_index"] in {p["run_index"] for p in partial}]
    # Resuming with other parameters is refused; with the same ones it finishes the job.
    bad = subprocess.run(_cli([*args, "--starts", "5", "--resume"]), capture_output=True, text=True)
    assert bad.returncode == 2 and "--starts" in bad.stderr, bad.stderr
    ok = subprocess.run(_cli([*args, "--resume"]), capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    # Without --chunk-starts a resume takes the directory's (1 here, not the default).
    code = main([*_without_chunk_starts(args), "--resume"])
    assert code == 0
    rows = read_results(out).to_pylist()
    assert [r["run_index"] for r in rows] == list(range(params.n_runs))  # none lost, none twice
    assert rows == ref_rows


def test_export_reproduces_a_row_of_every_controller(reference, tmp_path: Path, capsys) -> None:
    out, rows = reference
    for name in CONTROLLERS:
        mine = [r for r in rows if r["controller"] == name]
        row = next((r for r in mine if r["status"] == "converged"), mine[-1])
        toml = tmp_path / f"run{row['run_index']}.toml"
        assert (
            main(
                ["campaign", "export", str(out), "--run", str(row["run_index"]), "--out", str(toml)]
            )
            == 0
        )
        js = tmp_path / f"run{row['run_index']}.json"
        code = main(["simulate", str(toml), "--controller", name, "--json", str(js)])
        got = json.loads(js.read_text())
        assert code == (0 if row["status"] == "converged" else 1)
        assert got["status"] == row["status"]
        assert got["convergence_time_s"] == row["convergence_time_s"]
        assert got["steps"] == row["steps"]
        for key, col in (
            ("final_pixel_error_px", "final_error_px"),
            ("final_position_error_m", "final_position_error_m"),
        ):
            assert got[key] == row[col], (name, key)
        assert got.get("trajectory_duration_s") == row["trajectory_duration_s"]
    capsys.readouterr()


def test_summary_json_and_figures(reference, tmp_path: Path, capsys) -> None:
    out, rows = reference
    js = tmp_path / "summary.json"
    assert (
        main(["campaign", "summary", str(out), "--json", str(js), "--plots", str(tmp_path / "fig")])
        == 0
    )
    text = capsys.readouterr().out
    s = json.loads(js.read_text())
    assert s["complete"] and s["runs_done"] == len(rows)
    for name in CONTROLLERS:
        mine = [r for r in rows if r["controller"] == name]
        conv = [r["convergence_time_s"] for r in mine if r["status"] == "converged"]
        c = s["controllers"][name]
        assert c["runs"] == STARTS and c["converged"] == len(conv)
        assert c["success_rate"] == len(conv) / STARTS
        assert sum(c["status_counts"].values()) == STARTS
        if conv:
            assert c["convergence_time_s"]["median"] == float(np.median(conv))
        assert name in text
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == [
        "campaign_convergence_cdf.png",
        "campaign_success_vs_errors.png",
        "campaign_time_vs_distance.png",
    ]


def test_summary_ratios_against_nmt_and_the_bound() -> None:
    from vservo.campaign.summary import summarize

    def row(ctrl: str, start: int, status: str, t: float | None, **kw) -> dict:
        base = {
            "controller": ctrl,
            "start_index": start,
            "status": status,
            "convergence_time_s": t,
            "final_error_px": 0.5,
            "final_position_error_m": 0.001,
            "final_rotation_error_rad": 0.01,
            "trajectory_duration_s": None,
            "vision_latency_s": None,
            "minimum_time_to_goal_s": 0.5,
        }
        return {**base, **kw}

    rows = [
        # NMT stopped (open loop): its time is latency + trajectory = 0.04 + 0.56 = 0.6 s.
        row("nmt", 0, "stopped", None, trajectory_duration_s=0.56, vision_latency_s=0.04),
        row("nmt", 1, "converged", 0.8, trajectory_duration_s=0.7, vision_latency_s=0.04),
        row("fast", 0, "converged", 0.9),
        row("fast", 1, "timeout", None),
    ]
    s = summarize(rows, ["nmt", "fast"], total_runs=4)["controllers"]
    assert s["fast"]["success_rate"] == 0.5
    assert s["fast"]["time_over_nmt"]["median"] == pytest.approx(0.9 / 0.6)
    assert s["fast"]["time_over_bound"]["median"] == pytest.approx(0.9 / 0.5)
    assert s["nmt"]["time_over_nmt"]["median"] == pytest.approx(1.0)
    assert s["nmt"]["status_counts"] == {"stopped": 1, "converged": 1}


def _run(args: list[str], capsys) -> tuple[int, str]:
    """``vservo campaign ARGS`` in this process: (exit code, stderr); argparse exits too."""
    try:
        code = main(["campaign", *args])
    except SystemExit as exc:
        code = int(exc.code or 0)
    return code, capsys.readouterr().err


def test_progress_lines_on_stderr_and_quiet(scenario_file: Path, tmp_path: Path, capsys) -> None:
    base = [str(scenario_file), "--controllers", "nmt", "--starts", "2", "--workers", "1"]
    code = main(["campaign", *base, "--out", str(tmp_path / "a"), "--json", "-"])
    cap = capsys.readouterr()
    assert code == 0 and "vservo: campaign 2/2 runs (100.0 %)" in cap.err
    assert json.loads(cap.out)["runs_ran"] == 2
    code = main(["campaign", *base, "--out", str(tmp_path / "b"), "--quiet"])
    cap = capsys.readouterr()
    assert code == 0 and cap.err == ""


@pytest.mark.parametrize(
    ("extra", "option"),
    [
        (["--controllers", "ibvs,warp", "--starts", "2"], "--controllers"),
        (["--controllers", "ibvs", "--starts", "0"], "--starts"),
        (["--controllers", "ibvs", "--starts", "-3"], "--starts"),
        (["--controllers", "ibvs", "--starts", "2", "--errors", "nope.toml"], "--errors"),
        (["--controllers", "ibvs", "--starts", "2", "--engine", "dask"], "--scheduler"),
    ],
)
def test_bad_options_exit_2_naming_the_option(
    scenario_file: Path, tmp_path: Path, capsys, extra: list[str], option: str
) -> None:
    code, err = _run([str(scenario_file), *extra, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and option in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[focal_scale\nvalue = 1", "not valid TOML"),
        ("[focal]\nvalue = 0.1", "unknown table [focal]"),
        ('[focal_scale]\ndistribution = "gauss"', "distribution = 'gauss'"),
        ('[pixel_noise_px]\ndistribution = "uniform"\nlow = 1.0', "missing key(s) ['high']"),
        ("[hand_eye_rotation_deg]\nvalue = -2", "must be >= 0"),
    ],
)
def test_malformed_errors_file_exits_2(
    scenario_file: Path, tmp_path: Path, capsys, text: str, needle: str
) -> None:
    f = tmp_path / "errors.toml"
    f.write_text(text)
    code, err = _run(
        [
            str(scenario_file),
            "--controllers",
            "ibvs",
            "--starts",
            "1",
            "--errors",
            str(f),
            "--out",
            str(tmp_path / "o"),
        ],
        capsys,
    )
    assert code == 2 and "--errors" in err and needle in err, err
    assert "Traceback" not in err


def test_errors_file_distributions_are_drawn(scenario_file: Path, tmp_path: Path) -> None:
    f = tmp_path / "errors.toml"
    f.write_text(
        '[focal_scale]\ndistribution = "uniform"\nlow = 0.01\nhigh = 0.02\n'
        '[hand_eye_rotation_deg]\ndistribution = "normal"\nstd = 1.0\n'
    )
    model = load_error_model(str(f))
    params, scenario = _params(scenario_file, starts=20)
    params = CampaignParams(**{**params.__dict__, "errors": model})
    draws = [draw_start(params, scenario, i) for i in range(20)]
    scales = np.array([abs(d.intrinsics_scale - 1) for d in draws])
    assert np.all((scales >= 0.01) & (scales <= 0.02)) and np.ptp(scales) > 0
    assert {np.sign(d.intrinsics_scale - 1) for d in draws} == {-1.0, 1.0}
    assert all(d.hand_eye_xyz_m == (0.0, 0.0, 0.0) and d.pixel_noise_px is None for d in draws)


def test_out_dir_not_empty_or_not_matching_exits_2(
    scenario_file: Path, reference, tmp_path: Path, capsys
) -> None:
    out, _ = reference
    stray = tmp_path / "stray"
    stray.mkdir()
    (stray / "notes.txt").write_text("x")
    base = _campaign_args(scenario_file, STARTS, 2)
    code, err = _run([*base, "--out", str(stray)], capsys)
    assert code == 2 and "--out" in err
    code, err = _run([*base, "--out", str(out)], capsys)
    assert code == 2 and "--resume" in err
    code, err = _run([*base, "--seed", "8", "--out", str(out), "--resume"], capsys)
    assert code == 2 and "--seed 8 (DIR has 7)" in err, err
    # The same parameters resume a finished campaign: nothing to run, nothing written twice.
    code, err = _run([*base, "--out", str(out), "--resume"], capsys)
    assert code == 0
    code, err = _run(["summary", str(tmp_path / "nothing")], capsys)
    assert code == 2 and "not a campaign directory" in err
    code, err = _run(
        ["export", str(out), "--run", "999", "--out", str(tmp_path / "x.toml")], capsys
    )
    assert code == 2 and "--run 999" in err


def test_docs_list_every_column_and_json_field() -> None:
    from vservo.campaign.rows import COLUMNS

    doc = (Path(__file__).resolve().parents[1] / "docs" / "campaign.md").read_text()
    for name in COLUMNS:
        assert f"| `{name}` |" in doc, name
    for field in ("time_over_nmt", "time_over_bound", "acceptance_rate", "failed_chunks"):
        assert f"`{field}`" in doc, field


def test_docs_and_help_give_the_default_chunk(capsys) -> None:
    """--chunk-starts's default (one lockstep batch of the largest size) as the docs and
    --help state it (the parser does not import the campaign package, to start fast)."""
    from vservo.campaign.plan import DEFAULT_CHUNK_STARTS
    from vservo.sim.batch import MAX_LOCKSTEP

    assert DEFAULT_CHUNK_STARTS == MAX_LOCKSTEP
    doc = (Path(__file__).resolve().parents[1] / "docs" / "campaign.md").read_text()
    assert f"| `--chunk-starts N` | starts per chunk (default {DEFAULT_CHUNK_STARTS}," in doc
    with pytest.raises(SystemExit):
        main(["campaign", "--help"])
    assert f"(default {DEFAULT_CHUNK_STARTS};" in " ".join(capsys.readouterr().out.split())


def test_progress_bar_on_a_terminal_shows_counts_per_status() -> None:
    import io

    from vservo.campaign.runner import Progress
    from vservo.cli.campaign import _ProgressPrinter

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    term = Terminal()
    show = _ProgressPrinter(quiet=False, stream=term)
    show(Progress(done=0, total=10, skipped=0, counts={}, elapsed_s=0.0))
    show(
        Progress(done=4, total=10, skipped=0, counts={"converged": 3, "timeout": 1}, elapsed_s=2.0)
    )
    show.close()
    text = term.getvalue()
    assert "4/10" in text and "converged 3, timeout 1" in text and "run/s" in text


def test_start_visibility_test_agrees_with_project_points() -> None:
    """The start sampler's quick visibility test gives project_points' answer, with and
    without lens distortion, on poses that see all, some or none of the points."""
    from vservo.camera import project_points
    from vservo.campaign.plan import _View
    from vservo.geometry import invert, se3_exp
    from vservo.scenario import load_scenario

    sc = load_scenario("thesis-pose1")
    P = sc.target.points_m
    distorted = sc.camera.with_intrinsics(distortion=np.array([-0.2, 0.05, 1e-3, -1e-3, 0.0]))
    rng = np.random.default_rng(5)
    for cam in (sc.camera, distorted):
        view = _View(cam, P)
        answers = []
        for _ in range(1500):
            dT = se3_exp(np.r_[rng.normal(0, 0.03, 3), rng.normal(0, 0.4, 3)])
            T_cam_obj = invert(sc.T_base_cam_start @ dT) @ sc.T_base_object
            expected = bool(project_points(cam, T_cam_obj, P)[1].all())
            assert view.sees_all(T_cam_obj) is expected
            answers.append(expected)
        assert 0.1 < np.mean(answers) < 0.9  # both answers were tested
        behind = (
            invert(sc.T_base_cam_start @ se3_exp(np.r_[0, 0, 0, np.pi, 0, 0])) @ sc.T_base_object
        )
        assert (project_points(cam, behind, P)[2] < 0).all() and not view.sees_all(behind)
