"""Table 2 of the study (markdown), its aggregate over maps, the run list and the per-run CSV.

Rows: one per (algorithm, map), plus an "X-MR" row right after each masked variant (on-piam,
off-piam, co-iam) that has MR evaluation episodes; ordered like the study: by map (by area, so
4x4, 10x10, 16x16, 24x24), then on-piam, off-piam, co-iam, penalty-0.01, penalty-0.1, then any
other algorithm by name. Everything here is a pure function of the `RunMetrics` given, so the
output is deterministic.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

from iamx.report.metrics import LAST_N, MASKED_ALGOS, SOLVE_RETURN, EpisodeMetrics, RunMetrics
from iamx.report.stats import Interval, iqm_ci, mean_std

ALGO_ORDER = ("on-piam", "off-piam", "co-iam", "penalty-0.01", "penalty-0.1")
"""The study's column order of variants (SPEC C); other algorithms follow, by name."""

STD_DDOF = 1
"""Table cells use the sample standard deviation over seeds (Bessel-corrected, ddof = 1): the
seeds are a sample of the seed distribution, and with 4 seeds the population std (ddof = 0) would
understate the spread by a factor sqrt(3/4)."""

VALUE_COLUMNS = ("r_episode", "a_null", "a_busy", "a_owner")
TIME_COLUMNS = ("t_solve", "t_first")
COLUMNS = VALUE_COLUMNS + TIME_COLUMNS
# The word after "k/n" in a time cell: seeds that reached a return >= 40, or > 0.
_REACHED = {"t_solve": "solved", "t_first": "scored"}

CSV_COLUMNS = (
    "run_id",
    "algorithm",
    "map",
    "seed",
    "episodes",
    "n_episodes",
    "r_episode",
    "a_null",
    "a_busy",
    "a_owner",
    "t_first",
    "t_solve",
    "steps",
    "total_steps",
    "complete",
)
"""Columns of `runs_csv`: one row per run and episode kind ("train" / "mr" in `episodes`)."""


def paper_compat_mode(metrics: Sequence[RunMetrics]) -> bool:
    """True if `metrics` were computed in paper-compat mode; ValueError if the modes are mixed.

    Tables take the mode from the metrics rather than from a flag of their own, so a caption can
    never describe a computation other than the one behind the cells.
    """
    modes = {m.paper_compat for m in metrics}
    if len(modes) > 1:
        raise ValueError(
            "expected metrics computed in one mode, found both default and paper-compat ones"
        )
    return modes == {True}


def map_sort_key(name: str) -> tuple[int, int, str]:
    """Maps "HxW" by area (4x4 < 10x10 < 16x16 < 24x24), any other name after them, by name."""
    m = re.fullmatch(r"(\d+)x(\d+)", name)
    return (0, int(m[1]) * int(m[2]), name) if m else (1, 0, name)


def algo_sort_key(name: str) -> tuple[int, str]:
    """The study's variant order (`ALGO_ORDER`), any other algorithm after them, by name."""
    return (ALGO_ORDER.index(name), "") if name in ALGO_ORDER else (len(ALGO_ORDER), name)


@dataclass(frozen=True)
class Row:
    """One row of Table 2: the runs of one algorithm on one map, training or MR episodes.

    Attributes:
        algo: algorithm as in the configs.
        map: map name.
        mr: True for the "X-MR" row (MR evaluation episodes).
        runs: the runs contributing (for an MR row, those with MR episodes), ordered by seed.
    """

    algo: str
    map: str
    mr: bool
    runs: tuple[RunMetrics, ...]

    @property
    def label(self) -> str:
        """ "on-piam" or "on-piam-MR"."""
        return f"{self.algo}-MR" if self.mr else self.algo

    @property
    def partial(self) -> bool:
        """True if a contributing run's log was salvaged from a truncated or damaged file."""
        return any(not r.complete for r in self.runs)

    def episode_metrics(self) -> list[EpisodeMetrics]:
        """The contributing runs' training or MR metrics, in seed order."""
        return [_kind(r, self.mr) for r in self.runs]


def _kind(run: RunMetrics, mr: bool) -> EpisodeMetrics:
    metrics = run.mr if mr else run.train
    assert metrics is not None, "MR rows hold only runs with MR episodes"
    return metrics


def table_rows(metrics: Sequence[RunMetrics]) -> list[Row]:
    """Table 2's rows in the study's order (module docstring)."""
    groups: dict[tuple[str, str], list[RunMetrics]] = {}
    for run in metrics:
        groups.setdefault((run.map, run.algo), []).append(run)
    rows = []
    for map_name, algo in sorted(groups, key=lambda k: (map_sort_key(k[0]), algo_sort_key(k[1]))):
        runs = tuple(sorted(groups[map_name, algo], key=lambda r: (r.seed, r.run_id)))
        rows.append(Row(algo, map_name, False, runs))
        with_mr = tuple(r for r in runs if r.mr is not None)
        if algo in MASKED_ALGOS and with_mr:
            rows.append(Row(algo, map_name, True, with_mr))
    return rows


# ------------------------------------------------------------------------------------------------
# Cells


