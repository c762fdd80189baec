"""`build_report`: read every run log of one or more results directories and write Table 2, CSV
and plots.

A results directory holds one directory per run, `<results_dir>/<run_id>/run.mcap`. Runs are
read in sorted run-id order, folder after folder. A log that cannot be read at all (not MCAP,
unreadable, no usable config) is skipped with a warning; a truncated or damaged log is used for
what the salvaging reader recovers and marked "(partial)". The report reads the logs and, beside
them, only plain files a sweep and its trainer write (manifest.json, progress.json, whether
policy.pt is there): it never imports training code.

Several results folders (e.g. one per map: `results/paper-4x4 results/paper-10x10`) make one
report: one Table 2 over all their maps, one CSV with a column naming each run's folder, and
figures with a panel per map. A folder and its rerun may be given together: a run id held by
two folders is one run, taken from the folder whose copy has the run's final policy
(`policy.pt`), else from the later folder on the command line, or from the folder `prefer`
names (`iamx report --prefer FOLDER`); the report says which copy it took (`Duplicate`). Two
copies that are different runs (another algorithm, map, seed or length) are refused unless
`prefer` chooses.

The "map" of a run is its environment (`metrics.EnvInfo`, from the log's `/run/config`): a μRTS
map or any other env (a gymnasium id). Runs of one environment whose logs disagree on its
thresholds are warned about: their t_solve / t_first are not comparable. The IQM pools runs only
within an environment, on raw returns; `normalize="threshold"` (`iamx report --normalize
threshold`) adds an IQM pooled over environments, each run's return divided by its environment's
solve threshold.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
import urllib.parse
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from iamx.report.files import read_text_argument, write_text_atomic
from iamx.report.metrics import (
    ReportError,
    RunMetrics,
    compute_metrics,
    gap_text,
    run_config,
)
from iamx.report.plots import RunCurves, run_curves, write_plots
from iamx.report.reference import Reference, read_reference
from iamx.report.table import (
    across_maps_markdown,
    check_normalize,
    headline_markdown,
    iqm_markdown,
    pooled_iqm_markdown,
    runs_csv,
    runs_markdown,
    table2_markdown,
)
from iamx.runlog import RunLog, RunLogFileError, read_run_log
from iamx.runlog.progress import read_progress

RUN_LOG_NAME = "run.mcap"

Warn = Callable[[str], None]
PathLike = str | os.PathLike[str]
_RESULTS_HINT = f"a folder of run folders, each holding a {RUN_LOG_NAME}, e.g. results/paper-4x4"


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
        source: the label of the results folder it was read from (`folder_labels`).
    """

    run_id: str
    log: RunLog
    metrics: RunMetrics
    curves: RunCurves
    source: str = ""


@dataclass(frozen=True)
class Duplicate:
    """A run id held by several results folders, and the copy the report takes.

    Attributes:
        run_id: the run id.
        source: the label of the folder whose copy is taken.
        others: the labels of the folders whose copies are left out, in command-line order.
        reason: why that copy: "prefer" (the folder `prefer` names), "policy" (only it has the
            run's final policy, `policy.pt`) or "later" (the later folder on the command line,
            when the copies are alike in that).
    """

    run_id: str
    source: str
    others: tuple[str, ...]
    reason: Literal["prefer", "policy", "later"]


@dataclass(frozen=True)
class LoadResult:
    """The runs of one or more results directories.

    Attributes:
        runs: readable runs, in run-id order (folder after folder).
        skipped: (run_id, reason) of each run whose log could not be used at all; over several
            folders the run id is prefixed with its folder's label ("paper-4x4/on-piam__4x4__s1").
        warnings: every warning issued while loading (skips, partial logs, duplicate seeds).
        folders: (label, path) of each results folder read, in the order given.
        duplicates: each run id held by several folders, and which copy is in `runs`.
        left_out: the copies of those runs that are not in `runs` (their folder's grid
            progress still counts them).
        pending: runs left out of `runs` because their log is not finished (still training,
            or cut off: `without_unfinished`); their folder's grid progress counts them partial.
    """

    runs: list[LoadedRun]
    skipped: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    folders: list[tuple[str, Path]] = field(default_factory=list)
    duplicates: list[Duplicate] = field(default_factory=list)
    left_out: list[LoadedRun] = field(default_factory=list)
    pending: list[LoadedRun] = field(default_factory=list)

    @property
    def sources(self) -> dict[str, str] | None:
        """run_id -> folder label over several folders; None for one (its tables need none)."""
        if len(self.folders) < 2:
            return None
        return {r.run_id: r.source for r in self.runs}


# ------------------------------------------------------------------------------------------------
# Checking the paths given, before anything is read or written


def _run_logs(root: Path) -> list[Path]:
    return sorted(root.glob(f"*/{RUN_LOG_NAME}"))


