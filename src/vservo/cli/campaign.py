"""``vservo campaign``: many runs of one scenario; ``campaign summary``; ``campaign export``.

::

    vservo campaign SCENARIO --controllers LIST --starts N [--start-spread-deg D]
        [--errors none|realistic|FILE] [--seed S] --out DIR [--engine local|dask]
        [--workers N] [--scheduler ADDRESS] [--resume] [--quiet] [--json PATH|-]
    vservo campaign summary DIR [--json PATH|-] [--plots DIR]
    vservo campaign export DIR --run K --out run.toml

Exit codes: 0 done (whatever the runs' statuses), 1 some chunks failed or the cluster could
not be reached, 2 bad input. ``docs/campaign.md`` documents the results and the engines.
pyarrow, tqdm and dask are imported only when a campaign command runs.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from vservo.cli.common import (
    add_json_option,
    add_plots_option,
    is_toml_file,
    output_dir,
    output_file,
    write_json,
)
from vservo.errors import EXIT_OK, EXIT_TASK_FAILED, InputError

#: Seconds between progress lines when stderr is not a terminal.
PROGRESS_EVERY_S = 5.0
SUBCOMMANDS = ("summary", "export")


def register(sub: argparse._SubParsersAction) -> None:
    # The arguments are parsed by one of three parsers chosen by the first word (a scenario
    # named "summary" or "export" must be given as a path, ./summary).
    p = sub.add_parser(
        "campaign",
        help="many runs per question: random starts and model errors, per-controller "
        "statistics (campaign summary, campaign export)",
        add_help=False,
        prefix_chars="\x00",
    )
    p.add_argument("words", nargs=argparse.REMAINDER)
    p.set_defaults(handler=cmd_campaign)


def _positive_int(what: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if n <= 0:
            raise argparse.ArgumentTypeError(f"{what} must be > 0, got {n}")
        return n

    return parse


def _nonnegative_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return x


def run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vservo campaign",
        description=(
            "Run every controller from N random starts around the scenario's start, with "
            "model errors drawn per start, and write one Parquet row per run under --out. "
            "Run k uses controller k // N at start k % N; a start's draws follow from "
            "(--seed, start index) alone, so results do not depend on the engine or the "
            "worker count. Exit code 0 when every run is written, 1 when chunks failed, "
            "2 bad input."
        ),
        epilog=(
            "Also: 'vservo campaign summary DIR' (statistics, figures) and 'vservo campaign "
            "export DIR --run K --out run.toml' (the scenario file of one run). See "
            "docs/campaign.md."
        ),
    )
    p.add_argument("scenario", help="built-in name (thesis-pose1, thesis-pose2) or TOML path")
    p.add_argument(
        "--controllers",
        required=True,
        metavar="A,B,...",
        help="comma-separated controller names (ibvs, pbvs, hvs, nmt, fast, ...)",
    )
    p.add_argument(
        "--starts",
        required=True,
        type=_positive_int("--starts"),
        metavar="N",
        help="number of random starts (runs per controller)",
    )
    p.add_argument(
        "--start-spread-deg",
        type=_nonnegative_float,
        default=15.0,
        metavar="D",
        help="joint offsets (free camera: roll, pitch, yaw offsets) uniform within +-D "
        "(deg; default 15)",
    )
    p.add_argument(
        "--start-spread-m",
        type=_nonnegative_float,
        metavar="M",
        help="free camera only: position offsets uniform within +-M per axis (m; default: "
        "the start's distance to the object times D in radians)",
    )
    p.add_argument(
        "--errors",
        default="none",
        metavar="none|realistic|FILE",
        help="model errors per start: none; realistic (3 %% focal scale, 2 px principal "
        "point, 5 mm and 2 deg hand-eye, 0.5 px pixel noise, random directions); or a TOML "
        "file of distributions (docs/campaign.md). Default none",
    )
    p.add_argument(
        "--seed", type=int, default=0, metavar="S", help="campaign seed (integer >= 0; default 0)"
    )
    p.add_argument(
        "--out",
        required=True,
        type=output_dir(what="--out"),
        metavar="DIR",
        help="campaign directory (its parent folder must exist)",
    )
    p.add_argument(
        "--engine",
        choices=("local", "dask"),
        default="local",
        help="local processes (default) or an existing dask.distributed cluster",
    )
    p.add_argument(
        "--workers",
        type=_positive_int("--workers"),
        metavar="N",
        help="local engine: worker processes (default: every core; 1 runs in this process)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="dask engine: the scheduler's address, tcp://HOST:PORT",
    )
    p.add_argument(
        "--chunk-starts",
        type=_positive_int("--chunk-starts"),
        default=None,
        metavar="N",
        help="starts per chunk, the unit of work, batch and Parquet part (default 256; with "
        "--resume, the campaign's own)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the campaign in --out (same parameters), skipping finished runs",
    )
    p.add_argument("--quiet", action="store_true", help="print no progress")
    add_json_option(p)
    return p


def summary_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vservo campaign summary",
        description=(
            "Per controller: success rate, convergence time (median, p5, p95; s), final "
            "pixel (px), position (mm) and rotation (deg) errors, counts per status, time over "
            "NMT's at the same start and over the analytic minimum time. Exit code 0, 2 when "
            "DIR is not a campaign."
        ),
    )
    p.add_argument("dir", metavar="DIR", help="campaign directory (vservo campaign --out)")
    add_json_option(p)
    add_plots_option(p, help="write the figures (PNG) into DIR (its parent folder must exist)")
    from vservo.cli.report import add_html_option

    add_html_option(p, "the campaign report (tables, CDF, success against errors, runs)")
    return p


def export_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vservo campaign export",
        description=(
            "Write the scenario file of one run (its start, drawn errors and noise seed): "
            "'vservo simulate FILE --controller C' then reproduces the run's row."
        ),
    )
    p.add_argument("dir", metavar="DIR", help="campaign directory")
    p.add_argument(
        "--run", required=True, type=int, metavar="K", help="the run's run_index (integer)"
    )
    p.add_argument(
        "--out",
        required=True,
        type=output_file(".toml", what="--out", sniff=is_toml_file),
        metavar="FILE",
        help="scenario TOML file to write (.toml; its folder must exist)",
    )
    return p


def cmd_campaign(args: argparse.Namespace) -> int:
    words: list[str] = list(args.words)
    if words and words[0] == "summary":
        return cmd_summary(summary_parser().parse_args(words[1:]))
    if words and words[0] == "export":
        return cmd_export(export_parser().parse_args(words[1:]))
    return cmd_run(run_parser().parse_args(words))


# --------------------------------------------------------------------------- progress
class _ProgressPrinter:
    """A tqdm bar on a terminal, else a line every PROGRESS_EVERY_S seconds, on stderr."""

    def __init__(self, *, quiet: bool, stream: TextIO | None = None) -> None:
        self.quiet = quiet
        self.stream = sys.stderr if stream is None else stream
        self.bar: Any = None
        self.last = -math.inf
        self.tty = self.stream.isatty()

    @staticmethod
    def _counts(counts: Mapping[str, int]) -> str:
        return ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))

    def __call__(self, p: Any) -> None:
        if self.quiet:
            return
        if self.tty:
            if self.bar is None:
                import shutil

                from tqdm import tqdm

                cols = shutil.get_terminal_size().columns
                self.bar = tqdm(
                    total=p.total,
                    initial=p.done,
                    unit="run",
                    file=self.stream,
                    smoothing=0.1,
                    ncols=cols if cols > 0 else 100,  # a terminal that reports no width
                )
            self.bar.update(p.done - self.bar.n)
            self.bar.set_postfix_str(self._counts(p.counts), refresh=True)
            return
        now = time.monotonic()
        if now - self.last < PROGRESS_EVERY_S and p.done < p.total:
            return
        self.last = now
        ran = p.done - p.skipped
        rate = ran / p.elapsed_s if p.elapsed_s > 0 else 0.0
        left = f", ~{(p.total - p.done) / rate:.0f} s left" if rate > 0 else ""
        print(
            f"vservo: campaign {p.done}/{p.total} runs ({100 * p.done / max(p.total, 1):.1f} %), "
            f"{rate:.2f} runs/s{left}" + (f"; {self._counts(p.counts)}" if p.counts else ""),
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --------------------------------------------------------------------------- commands
def _controllers(text: str) -> tuple[str, ...]:
    from vservo.control import available_controllers

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise InputError("--controllers: give at least one controller name")
    known = available_controllers()
    for n in names:
        if n not in known:
            raise InputError(
                f"--controllers: unknown controller {n!r}; available: {', '.join(known)}"
            )
    if len(set(names)) != len(names):
        raise InputError(f"--controllers {text!r}: a controller is named twice")
    return names


def _out(args: argparse.Namespace) -> TextIO:
    return sys.stderr if getattr(args, "json", None) == "-" else sys.stdout


def _recorded_chunk_starts(args: argparse.Namespace) -> int | None:
    """With ``--resume`` and no ``--chunk-starts``: the chunk size the campaign in ``--out``
    was made with (the results do not depend on it; a default that changed since must not
    refuse the resume). None otherwise."""
    from vservo.campaign.store import MANIFEST, read_manifest

    out = Path(args.out)
    if not args.resume or not (out / MANIFEST).is_file():
        return None
    value = read_manifest(out).get("params", {}).get("chunk_starts")
    return value if isinstance(value, int) and not isinstance(value, bool) and value > 0 else None


def cmd_run(args: argparse.Namespace) -> int:
    from vservo.campaign.plan import (
        DEFAULT_CHUNK_STARTS,
        CampaignParams,
        load_campaign_scenario,
        load_error_model,
    )

    if args.seed < 0:
        raise InputError(f"--seed {args.seed}: must be >= 0")
    if args.scheduler and args.engine != "dask":
        raise InputError("--scheduler is for --engine dask")
    if args.engine == "dask" and not args.scheduler:
        raise InputError("--engine dask needs --scheduler tcp://HOST:PORT")
    if args.engine == "dask" and args.workers:
        raise InputError("--workers is for --engine local (a dask cluster has its own)")
    controllers = _controllers(args.controllers)
    errors = load_error_model(args.errors)
    scenario, text, base_dir = load_campaign_scenario(args.scenario)
    spread_m = args.start_spread_m
    if scenario.is_arm:
        if spread_m is not None:
            raise InputError(
                "--start-spread-m is for free-camera scenarios (an arm's starts are joints)"
            )
        spread_m = 0.0
    elif spread_m is None:
        import numpy as np

        dist = float(
            np.linalg.norm(scenario.T_base_object[:3, 3] - scenario.T_base_cam_start[:3, 3])
        )
        spread_m = dist * math.radians(args.start_spread_deg)
    params = CampaignParams(
        scenario_ref=args.scenario,
        scenario_text=text,
        controllers=controllers,
        starts=args.starts,
        spread_deg=args.start_spread_deg,
        spread_m=spread_m,
        errors=errors,
        seed=args.seed,
        chunk_starts=args.chunk_starts or _recorded_chunk_starts(args) or DEFAULT_CHUNK_STARTS,
        scenario_base_dir=base_dir,
    )
    from vservo.campaign.runner import run_campaign

    progress = _ProgressPrinter(quiet=args.quiet)
    try:
        outcome = run_campaign(
            params,
            scenario,
            Path(args.out),
            engine=args.engine,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            on_progress=progress,
        )
    finally:
        progress.close()
    out = _out(args)
    rate = outcome.ran / outcome.wall_time_s if outcome.wall_time_s > 0 else 0.0
    print(
        f"{scenario.name}: {len(controllers)} controllers x {args.starts} starts = "
        f"{outcome.total_runs} runs in {args.out}; starts accepted "
        f"{100 * outcome.acceptance_rate:.1f} % of draws "
        f"({outcome.details['starts']} of {outcome.details['candidates_drawn']})",
        file=out,
    )
    print(
        f"  ran {outcome.ran} runs in {outcome.wall_time_s:.1f} s ({rate:.2f} runs/s)"
        + (f", {outcome.skipped} already done" if outcome.skipped else "")
        + (
            "; statuses: " + ", ".join(f"{k} {v}" for k, v in sorted(outcome.counts.items()))
            if outcome.counts
            else ""
        ),
        file=out,
    )
    for msg in outcome.failed:
        print(f"  failed: {msg}", file=out)
    print(f"  statistics: vservo campaign summary {args.out}", file=out)
    if args.json:
        write_json(
            {
                "out_dir": args.out,
                "scenario": scenario.name,
                "controllers": list(controllers),
                "starts": args.starts,
                "runs_total": outcome.total_runs,
                "runs_ran": outcome.ran,
                "runs_skipped": outcome.skipped,
                "status_counts": dict(outcome.counts),
                "acceptance_rate": outcome.acceptance_rate,
                "candidates_drawn": outcome.details["candidates_drawn"],
                "wall_time_s": outcome.wall_time_s,
                "failed_chunks": list(outcome.failed),
            },
            args.json,
        )
    return EXIT_TASK_FAILED if outcome.failed else EXIT_OK


def summary_of(out_dir: Path) -> tuple[dict[str, Any], list[dict[str, Any]], Sequence[str]]:
    """``(summary JSON, derived rows, controllers)`` of a campaign directory."""
    from vservo.campaign.export import campaign_scenario
    from vservo.campaign.store import read_manifest, read_results
    from vservo.campaign.summary import derived, summarize

    manifest = read_manifest(out_dir)
    params = manifest["params"]
    rows = read_results(out_dir).to_pylist()
    scenario, _ = campaign_scenario(manifest)
    controllers = params["controllers"]
    summary = summarize(rows, controllers, total_runs=int(manifest["n_runs"]))
    summary = {
        "dir": str(out_dir),
        "scenario": scenario.name,
        "starts": params["starts"],
        "start_spread_deg": params["start_spread_deg"],
        "errors": params["errors"]["name"],
        "seed": params["seed"],
        "acceptance_rate": manifest["plan"]["acceptance_rate"],
        **summary,
    }
    return summary, derived(rows, scenario), controllers


def cmd_summary(args: argparse.Namespace) -> int:
    from vservo.campaign.summary import format_summary
    from vservo.cli.report import check_html_output

    html_out = check_html_output(args.html) if args.html else None
    out_dir = Path(args.dir)
    summary, rows, controllers = summary_of(out_dir)
    out = _out(args)
    state = "complete" if summary["complete"] else "INCOMPLETE"
    print(
        f"{summary['scenario']}: {summary['runs_done']}/{summary['runs_total']} runs ({state}), "
        f"{summary['starts']} starts within +-{summary['start_spread_deg']:g} deg "
        f"(accepted {100 * summary['acceptance_rate']:.1f} % of draws), errors "
        f"{summary['errors']}, seed {summary['seed']}",
        file=out,
    )
    print(format_summary(summary), file=out)
    if args.plots:
        from vservo.report.campaign_figures import plot_campaign

        paths = plot_campaign(rows, controllers, args.plots)
        print(f"figures: {len(paths)} PNG files in {args.plots}", file=out)
    if args.json:
        write_json(summary, args.json)
    if html_out is not None:
        from vservo.cli.report import write_campaign_report

        size = write_campaign_report(out_dir, html_out)
        print(f"report: {html_out} ({size / 1e6:.2f} MB)", file=out)
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from vservo.campaign.export import export_run

    controller, dest = export_run(Path(args.dir), args.run, Path(args.out))
    print(
        f"wrote {dest} (run {args.run}, controller {controller}); reproduce it with: "
        f"vservo simulate {dest} --controller {controller}"
    )
    return EXIT_OK
