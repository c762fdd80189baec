"""`build_report`: read every run log of a results directory and write Table 2, CSV and plots.

A results directory holds one directory per run, `<results_dir>/<run_id>/run.mcap`. Runs are
read in sorted run-id order. A log that cannot be read at all (not MCAP, unreadable, no usable
config) is skipped with a warning; a truncated or damaged log is used for what the salvaging
reader recovers and marked "(partial)". The report reads logs only: it never imports training
code.
"""

from __future__ import annotations

import os
import sys
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from iamx.report.files import write_text_atomic
from iamx.report.metrics import ReportError, RunMetrics, compute_metrics, run_config
from iamx.report.plots import RunCurves, run_curves, write_plots
from iamx.report.table import aggregate_markdown, runs_csv, runs_markdown, table2_markdown
from iamx.runlog import RunLog, RunLogFileError, read_run_log

RUN_LOG_NAME = "run.mcap"

Warn = Callable[[str], None]


def warn_to_stderr(message: str) -> None:
    """The default warning sink: one line on stderr."""
    print(f"iamx report: warning: {message}", file=sys.stderr)


@dataclass(frozen=True)
class LoadedRun:
    """One readable run.

    Attributes:
        run_id: the run directory's name.
        log: the (possibly partial) run log.
        metrics: its per-run metrics.
        curves: its learning curves.
    """

    run_id: str
    log: RunLog
    metrics: RunMetrics
    curves: RunCurves


@dataclass(frozen=True)
class LoadResult:
    """The runs of a results directory.

    Attributes:
        runs: readable runs, in run-id order.
        skipped: (run_id, reason) of each run whose log could not be used at all.
        warnings: every warning issued while loading (skips, partial logs, duplicate seeds).
    """

    runs: list[LoadedRun]
    skipped: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _read(path: Path, run_id: str, paper_compat: bool) -> LoadedRun:
    """Raises RunLogFileError or ReportError for a log that cannot be used at all."""
    log = read_run_log(path)
    metrics = compute_metrics(log, run_id, paper_compat=paper_compat)
    curves = run_curves(log, run_config(log), paper_compat=paper_compat)
    return LoadedRun(run_id, log, metrics, curves)


def load_runs(
    results_dir: str | os.PathLike[str],
    *,
    paper_compat: bool = False,
    on_warning: Warn | None = warn_to_stderr,
) -> LoadResult:
    """Read every `*/run.mcap` under `results_dir` (sorted), salvaging partial logs.

    Unusable logs are skipped and reported through `on_warning` (and in the result); so are
    partial logs (used) and duplicate (algorithm, map, seed) runs (both kept). Raises ReportError
    if `results_dir` is not a directory.
    """
    root = Path(results_dir)
    if not root.is_dir():
        raise ReportError(f"results directory {os.fspath(root)!r} does not exist or is not one")
    result = LoadResult([])

    def warn(message: str) -> None:
        result.warnings.append(message)
        if on_warning is not None:
            on_warning(message)

    seen: dict[tuple[str, str, int], str] = {}
    for path in sorted(root.glob(f"*/{RUN_LOG_NAME}")):
        run_id = path.parent.name
        try:
            run = _read(path, run_id, paper_compat)
        except RunLogFileError as exc:
            result.skipped.append((run_id, f"run log {exc.problem}"))
            warn(f"skipping run {run_id!r}: {exc}")
            continue
        except ReportError as exc:
            result.skipped.append((run_id, f"run log {exc}"))
            warn(f"skipping run {run_id!r}: run log {os.fspath(path)!r} {exc}")
            continue
        m = run.metrics
        if not m.complete:
            warn(
                f"run {run_id!r} has a partial log ({m.error}); using its {len(run.log.messages)} "
                f"readable messages, up to step {m.steps} of {m.total_steps}"
            )
        key = (m.algo, m.map, m.seed)
        if key in seen:
            warn(
                f"runs {seen[key]!r} and {run_id!r} are both {m.algo} on {m.map} with seed "
                f"{m.seed}; both are counted"
            )
        seen.setdefault(key, run_id)
        result.runs.append(run)
    if not result.runs:
        warn(f"no readable run logs (*/{RUN_LOG_NAME}) under {os.fspath(root)!r}")
    return result


def summarize_run(run_dir: str | os.PathLike[str], *, paper_compat: bool = False) -> RunMetrics:
    """Per-run metrics of one run directory (or its `run.mcap`): `iamx summary RUN_DIR`.

    Raises RunLogFileError (missing / not MCAP) or ReportError (no usable config).
    """
    path = Path(run_dir)
    log_path = path / RUN_LOG_NAME if path.is_dir() else path
    run_id = log_path.parent.name
    return compute_metrics(read_run_log(log_path), run_id, paper_compat=paper_compat)