def check_results_dir(results_dir: PathLike, *, require_runs: bool = False) -> Path:
    """`results_dir` as a Path; ReportError if it does not exist, is not a folder, or (with
    `require_runs`) holds no run folder with a `run.mcap`."""
    root = Path(results_dir)
    shown = os.fspath(results_dir)
    if not root.exists():
        raise ReportError(f"results folder {shown!r} does not exist (expected {_RESULTS_HINT})")
    if not root.is_dir():
        raise ReportError(
            f"results folder {shown!r} is a file, not a folder (expected {_RESULTS_HINT})"
        )
    if require_runs and not _run_logs(root):
        hint = ""
        if (root / RUN_LOG_NAME).is_file():
            hint = f"; it is one run's folder: iamx summary {shown} shows it"
        raise ReportError(
            f"results folder {shown!r} holds no runs: no */{RUN_LOG_NAME} in it (expected "
            f"{_RESULTS_HINT}){hint}"
        )
    return root


def folder_labels(paths: Sequence[PathLike]) -> list[str]:
    """How tables name each results folder: its last path component, or the path as given when
    two folders share that name."""
    names = [Path(p).resolve().name or os.fspath(p) for p in paths]
    if len(set(names)) == len(names):
        return names
    return [os.fspath(p) for p in paths]


def check_results_dirs(
    results_dirs: Sequence[PathLike], *, require_runs: bool = False, unique_run_ids: bool = True
) -> list[tuple[str, Path]]:
    """(label, path) of each results folder (`check_results_dir`, `folder_labels`).

    ReportError for an empty list, a folder given twice, or (with `unique_run_ids`) a run id
    held by two folders, naming both (a report over several folders identifies runs by id; a
    comparison of folders, which pairs up the same runs, passes False).
    """
    if not results_dirs:
        raise ReportError("no results folder given (expected at least one, e.g. results/paper-4x4)")
    roots = [check_results_dir(d, require_runs=require_runs) for d in results_dirs]
    seen_dirs: dict[Path, PathLike] = {}
    for given, root in zip(results_dirs, roots, strict=True):
        resolved = root.resolve()
        if resolved in seen_dirs:
            raise ReportError(
                f"results folder {os.fspath(given)!r} is given twice (also as "
                f"{os.fspath(seen_dirs[resolved])!r}); name each folder once"
            )
        seen_dirs[resolved] = given
    if unique_run_ids:
        owner: dict[str, Path] = {}
        for root in roots:
            for log in _run_logs(root):
                run_id = log.parent.name
                if run_id in owner:
                    first, second = owner[run_id] / run_id, root / run_id
                    raise ReportError(
                        f"run id {run_id!r} is in two results folders: {os.fspath(first)!r} and "
                        f"{os.fspath(second)!r}; a report over several folders needs distinct "
                        f"run ids (to set two sweeps of the same runs side by side: iamx compare)"
                    )
                owner[run_id] = root
    return list(zip(folder_labels(results_dirs), roots, strict=True))


def check_output_file(path: PathLike, name: str = "out_md") -> Path:
    """`path` as a Path; ReportError if it names an existing folder, or a folder to create
    where a file already is. `name` is how the message names the argument ("--out")."""
    target = Path(path)
    if target.is_dir():
        raise ReportError(
            f"{name} {os.fspath(path)!r} is an existing folder; expected a file to write, e.g. "
            f"{os.fspath(target / 'REPORT.md')!r}"
        )
    _check_parents(target, name)
    return target


def check_output_dir(path: PathLike, name: str = "plots_dir") -> Path:
    """`path` as a Path; ReportError if it names an existing file (a folder is created if
    missing). `name` is how the message names the argument ("--plots")."""
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise ReportError(
            f"{name} {os.fspath(path)!r} is an existing file; expected a folder for the figures "
            f"(it is created if missing)"
        )
    _check_parents(target, name)
    return target


@dataclass(frozen=True)
class Notes:
    """A markdown file of the author's own reading of a report's tables (`iamx report --notes`):
    `path` as given, for the report to name its source, and `text` as read."""

    path: str
    text: str


def read_notes(path: PathLike, name: str = "notes") -> Notes:
    """The notes file at `path`, read as UTF-8; ReportError, naming `name` ("--notes"), if it is
    missing, a folder, unreadable or not text. Read before anything is written, so that a bad
    notes file costs no report."""
    shown, text = read_text_argument(path, name, "; expected a markdown file to include")
    return Notes(shown, text)


_HEADING = re.compile(r"(#{1,6})(?=\s|$)")


def _nested(text: str) -> list[str]:
    """`text`'s lines with its markdown headings moved down so that its shallowest is "###"
    (one under the report's "## Notes"), each keeping its place below the others (at most
    "######"); a "#" in fenced code is left as it is. So the notes' own sections nest under the
    report's Notes instead of standing beside its tables."""
    lines = text.rstrip("\n").split("\n")
    fenced = False
    headings: dict[int, int] = {}  # line index -> heading level
    for i, line in enumerate(lines):
        if line.lstrip().startswith(("```", "~~~")):
            fenced = not fenced
        elif not fenced and (m := _HEADING.match(line)):
            headings[i] = len(m.group(1))
    if not headings:
        return lines
    shift = max(0, 3 - min(headings.values()))
    for i, level in headings.items():
        lines[i] = "#" * min(6, level + shift) + lines[i][level:]
    return lines


