"""Two or more results folders side by side: the same Table 2 rows, one column group each.

For comparing protocols (a `fast` sweep against its `paper` twin, say) or a probe against the
grid it changes one thing of: each row (algorithm, map, training, MR or a greedy / sampled MR
evaluation) shows every folder's final return and t_solve as in Table 2, and the
difference of mean final returns from the first folder with a 95% percentile bootstrap interval
(seeds resampled with replacement within each folder, independently; 2,000 resamples, fixed RNG
seed). With 4 seeds such an interval is wide and rough; it is a guide, not a test.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from iamx.report.metrics import RunMetrics
from iamx.report.stats import BOOTSTRAP_REPS, BOOTSTRAP_SEED
from iamx.report.table import (
    _REACHED,
    EvalRow,
    TableRow,
    _markdown_table,
    eval_row_cells,
    paper_compat_mode,
    table2_rows,
    time_cell,
    value_cell,
)


def mean_difference_ci(
    base: Sequence[float],
    other: Sequence[float],
    *,
    confidence: float = 0.95,
    reps: int = BOOTSTRAP_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float | None, float | None]:
    """mean(other) - mean(base), and its percentile bootstrap interval (None, None when either
    sample has fewer than 2 values: resampling one value says nothing about its spread)."""
    a = np.asarray(base, dtype=np.float64)
    b = np.asarray(other, dtype=np.float64)
    if a.size == 0 or b.size == 0:
        raise ValueError("mean_difference_ci needs values on both sides")
    point = float(b.mean() - a.mean())
    if a.size < 2 or b.size < 2:
        return point, None, None
    rng = np.random.default_rng(seed)
    diffs = b[rng.integers(0, b.size, (reps, b.size))].mean(axis=1) - a[
        rng.integers(0, a.size, (reps, a.size))
    ].mean(axis=1)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(diffs, [tail, 100 - tail])
    return point, float(low), float(high)


def _difference_cell(base: Sequence[float | None], other: Sequence[float | None]) -> str:
    a = [v for v in base if v is not None]
    b = [v for v in other if v is not None]
    if not a or not b:
        return "–"
    point, low, high = mean_difference_ci(a, b)
    if low is None:
        return f"{point:+.2f}"
    return f"{point:+.2f} [{low:+.2f}, {high:+.2f}]"


def _returns(row: TableRow) -> list[float | None]:
    """The values a row's r_episode cell summarises: one per run (per evaluated run for an
    `EvalRow`)."""
    if isinstance(row, EvalRow):
        return [e.mean["r_episode"] for e in row.evals() if e is not None]
    return [e.r_episode for e in row.episode_metrics()]


def _cells(row: TableRow, paper_compat: bool) -> list[str]:
    if isinstance(row, EvalRow):  # one checkpoint's evaluation: no time to solve
        return [eval_row_cells(row)["r_episode"], "–"]
    t_solve = [e.t_solve for e in row.episode_metrics()]
    return [
        value_cell(_returns(row)),
        time_cell(t_solve, _REACHED["t_solve"], zero_filled=paper_compat),
    ]


def compare_markdown(groups: Sequence[tuple[str, Sequence[RunMetrics]]]) -> str:
    """The comparison table of `groups` ((label, runs) pairs; the first is the baseline).

    Rows are the union of the groups' Table 2 rows (the greedy and sampled MR evaluation rows
    included), in the study's order; a group without a row's runs shows "–". All groups must
    be in one mode (default or paper-compat)."""
    if len(groups) < 2:
        raise ValueError(f"expected at least two results folders to compare, got {len(groups)}")
    paper_compat = paper_compat_mode([m for _, runs in groups for m in runs])

    def key(row: TableRow) -> tuple[str, str, int]:
        return row.map, row.algo, row.kind

    per_group = [{key(r): r for r in table2_rows(runs)} for _, runs in groups]
    keys = [key(r) for r in table2_rows([m for _, runs in groups for m in runs])]
    base_label = groups[0][0]
    header = ["algorithm", "map"]
    for label, _ in groups:
        header += [f"{label} r_episode", f"{label} t_solve"]
    header += [f"{label} − {base_label}" for label, _ in groups[1:]]
    body = []
    for k in keys:
        rows: list[TableRow | None] = [g.get(k) for g in per_group]
        returns = [_returns(row) if row is not None else [] for row in rows]
        cells = [next(r.label for r in rows if r is not None), k[0]]
        for row in rows:
            cells += ["–", "–"] if row is None else _cells(row, paper_compat)
        cells += [_difference_cell(returns[0], other) for other in returns[1:]]
        body.append(cells)
    caption = (
        f"**Comparison.** r_episode and t_solve as in Table 2 (mean ± sample std over seeds, "
        f"seeds in parentheses), one pair of columns per results folder; the last columns are "
        f"the difference of mean r_episode from {base_label}, with a 95% percentile bootstrap "
        f"interval (seeds resampled within each folder, {BOOTSTRAP_REPS:,} resamples, fixed "
        f"seed; no interval when a side has one seed). X-MR (greedy) / X-MR (eval) rows: each "
        f"run's kept mask-removed evaluation, greedy or sampled, as in Table 2 (the difference "
        f"over the runs evaluated; t_solve does not apply)."
    )
    return "\n".join([caption, "", *_markdown_table(header, body)]) + "\n"