def value_cell(values: Sequence[float | None], digits: int = 2) -> str:
    """ "mean ± std (n)" over the values present; "mean (1)" for one; "–" for none."""
    present = [v for v in values if v is not None]
    if not present:
        return "–"
    mean, std = mean_std(present, ddof=STD_DDOF)
    if std is None:
        return f"{mean:.{digits}f} ({len(present)})"
    return f"{mean:.{digits}f} ± {std:.{digits}f} ({len(present)})"


def time_cell(
    fractions: Sequence[float | None], reached: str = "solved", *, zero_filled: bool = False
) -> str:
    """A t_solve / t_first cell in % of training steps over the seeds that got there.

    "12.3 ± 4.0 % (3/4 solved)"; "never (0/4 solved)" when no seed got there. `zero_filled`
    (paper-compat t_solve, where never-solved runs count as 0) gives the reference's plain
    "mean ± std % (n)" over all seeds.
    """
    present = [100.0 * f for f in fractions if f is not None]
    if not present:
        return f"never (0/{len(fractions)} {reached})"
    mean, std = mean_std(present, ddof=STD_DDOF)
    spread = "" if std is None else f" ± {std:.1f}"
    count = f"{len(present)}" if zero_filled else f"{len(present)}/{len(fractions)} {reached}"
    return f"{mean:.1f}{spread} % ({count})"


def row_cells(row: Row, *, paper_compat: bool = False) -> dict[str, str]:
    """The six metric cells of `row`, keyed by column name."""
    episodes = row.episode_metrics()
    cells = {c: value_cell([getattr(e, c) for e in episodes]) for c in VALUE_COLUMNS}
    for c in TIME_COLUMNS:
        cells[c] = time_cell(
            [getattr(e, c) for e in episodes],
            _REACHED[c],
            zero_filled=paper_compat and c == "t_solve",
        )
    return cells


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_escape(c) for c in row) + " |" for row in rows]
    return lines


def table2_caption(*, paper_compat: bool = False) -> str:
    """The caption of Table 2: how every cell was computed."""
    text = (
        f"**Table 2.** Mean ± sample standard deviation (ddof = 1) over seeds, number of seeds in "
        f"parentheses (a single seed shows its value alone). r_episode, a_null, a_busy, a_owner: "
        f"mean over each run's last {LAST_N} episodes (return before any penalty; per-episode "
        f"invalid-action counts). t_solve / t_first: global step of the first episode with return "
        f"≥ {SOLVE_RETURN:g} / > 0, in % of the run's training steps (config total_steps), over "
        f'the seeds that got there, with k/n the seeds that did ("solved": return ≥ '
        f'{SOLVE_RETURN:g}, "scored": return > 0); "never" when none did. X-MR rows: the '
        f"masking-removed evaluation episodes of variant X (SPEC D); an MR episode's step is the "
        f"step of the update it evaluated."
    )
    if paper_compat:
        text += (
            " **Paper-compat mode** (the reference analysis, SPEC D quirks): t_solve is 0 for a "
            "run that never solved, and such runs count in its mean; each training curve also "
            "contains every update's first MR episode (the logging collision); X-MR rows reuse "
            "the training t_first."
        )
    return text


def table2_markdown(metrics: Sequence[RunMetrics]) -> str:
    """Table 2 as markdown: caption, table, and a footnote naming partial runs if any.

    The mode (default or paper-compat) is that of the metrics (`RunMetrics.paper_compat`).
    """
    paper_compat = paper_compat_mode(metrics)
    rows = table_rows(metrics)
    body = []
    for row in rows:
        cells = row_cells(row, paper_compat=paper_compat)
        label = f"{row.label} †" if row.partial else row.label
        body.append([label, row.map, *(cells[c] for c in COLUMNS)])
    lines = [table2_caption(paper_compat=paper_compat), ""]
    lines += _markdown_table(["algorithm", "map", *COLUMNS], body)
    partial = sorted({r.run_id for row in rows if row.partial for r in row.runs if not r.complete})
    if partial:
        lines += [
            "",
            "† includes partial runs (truncated or damaged logs; metrics use the salvaged "
            "prefix): " + ", ".join(partial) + ".",
        ]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------
# Aggregate over maps


def _aggregate_values(row: Row, column: str) -> list[float]:
    """One value per run of `row` for the IQM: t_* in % with "never" as +inf; None dropped.

    (In paper-compat mode a never-solved t_solve is already 0 in the metrics, not None.)
    """
    out = []
    for e in row.episode_metrics():
        value = getattr(e, column)
        if column in TIME_COLUMNS:
            out.append(math.inf if value is None else 100.0 * value)
        elif value is not None:
            out.append(value)
    return out


def _interval_text(interval: Interval, unit: str, digits: int) -> str:
    def num(x: float) -> str:
        return "never" if math.isinf(x) else f"{x:.{digits}f}"

    if math.isinf(interval.point):
        return f"never [{num(interval.low)}, {num(interval.high)}]"
    return f"{num(interval.point)}{unit} [{num(interval.low)}, {num(interval.high)}]"