def _check_parents(target: Path, name: str) -> None:
    for parent in target.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ReportError(
                    f"{name} {os.fspath(target)!r} cannot be created: {os.fspath(parent)!r} is a "
                    f"file, not a folder"
                )
            return


def _read(path: Path, run_id: str, paper_compat: bool, source: str) -> LoadedRun:
    """Raises RunLogFileError or ReportError for a log that cannot be used at all."""
    log = read_run_log(path)
    metrics = compute_metrics(log, run_id, paper_compat=paper_compat)
    curves = run_curves(log, run_config(log), paper_compat=paper_compat)
    return LoadedRun(run_id, log, metrics, curves, source)


def env_warnings(metrics: Sequence[RunMetrics]) -> list[str]:
    """One warning per environment whose runs record different kinds or thresholds: their
    t_solve / t_first count different things, and a normalized return divides each by its own."""
    by_env: dict[str, dict[tuple[str, float | None, float | None], list[str]]] = {}
    for m in metrics:
        key = (m.env.kind, m.env.solve_threshold, m.env.first_threshold)
        by_env.setdefault(m.map, {}).setdefault(key, []).append(m.run_id)
    out = []
    for name, variants in by_env.items():
        if len(variants) < 2:
            continue
        parts = "; ".join(
            f"{kind}, solve {_threshold(solve)}, first {_threshold(first)}: "
            f"{_runs(len(ids))} (e.g. {ids[0]!r})"
            for (kind, solve, first), ids in variants.items()
        )
        out.append(
            f"runs of environment {name!r} differ in kind or thresholds ({parts}); their "
            f"t_solve / t_first are not comparable, and all are counted"
        )
    return out


def _threshold(value: float | None) -> str:
    return "none" if value is None else f"{value:g}"


def load_runs(
    results_dir: str | os.PathLike[str],
    *,
    paper_compat: bool = False,
    on_warning: Warn | None = warn_to_stderr,
    check_envs: bool = True,
) -> LoadResult:
    """Read every `*/run.mcap` under `results_dir` (sorted), salvaging partial logs.

    Unusable logs are skipped and reported through `on_warning` (and in the result); so are
    partial logs (used), duplicate (algorithm, map, seed) runs (both kept) and, with
    `check_envs`, runs of one environment with different thresholds (`env_warnings`). Raises
    ReportError if `results_dir` does not exist or is not a directory.
    """
    root = check_results_dir(results_dir)
    label = folder_labels([results_dir])[0]
    result = LoadResult([], folders=[(label, root)])

    def warn(message: str) -> None:
        result.warnings.append(message)
        if on_warning is not None:
            on_warning(message)

    seen: dict[tuple[str, str, int], str] = {}
    for path in _run_logs(root):
        run_id = path.parent.name
        try:
            run = _read(path, run_id, paper_compat, label)
        except RunLogFileError as exc:
            result.skipped.append((run_id, f"run log {exc.problem}"))
            warn(f"skipping run {run_id!r}: {exc}")
            continue
        except ReportError as exc:
            result.skipped.append((run_id, f"run log {exc}"))
            warn(f"skipping run {run_id!r}: run log {os.fspath(path)!r} {exc}")
            continue
        if run.metrics.complete and _stopped_short(path.parent):
            run = dataclasses.replace(run, metrics=dataclasses.replace(run.metrics, stopped=True))
        m = run.metrics
        if not m.complete:
            warn(
                f"run {run_id!r} has a partial log ({m.error}); using its {len(run.log.messages)} "
                f"readable messages, up to step {m.steps} of {m.total_steps}"
            )
        if m.missing_updates:
            warn(
                f"run {run_id!r} {gap_text(m.missing_updates)}: their episodes are not in it, "
                f"so its t_first and t_solve may be late"
            )
        key = (m.algo, m.map, m.seed)
        if key in seen:
            warn(
                f"runs {seen[key]!r} and {run_id!r} are both {m.algo} on {m.map} with seed "
                f"{m.seed}; both are counted"
            )
        seen.setdefault(key, run_id)
        result.runs.append(run)
    if check_envs:
        for message in env_warnings([r.metrics for r in result.runs]):
            warn(message)
    if not result.runs:
        warn(f"no readable run logs (*/{RUN_LOG_NAME}) under {os.fspath(root)!r}")
    return result


def without_unfinished(loaded: LoadResult) -> LoadResult:
    """`loaded` with each run that has not trained to its end (`RunMetrics.finished`: a sweep's
    run still training, one stopped by a signal before its last step, or one cut off) moved
    from `runs` to `pending` (`iamx report --finished-only`): a report over a grid that is
    partly done then shows only what finished, and names the rest as pending, instead of mixing
    a run's mid-training returns with its seeds' final ones."""
    done = [r for r in loaded.runs if r.metrics.finished]
    pending = [r for r in loaded.runs if not r.metrics.finished]
    return dataclasses.replace(loaded, runs=done, pending=[*loaded.pending, *pending])