def _link(target: Path, base: Path) -> str:
    """A relative, percent-encoded markdown link from directory `base` to `target`."""
    rel = Path(os.path.relpath(target.resolve(), base.resolve())).as_posix()
    return urllib.parse.quote(rel)


_FIGURE_TITLES = {
    "returns.png": "Training episode return vs global step",
    "mr_returns.png": "Masking-removed (MR) evaluation return vs global step",
    "approx_kl.png": "Approx KL vs global step",
}


def report_markdown(
    loaded: LoadResult,
    *,
    plots: list[Path] | None = None,
    link_base: Path | None = None,
    paper_compat: bool = False,
    timestamp: str | None = None,
) -> str:
    """The markdown report of `loaded`: Table 2, aggregate, figures, runs, skipped runs."""
    metrics = [r.metrics for r in loaded.runs]
    mode = (
        "paper-compat (the reference analysis quirks of SPEC D: t_solve = 0 when never solved, "
        "one MR episode per update in the training curve, MR rows reuse the training t_first)"
        if paper_compat
        else 'default (principled: "never" for unsolved runs, training and MR episodes kept apart)'
    )
    lines = ["# iamx report", ""]
    if timestamp is not None:
        lines += [f"Generated {timestamp}.", ""]
    partial = sum(not m.complete for m in metrics)
    lines += [
        f"{len(metrics)} runs ({partial} partial), {len(loaded.skipped)} skipped. Mode: {mode}.",
        "",
    ]
    if metrics:
        lines += ["## Table 2", "", table2_markdown(metrics)]
        lines += ["## Aggregate over maps", "", aggregate_markdown(metrics)]
    else:
        lines += ["No readable runs.", ""]
    if plots:
        base = link_base if link_base is not None else Path.cwd()
        lines += ["## Learning curves", ""]
        for path in plots:
            lines += [f"![{_FIGURE_TITLES.get(path.name, path.stem)}]({_link(path, base)})", ""]
    if metrics:
        lines += ["## Runs", "", runs_markdown(metrics)]
    if loaded.skipped:
        lines += ["## Skipped runs", ""]
        lines += [f"- `{run_id}`: {reason}" for run_id, reason in loaded.skipped]
        lines.append("")
    return "\n".join(lines).rstrip("\n") + "\n"


def build_report(
    results_dir: str | os.PathLike[str],
    out_md: str | os.PathLike[str] | None = None,
    plots_dir: str | os.PathLike[str] | None = None,
    paper_compat: bool = False,
    fmt: Literal["md", "csv"] = "md",
    *,
    on_warning: Warn | None = warn_to_stderr,
    timestamp: str | None = None,
) -> str:
    """Build the report of every run under `results_dir` and return its text.

    Args:
        results_dir: directory of run directories, each holding a `run.mcap`.
        out_md: if given, the text is also written there (atomically), markdown or CSV.
        plots_dir: where to write the PNG figures (`plots.write_plots`). If None, they go next
            to `out_md` for a markdown report written to a file, and are not drawn otherwise.
            Markdown links them relative to `out_md`'s directory (or the working directory).
        paper_compat: reproduce the reference analysis quirks (SPEC D; `compute_metrics`).
        fmt: "md" for the markdown report, "csv" for the raw per-run numbers
            (`table.runs_csv`: one row per run and episode kind, no wall-clock columns).
        on_warning: called with each warning (unusable logs skipped, partial logs used,
            duplicate seeds); defaults to one line on stderr, None to stay silent.
        timestamp: a line "Generated <timestamp>." in the markdown; none by default, so the
            report is a deterministic function of the logs.

    Raises ReportError if `results_dir` is not a directory, ValueError for an unknown `fmt`.
    """
    if fmt not in ("md", "csv"):
        raise ValueError(f"expected fmt 'md' or 'csv', got {fmt!r}")
    loaded = load_runs(results_dir, paper_compat=paper_compat, on_warning=on_warning)
    out = Path(out_md) if out_md is not None else None
    if plots_dir is None and fmt == "md" and out is not None:
        plots_dir = out.parent
    plots = write_plots([r.curves for r in loaded.runs], plots_dir) if plots_dir is not None else []
    if fmt == "csv":
        text = runs_csv([r.metrics for r in loaded.runs])
    else:
        text = report_markdown(
            loaded,
            plots=plots,
            link_base=out.parent if out is not None else None,
            paper_compat=paper_compat,
            timestamp=timestamp,
        )
    if out is not None:
        write_text_atomic(out, text)
    return text
