"""``dsip report RESULTS``: the summary of a campaign's results (dsip_ros.campaign.report).

RESULTS is a ``results.parquet`` or ``results.csv`` written by ``dsip experiments``, or the
campaign's output directory (several may be given: their rows are put together). Prints the
markdown summary and writes ``summary.md``, ``summary.csv`` and ``figures/*.png|svg`` under
``--out`` (default ``<first RESULTS directory>/report``). Rows of different commits are refused
unless ``--allow-mixed-commits``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("report", help="a campaign's summary: tables with intervals, figures")
    p.add_argument("results", nargs="+", type=Path, metavar="RESULTS",
                   help="results.parquet, results.csv or a campaign output directory")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where summary.md, summary.csv and figures/ go (default RESULTS_DIR/report)")
    p.add_argument("--allow-mixed-commits", action="store_true",
                   help="summarise rows that ran from different commits together")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dsip_ros.campaign.report import ReportError, combine, write_report
    from dsip_ros.campaign.results import TIMESERIES_PARQUET, read_results
    from dsip_ros.cli import CliError

    frames, series = [], []
    for path in args.results:
        try:
            frames.append(read_results(path))
        except (OSError, ValueError) as exc:
            raise CliError(f"cannot read results {path}: {exc}") from exc
        ts = (path if path.is_dir() else path.parent) / TIMESERIES_PARQUET
        if ts.exists():
            import pandas as pd

            series.append(pd.read_parquet(ts))
    first = args.results[0]
    out = args.out or (first if first.is_dir() else first.parent) / "report"
    timeseries = None
    if series:
        import pandas as pd

        timeseries = pd.concat(series, ignore_index=True)
    try:
        df = combine(frames)
        text, files = write_report(df, out, allow_mixed_commits=args.allow_mixed_commits,
                                   sources=[str(p) for p in args.results], figures=not args.no_figures,
                                   timeseries=timeseries)
    except ReportError as exc:
        raise CliError(str(exc)) from exc
    print(text)
    print(f"wrote {len(files)} files under {out}")
    return 0