def pending_markdown(loaded: LoadResult) -> str:
    """The "Pending runs" list: each run left out by `without_unfinished`, and how far its log
    reaches."""
    lines = [
        "Left out of every table and figure (`--finished-only`): they have not trained to their "
        "last step (still training, stopped before it, or cut off), so their returns are not yet "
        "final ones.",
        "",
    ]
    several = len(loaded.folders) > 1
    for run in loaded.pending:
        name = f"{run.source}/{run.run_id}" if several else run.run_id
        m = run.metrics
        lines.append(f"- `{name}`: its log reaches step {m.steps:,} of {m.total_steps:,}")
    return "\n".join(lines) + "\n"


def _stopped_short(run_dir: Path) -> bool:
    """True if the trainer's progress.json in `run_dir` puts the run short of its total steps:
    a run stopped by a signal, whose log closed cleanly mid-run. False where there is none, or
    it cannot be read: then the log alone decides, as for a log copied out of its folder."""
    progress = read_progress(run_dir)
    return progress is not None and progress.step < progress.total_steps


POLICY_NAME = "policy.pt"
"""A run's final policy, written when training ends (iamx.learn); only its presence is read."""


def check_prefer(prefer: Sequence[PathLike], folders: Sequence[tuple[str, Path]]) -> list[str]:
    """The labels of the folders `prefer` names (each a path given, or its label); ReportError
    for one that is not among the results folders."""
    labels = []
    for given in prefer:
        resolved = Path(given).resolve()
        match = [label for label, root in folders if root.resolve() == resolved or label == given]
        if not match:
            shown = ", ".join(os.fspath(root) for _, root in folders)
            raise ReportError(
                f"--prefer {os.fspath(given)!r} is not one of the results folders given "
                f"(expected one of: {shown})"
            )
        labels.append(match[0])
    return labels


def _same_run(a: RunMetrics, b: RunMetrics) -> bool:
    return (a.algo, a.map, a.seed, a.total_steps) == (b.algo, b.map, b.seed, b.total_steps)


def _describe(m: RunMetrics) -> str:
    return f"{m.algo} on {m.map}, seed {m.seed}, {m.total_steps} steps"


def choose_copy(
    copies: Sequence[LoadedRun], roots: dict[str, Path], prefer: Sequence[str] = ()
) -> tuple[LoadedRun, Literal["prefer", "policy", "later"]]:
    """Which of a run id's readable copies (in command-line order of their folders) a report
    takes, and why: the first folder of `prefer` holding one; else the one copy with the run's
    final policy (`policy.pt`); else, when several or none have it, the later folder's.

    Raises ReportError when the copies are different runs (another algorithm, map, seed or
    number of training steps) and `prefer` does not choose: no rule can say which is meant."""
    for label in prefer:
        for copy in copies:
            if copy.source == label:
                return copy, "prefer"
    first = copies[0]
    for other in copies[1:]:
        if not _same_run(first.metrics, other.metrics):
            a, b = roots[first.source] / first.run_id, roots[other.source] / other.run_id
            raise ReportError(
                f"run id {first.run_id!r} names two different runs: {os.fspath(a)!r} "
                f"({_describe(first.metrics)}) and {os.fspath(b)!r} ({_describe(other.metrics)}); "
                f"--prefer FOLDER takes one of them (to set the two side by side: iamx compare)"
            )
    with_policy = [c for c in copies if (roots[c.source] / c.run_id / POLICY_NAME).is_file()]
    if len(with_policy) == 1:
        return with_policy[0], "policy"
    return copies[-1], "later"


def load_results(
    results_dirs: PathLike | Sequence[PathLike],
    *,
    paper_compat: bool = False,
    on_warning: Warn | None = warn_to_stderr,
    require_runs: bool = False,
    prefer: Sequence[PathLike] = (),
) -> LoadResult:
    """`load_runs` over one or more results folders, checked first (`check_results_dirs`: each
    must exist and be given once; with `require_runs` each must hold a run, and some run log
    must be readable).

    Over several folders each warning starts with its folder's label, skipped runs are named
    "label/run_id", and runs of the same (algorithm, map, seed) under different run ids are
    warned about (both are counted). A run id in several folders is one run: `choose_copy`
    takes one copy (`prefer`: folders, as given or by label, whose copies win), recorded in
    `LoadResult.duplicates`. Raises ReportError for a folder that fails the checks, a `prefer`
    that is not one of them, or a run id whose copies are different runs (`choose_copy`).
    """
    dirs = [results_dirs] if isinstance(results_dirs, (str, os.PathLike)) else list(results_dirs)
    folders = check_results_dirs(dirs, require_runs=require_runs, unique_run_ids=False)
    preferred = check_prefer(prefer, folders)
    if len(folders) == 1:
        one = load_runs(dirs[0], paper_compat=paper_compat, on_warning=on_warning)
        return _with_runs(one, dirs) if require_runs else one
    result = LoadResult([], folders=folders)

    def warn(message: str) -> None:
        result.warnings.append(message)
        if on_warning is not None:
            on_warning(message)

    read: list[LoadedRun] = []
    for label, root in folders:
        part = load_runs(
            root,
            paper_compat=paper_compat,
            on_warning=lambda message, label=label: warn(f"{label}: {message}"),
            check_envs=False,  # over all folders below
        )
        read += [LoadedRun(r.run_id, r.log, r.metrics, r.curves, label) for r in part.runs]
        result.skipped.extend((f"{label}/{run_id}", reason) for run_id, reason in part.skipped)
    copies: dict[str, list[LoadedRun]] = {}
    for run in read:
        copies.setdefault(run.run_id, []).append(run)
    roots = dict(folders)
    taken: dict[str, LoadedRun] = {}
    for run_id, group in copies.items():
        if len(group) == 1:
            continue
        chosen, reason = choose_copy(group, roots, preferred)
        taken[run_id] = chosen
        others = tuple(c.source for c in group if c is not chosen)
        result.duplicates.append(Duplicate(run_id, chosen.source, others, reason))
        result.left_out.extend(c for c in group if c is not chosen)
    seen: dict[tuple[str, str, int], LoadedRun] = {}
    for run in read:
        if taken.get(run.run_id, run) is not run:
            continue
        m = run.metrics
        first = seen.setdefault((m.algo, m.map, m.seed), run)
        if first is not run:
            warn(
                f"runs {first.source}/{first.run_id} and {run.source}/{run.run_id} are both "
                f"{m.algo} on {m.map} with seed {m.seed}; both are counted"
            )
        result.runs.append(run)
    for message in env_warnings([r.metrics for r in result.runs]):
        warn(message)
    return _with_runs(result, dirs) if require_runs else result