@dataclass(frozen=True)
class AggregateRow:
    """One algorithm label's aggregate over maps.

    Attributes:
        label: "on-piam" or "on-piam-MR".
        maps: number of maps (strata) it ran on.
        runs: number of runs pooled.
        intervals: per Table 2 column, the IQM with its 95% stratified bootstrap interval
            (t_* in %, +inf for "never"); None where no run has a value.
    """

    label: str
    maps: int
    runs: int
    intervals: dict[str, Interval | None]


def aggregate_rows(metrics: Sequence[RunMetrics]) -> list[AggregateRow]:
    """One `AggregateRow` per algorithm label ("on-piam", "on-piam-MR", ...), in table order.

    Strata are the maps, in `map_sort_key` order (which fixes the bootstrap's draws).
    """
    by_label: dict[tuple[str, bool], list[Row]] = {}
    for row in table_rows(metrics):
        by_label.setdefault((row.algo, row.mr), []).append(row)
    out = []
    for (algo, mr), rows in sorted(
        by_label.items(), key=lambda kv: (algo_sort_key(kv[0][0]), kv[0][1])
    ):
        intervals: dict[str, Interval | None] = {}
        for column in COLUMNS:
            strata = [_aggregate_values(r, column) for r in rows]
            intervals[column] = iqm_ci(strata) if any(strata) else None
        label = f"{algo}-MR" if mr else algo
        out.append(AggregateRow(label, len(rows), sum(len(r.runs) for r in rows), intervals))
    return out


def aggregate_markdown(metrics: Sequence[RunMetrics]) -> str:
    """The per-algorithm aggregate over maps: IQM [95% stratified bootstrap CI] per column."""
    paper_compat = paper_compat_mode(metrics)
    body = []
    for agg in aggregate_rows(metrics):
        cells = []
        for column in COLUMNS:
            interval = agg.intervals[column]
            timed = column in TIME_COLUMNS
            cells.append(
                "–"
                if interval is None
                else _interval_text(interval, " %" if timed else "", 1 if timed else 2)
            )
        body.append([agg.label, str(agg.maps), str(agg.runs), *cells])
    caption = (
        "**Aggregate over maps.** Interquartile mean (IQM) of all runs of an algorithm, pooled "
        "over maps, with a 95% percentile confidence interval from a stratified bootstrap "
        "(strata = maps; seeds resampled with replacement within each map; 2,000 resamples, "
        'fixed RNG seed), as in Agarwal et al. 2021, "Deep RL at the edge of the statistical '
        'precipice". Per-run values as in Table 2; for t_solve / t_first a run that never got '
        'there counts as +∞ ("never"), so the IQM reads "never" when such runs reach the '
        "middle 50%. Values are not normalised per map: the IQM pools the maps' raw values."
    )
    if paper_compat:
        caption += " Paper-compat mode: t_solve is 0 for a run that never solved."
    return (
        "\n".join([caption, "", *_markdown_table(["algorithm", "maps", "runs", *COLUMNS], body)])
        + "\n"
    )


# ------------------------------------------------------------------------------------------------
# Runs list and CSV


def runs_markdown(metrics: Sequence[RunMetrics]) -> str:
    """One line per run: ids, progress, episode counts, and whether the log is partial."""
    body = []
    for r in sorted(metrics, key=lambda r: r.run_id):
        status = "complete" if r.complete else f"(partial) {r.error}"
        body.append(
            [
                r.run_id,
                r.algo,
                r.map,
                str(r.seed),
                f"{r.steps} / {r.total_steps}",
                str(r.train.episodes),
                str(r.mr.episodes if r.mr else 0),
                status,
            ]
        )
    header = [
        "run",
        "algorithm",
        "map",
        "seed",
        "steps / T",
        "train episodes",
        "MR episodes",
        "log",
    ]
    return "\n".join(_markdown_table(header, body)) + "\n"


def _csv_number(value: float | int | None) -> str:
    # repr is the shortest string that round-trips, so equal numbers give equal files.
    return "" if value is None else repr(value)


def runs_csv(metrics: Sequence[RunMetrics]) -> str:
    """The raw per-run numbers: one row per run and episode kind, columns `CSV_COLUMNS`.

    t_first / t_solve are fractions of total_steps, empty when never; r_episode and a_* are
    last-10 means, empty without episodes. No wall-clock values, so two sweeps with the same seeds
    give identical files. Rows follow the given run order, "train" before "mr".
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for run in metrics:
        kinds: list[tuple[str, EpisodeMetrics]] = [("train", run.train)]
        if run.mr is not None:
            kinds.append(("mr", run.mr))
        for kind, e in kinds:
            writer.writerow(
                [
                    run.run_id,
                    run.algo,
                    run.map,
                    run.seed,
                    kind,
                    e.episodes,
                    _csv_number(e.r_episode),
                    _csv_number(e.a_null),
                    _csv_number(e.a_busy),
                    _csv_number(e.a_owner),
                    _csv_number(e.t_first),
                    _csv_number(e.t_solve),
                    run.steps,
                    run.total_steps,
                    "true" if run.complete else "false",
                ]
            )
    return buffer.getvalue()