def _with_runs(result: LoadResult, dirs: Sequence[PathLike]) -> LoadResult:
    """`result`, unless not one of its run logs could be read: then a ReportError (a report of
    nothing is not written, as for a folder that holds no run at all)."""
    if not result.runs:
        shown = ", ".join(repr(os.fspath(d)) for d in dirs)
        raise ReportError(
            f"no readable run in {shown}: every run log was skipped (the warnings above say why)"
        )
    return result


_REASONS = {
    "prefer": "as --prefer chooses",
    "policy": f"only that copy has the run's final policy ({POLICY_NAME})",
    "later": "the later folder on the command line",
}


def duplicates_text(loaded: LoadResult) -> str:
    """One short line on the run ids held by several folders and which copy each report row
    uses ("" when none): a folder all of whose runs were replaced is named as a whole, other
    runs one by one."""
    if not loaded.duplicates:
        return ""
    groups: dict[tuple[str, tuple[str, ...], str], list[str]] = {}
    for d in loaded.duplicates:
        groups.setdefault((d.source, d.others, d.reason), []).append(d.run_id)
    held = {label: 0 for label, _ in loaded.folders}
    for run in [*loaded.runs, *loaded.left_out]:
        held[run.source] += 1
    parts = []
    for (source, others, reason), ids in groups.items():
        where = " and ".join(f"`{o}`" for o in others)
        if len(others) == 1 and held[others[0]] == len(ids) > 1:
            what = f"all {_runs(len(ids))} of {where} are"
        elif len(ids) <= 4:
            listed = ", ".join(f"`{i}`" for i in ids)
            what = f"{listed} (also in {where}) {'is' if len(ids) == 1 else 'are'}"
        else:
            what = f"{_runs(len(ids))} of {where} ({', '.join(ids[:3])}, …) are"
        parts.append(f"{what} taken from `{source}`: {_REASONS[reason]}")
    return "Runs in two folders: " + "; ".join(parts) + "."


def summarize_run(run_dir: PathLike, *, paper_compat: bool = False) -> RunMetrics:
    """Per-run metrics of one run directory (or its `run.mcap`): `iamx summary RUN_DIR`.

    Raises ReportError for a path that does not exist or a folder without a `run.mcap`,
    RunLogFileError for a log that is not MCAP or cannot be read, ReportError for a log without
    a usable config.
    """
    path = Path(run_dir)
    shown = os.fspath(run_dir)
    expected = f"expected a run folder holding a {RUN_LOG_NAME}, or the {RUN_LOG_NAME} itself"
    if not path.exists():
        raise ReportError(f"run folder {shown!r} does not exist ({expected})")
    if path.is_dir() and not (path / RUN_LOG_NAME).exists():
        runs = _run_logs(path)
        hint = ""
        if runs:
            hint = (
                f"; it is a results folder of {len(runs)} runs: iamx summary "
                f"{os.fspath(runs[0].parent)} shows one, iamx report {shown} all of them"
            )
        raise ReportError(f"run folder {shown!r} has no {RUN_LOG_NAME} ({expected}){hint}")
    log_path = path / RUN_LOG_NAME if path.is_dir() else path
    run_id = log_path.parent.name
    try:
        return compute_metrics(read_run_log(log_path), run_id, paper_compat=paper_compat)
    except ReportError as e:  # what the log lacks, said of the file that lacks it
        raise ReportError(f"{os.fspath(log_path)}: {e}") from None


def _link(target: Path, base: Path) -> str:
    """A relative, percent-encoded markdown link from directory `base` to `target`."""
    rel = Path(os.path.relpath(target.resolve(), base.resolve())).as_posix()
    return urllib.parse.quote(rel)


_FIGURE_TITLES = {
    "mr_collapse.png": "Trained return beside the MR return, sampled and greedy, per map",
    "returns.png": "Training episode return vs global step",
    "mr_returns.png": "Masking-removed (MR) evaluation return vs global step",
    "approx_kl.png": "Approx KL vs global step",
    "valid_mass.png": "Valid mass I(s) of the unmasked policy vs global step",
    "mr_retention.png": "MR retention (MR return as a share of the trained return, per domain) "
    "vs the hidden fraction, a mark per run",
}


@dataclass(frozen=True)
class GridProgress:
    """How far a results folder's grid has got, from the sweep's `manifest.json` (whose `runs`
    name every run of the grid) and the logs read: "finished" is a run trained to its end
    (`RunMetrics.finished`), "partial" one whose log stops before it (still training, stopped by
    a signal, or cut off), "missing" one without a readable log here (not started, or not
    committed)."""

    label: str
    grid: str
    planned: tuple[str, ...]
    finished: tuple[str, ...]
    partial: tuple[str, ...]

    @property
    def missing(self) -> tuple[str, ...]:
        here = set(self.finished) | set(self.partial)
        return tuple(r for r in self.planned if r not in here)


MANIFEST_NAME = "manifest.json"
"""Written by `iamx sweep` (iamx.runner.manifest); read here as plain JSON, so that the report
imports no runner code."""


def grid_progress(loaded: LoadResult, on_warning: Warn | None = None) -> list[GridProgress]:
    """`GridProgress` of each folder of `loaded` that holds a sweep manifest, in folder order.
    A manifest that cannot be read is warned about and left out; the runs are still reported."""
    out = []
    for label, root in loaded.folders:
        path = root / MANIFEST_NAME
        if not path.is_file():
            continue
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            planned = tuple(data["runs"])
            grid = str(data.get("grid", label))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            if on_warning is not None:
                shown = os.fspath(path)
                on_warning(f"{label}: cannot read {shown!r} ({exc}); its grid progress is left out")
            continue
        # a copy left out for another folder's is still this folder's run
        held = [*loaded.runs, *loaded.left_out, *loaded.pending]
        runs = {r.run_id: r for r in held if r.source == label}
        done = tuple(r for r in planned if r in runs and runs[r].metrics.finished)
        partial = tuple(r for r in planned if r in runs and not runs[r].metrics.finished)
        out.append(GridProgress(label, grid, planned, done, partial))
    return out


_LISTED = 10  # run ids named per folder: a grid not yet started should not fill the page


def grid_progress_markdown(progress: Sequence[GridProgress]) -> str:
    """The "Grid progress" section's table: one row per folder with a manifest."""
    lines = [
        "How much of each folder's grid is in: its sweep's `manifest.json` names every run of "
        "the grid; finished runs trained to their last step, partial ones have a log that stops "
        "before it (still training, stopped, or cut off), missing ones none here (not started, "
        "or not committed).",
        "",
        "| folder | grid | finished | partial | missing | not finished |",
        "|---|---|---:|---:|---:|---|",
    ]
    for p in progress:
        left = [*p.partial, *p.missing]
        shown = ", ".join(left[:_LISTED]) or "–"
        if len(left) > _LISTED:
            shown += f" and {len(left) - _LISTED} more"
        lines.append(
            f"| `{p.label}` | {p.grid} | {len(p.finished)} of {len(p.planned)} | "
            f"{len(p.partial)} | {len(p.missing)} | {shown} |"
        )
    return "\n".join(lines) + "\n"


def _runs(n: int) -> str:
    return "1 run" if n == 1 else f"{n} runs"


def _folders_line(loaded: LoadResult) -> str:
    counts = {label: 0 for label, _ in loaded.folders}
    for run in loaded.runs:
        counts[run.source] += 1
    elsewhere = {label: 0 for label, _ in loaded.folders}
    for run in loaded.left_out:
        elsewhere[run.source] += 1
    return ", ".join(
        f"`{label}` ({n} of its {n + elsewhere[label]} runs; {elsewhere[label]} from another "
        f"folder's copy)"
        if elsewhere[label]
        else f"`{label}` ({_runs(n)})"
        for label, n in counts.items()
    )


def report_markdown(
    loaded: LoadResult,
    *,
    plots: list[Path] | None = None,
    link_base: Path | None = None,
    paper_compat: bool = False,
    timestamp: str | None = None,
    normalize: str | None = None,
    progress: Sequence[GridProgress] | None = None,
    command: str | None = None,
    notes: Notes | None = None,
    reference: Reference | None = None,
    hidden: str | None = None,
    claims: str | None = None,
) -> str:
    """The markdown report of `loaded`: the `command` that made it, the headline (returns per
    map and variant, `headline_markdown`, with the line on runs taken from one of several
    folders), grid progress (`progress`, by default `grid_progress` of `loaded`, silently),
    Table 2 (one table per map; over several maps, Table 2 across maps: its cells one metric
    at a time), IQM per environment (and with `normalize` "threshold", IQM over environments
    of normalized returns), figures, `notes` (the author's reading, verbatim but for its
    headings, nested under "Notes"), runs, skipped runs.

    With `reference` (published values, `read_reference`) the headline, Table 2 and Table 2
    across maps set them beside iamx's. Over several results folders the run list has a column
    naming each run's folder. `hidden`: the hidden-fraction table (`retention.hidden_markdown`),
    placed after the IQM tables; `claims`: the study's claims judged per environment
    (`claims.claims_markdown`), placed after the headline. Runs `loaded.pending` holds
    (`without_unfinished`) are listed under "Pending runs", after the grid progress.
    """
    normalize = check_normalize(normalize)
    metrics = [r.metrics for r in loaded.runs]
    sources = loaded.sources
    mode = (
        "paper-compat (the quirks of the study's own analysis: t_solve = 0 when never solved, "
        "one MR episode per update in the training curve, MR rows reuse the training t_first)"
        if paper_compat
        else 'default (principled: "never" for unsolved runs, training and MR episodes kept apart)'
    )
    lines = ["# iamx report", ""]
    if command is not None:
        lines += [f"Made by `{command}`.", ""]
    if timestamp is not None:
        lines += [f"Generated {timestamp}.", ""]
    if metrics:  # what a reader came for first; the full tables follow
        lines += ["## At a glance", "", headline_markdown(metrics, reference=reference)]
        if loaded.duplicates:
            lines += [duplicates_text(loaded), ""]
        if claims:  # the question a cross-domain report answers, before the tables behind it
            lines += ["## Claims per environment", "", claims]
    partial = sum(not m.finished for m in metrics)
    where = ""
    if sources is not None:
        where = f", from {len(loaded.folders)} results folders: {_folders_line(loaded)}"
    iqm = (
        "per environment on raw returns, and over environments on returns divided by each "
        "environment's solve threshold (normalize: threshold)"
        if normalize == "threshold"
        else "per environment on raw returns, never pooled across environments (normalize: none)"
    )
    waiting = f", {len(loaded.pending)} pending (left out)" if loaded.pending else ""
    lines += [
        f"{_runs(len(metrics))} ({partial} partial), {len(loaded.skipped)} skipped"
        f"{waiting}{where}. "
        f"Mode: {mode}. IQM: {iqm}.",
        "",
    ]
    if notes is not None:
        lines += [
            f"What the tables show, in their author's words: Notes, below (`{notes.path}`).",
            "",
        ]
    if progress is None:
        progress = grid_progress(loaded)
    if progress:
        lines += ["## Grid progress", "", grid_progress_markdown(progress)]
    if loaded.pending:
        lines += ["## Pending runs", "", pending_markdown(loaded)]
    if metrics:
        lines += ["## Table 2", "", table2_markdown(metrics, reference=reference)]
        if len({m.map for m in metrics}) > 1:
            across = across_maps_markdown(metrics, reference=reference)
            lines += ["## Table 2 across maps", "", across]
        lines += ["## IQM per environment", "", iqm_markdown(metrics, normalize=normalize)]
        if normalize == "threshold":
            lines += ["## IQM over environments", "", pooled_iqm_markdown(metrics)]
        if hidden is not None:
            lines += ["## Hidden fraction per environment", "", hidden]
    else:
        lines += ["No readable runs.", ""]
    if plots:
        base = link_base if link_base is not None else Path.cwd()
        lines += ["## Learning curves", ""]
        for path in plots:
            lines += [f"![{_FIGURE_TITLES.get(path.name, path.stem)}]({_link(path, base)})", ""]
    if notes is not None:
        # Written by hand, not computed: the section says where its words come from.
        lines += ["## Notes", "", f"From `{notes.path}`, as written there.", ""]
        lines += [*_nested(notes.text), ""]
    if metrics:
        lines += ["## Runs", "", runs_markdown(metrics, sources)]
    if loaded.skipped:
        lines += ["## Skipped runs", ""]
        lines += [f"- `{run_id}`: {reason}" for run_id, reason in loaded.skipped]
        lines.append("")
    return "\n".join(lines).rstrip("\n") + "\n"


def build_report(
    results_dir: PathLike | Sequence[PathLike],
    out_md: PathLike | None = None,
    plots_dir: PathLike | None = None,
    paper_compat: bool = False,
    fmt: Literal["md", "csv"] = "md",
    *,
    on_warning: Warn | None = warn_to_stderr,
    timestamp: str | None = None,
    require_runs: bool = False,
    normalize: str | None = None,
    command: str | None = None,
    notes: PathLike | Notes | None = None,
    reference: PathLike | Reference | None = None,
    prefer: Sequence[PathLike] = (),
    finished_only: bool = False,
    retention_floor: str = "random",
) -> str:
    """Build the report of every run under `results_dir` (one folder or several) and return it.

    Args:
        results_dir: a directory of run directories, each holding a `run.mcap`, or a sequence of
            such directories (one report over all: module docstring).
        out_md: if given, the text is also written there (atomically), markdown or CSV.
        plots_dir: where to write the PNG figures (`plots.write_plots`). If None, they go next
            to `out_md` for a markdown report written to a file, and are not drawn otherwise.
            Markdown links them relative to `out_md`'s directory (or the working directory).
        paper_compat: reproduce the quirks of the study's analysis (`compute_metrics`).
        fmt: "md" for the markdown report, "csv" for the raw per-run numbers
            (`table.runs_csv`: one row per run and episode kind, no wall-clock columns; over
            several folders a first column names each run's folder).
        on_warning: called with each warning (unusable logs skipped, partial logs used,
            duplicate seeds); defaults to one line on stderr, None to stay silent.
        timestamp: a line "Generated <timestamp>." in the markdown; none by default, so the
            report is a deterministic function of the logs.
        require_runs: refuse a results folder that holds no run (the CLI does); by default
            such a folder gives a report that says "No readable runs."
        normalize: None or "none" (default): the IQM pools runs only within an environment, on
            raw returns; "threshold": the markdown also has an IQM pooled over environments,
            each run's return divided by its environment's solve threshold (`iamx report
            --normalize threshold`). The CSV always holds raw per-run numbers.
        command: the command line that made the report, written under its title (markdown
            only; `iamx report` passes its own), so that a committed report says how to make it
            again.
        notes: a markdown file of the author's reading of the tables (markdown only), included
            under "Notes" after the figures, its headings nested under it (`iamx report
            --notes`), or one already read (`read_notes`). Its links are kept as written, so
            keep it beside `out_md`.
        reference: a file of published values (`reference.read_reference`: TOML or CSV), or
            one already read, set beside iamx's in the headline, Table 2 and Table 2 across
            maps (`iamx report --reference`); in the CSV, columns `ref_<metric>`.
        prefer: results folders (as given, or by label) whose copy of a run id held by several
            folders is taken (`load_results`, `iamx report --prefer`).
        finished_only: leave out every run not trained to its last step (still training,
            stopped before it, or cut off), listing them as pending (`without_unfinished`,
            `iamx report --finished-only`); by default they are used, marked "(partial)".
        retention_floor: the floor MR retention is measured above (`retention.FLOORS`):
            "random" (default), each environment's masked random return, measured here once
            per environment; "worst", the domain's worst run in the report or 0
            (`iamx report --retention-floor`; `iamx.report.retention` says why).

    Raises ReportError, before anything is written, if a results folder does not exist, is a
    file, holds no run (with `require_runs`) or shares a run id with another that is a
    different run (`choose_copy`), if `prefer` is not one of the folders, if `out_md` is an
    existing folder, `plots_dir` an existing file, `notes` not a readable text file or given
    with `fmt` "csv", or `reference` not a valid reference file; ValueError for an unknown
    `fmt` or `normalize`.
    """
    if fmt not in ("md", "csv"):
        raise ValueError(f"expected fmt 'md' or 'csv', got {fmt!r}")
    normalize = check_normalize(normalize)
    out = check_output_file(out_md) if out_md is not None else None
    if plots_dir is not None:
        check_output_dir(plots_dir)
    if notes is not None and fmt != "md":
        raise ReportError("notes go into the markdown report; fmt 'csv' has none")
    read = notes if isinstance(notes, Notes) or notes is None else read_notes(notes)
    published = (
        reference
        if isinstance(reference, Reference) or reference is None
        else read_reference(reference)
    )
    loaded = load_results(
        results_dir,
        paper_compat=paper_compat,
        on_warning=on_warning,
        require_runs=require_runs,
        prefer=prefer,
    )
    if finished_only:
        loaded = without_unfinished(loaded)
    if plots_dir is None and fmt == "md" and out is not None:
        plots_dir = out.parent
    plots = []
    hidden = claims = None
    if plots_dir is not None:
        plots = write_plots(
            [r.curves for r in loaded.runs],
            plots_dir,
            metrics=[r.metrics for r in loaded.runs],
            reference=published,
        )
        # a census (and the random floor's play) per env: only where the figure is drawn, its
        # numbers then tabled too
        from iamx.report.claims import claims_markdown
        from iamx.report.retention import (
            HiddenFractions,
            RandomReturns,
            hidden_markdown,
            measure_retention,
            retention_markdown,
            write_retention,
        )

        fractions = HiddenFractions()
        floors = RandomReturns() if retention_floor == "random" else None
        metrics = [r.metrics for r in loaded.runs]
        how = {"floor": retention_floor, "random": floors}
        plots += filter(None, [write_retention(metrics, plots_dir, fractions, **how)])
        if metrics:
            hidden = hidden_markdown(metrics, fractions, floors)
            measured = measure_retention(metrics, fractions, **how)
            kept = retention_markdown(measured.points, retention_floor, measured.at_floor)
            if kept:
                hidden += "\n## MR retention per environment\n\n" + kept
            claims = claims_markdown(metrics, measured.points, fractions) or None
    if fmt == "csv":
        text = runs_csv([r.metrics for r in loaded.runs], loaded.sources, reference=published)
    else:
        text = report_markdown(
            loaded,
            plots=plots,
            link_base=out.parent if out is not None else None,
            paper_compat=paper_compat,
            timestamp=timestamp,
            normalize=normalize,
            progress=grid_progress(loaded, on_warning),
            command=command,
            notes=read,
            reference=published,
            hidden=hidden,
            claims=claims,
        )
    if out is not None:
        write_text_atomic(out, text)
    return text
