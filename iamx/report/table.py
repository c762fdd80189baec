"""Table 2 of the study (markdown), its IQM per map (environment), the run list and the per-run CSV.

"Map" is the run's environment (`RunMetrics.map`, `EnvInfo.name`): a μRTS map, or any other
environment iamx trains on (a gymnasium id such as "Taxi-v4"). Every environment has the
a_invalid column (actions its mask marked invalid); a_null, a_busy, a_owner are μRTS's own
counters, "–" for the others. t_solve / t_first use each run's environment's thresholds (μRTS:
the study's 40 and 0); an environment without a first threshold has t_first "–" (undefined), one
without a solve threshold "never".

Rows: one per (algorithm, map), plus an "X-MR" row right after each masked variant (on-piam,
off-piam, co-iam) that has MR evaluation episodes, then that variant's `iamx eval` rows: "X-MR
(greedy)" (always, beside every MR row, showing how many runs have a greedy mask-removed
evaluation) and "X-MR (eval)" (when some run has a sampled one); ordered like the study: by map
(by area, so 4x4, 10x10, 16x16, 24x24), then on-piam, off-piam, co-iam, penalty-0.01,
penalty-0.1, then any other algorithm by name.

Two layouts of the same rows and cells: "long" (one row per algorithm and map, the columns the
metrics; the layout of a single results folder) and "by map" (one row per algorithm, one group
of metric columns per map, as the study's Table 2 sets its maps side by side; the layout of a
report over several results folders); over several maps, "across maps" sets Table 2's
r_episode, a_invalid and t_solve cells again, one small table per metric with one column per
map. Everything here is a pure function of the `RunMetrics` given, so the output is
deterministic.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from iamx.report.metrics import (
    LAST_N,
    MASKED_ALGOS,
    SOLVE_RETURN,
    EnvInfo,
    EpisodeMetrics,
    EvalMetrics,
    RunMetrics,
    gap_text,
)
from iamx.report.reference import Reference
from iamx.report.stats import BOOTSTRAP_REPS, Interval, iqm_ci, mean_std

DQN_PREFIX = "dqn-"
"""The value-based variants' names start with it (iamx.learn.dqn.variants)."""

VALUE_BASED_NOTE = (
    " A value-based variant (dqn-...) has no action distribution: greedy plays the argmax of its "
    "Q-values over all actions, and sampled plays ε-greedy over all actions at the run's final ε "
    "(dqn_eps_end), in the MR episodes during training and in `/eval`; dqn-mask-elim plays both "
    "over the actions its elimination network predicts valid instead of all actions."
)
"""What greedy and sampled mean for a value-based run, added wherever such a run is shown."""

ALGO_ORDER = ("on-piam", "off-piam", "co-iam", "penalty-0.01", "penalty-0.1")
"""The study's column order of variants; other algorithms follow, by name."""

STD_DDOF = 1
"""Table cells use the sample standard deviation over seeds (Bessel-corrected, ddof = 1): the
seeds are a sample of the seed distribution, and with 4 seeds the population std (ddof = 0) would
understate the spread by a factor sqrt(3/4)."""

VALUE_COLUMNS = ("r_episode", "a_null", "a_busy", "a_owner", "a_invalid")
TIME_COLUMNS = ("t_solve", "t_first")
COLUMNS = VALUE_COLUMNS + TIME_COLUMNS
# The word after "k/n" in a time cell: seeds that reached a return >= 40, or > 0 (μRTS; in
# general the env's solve threshold, or above its first threshold).
_REACHED = {"t_solve": "solved", "t_first": "scored"}

NORMALIZE_CHOICES = ("none", "threshold")
"""How the report's IQM treats returns: "none" pools runs only within an environment (raw
returns); "threshold" also pools them over environments, each run's return divided by its
environment's solve threshold (`pooled_iqm_rows`)."""

SOURCE_COLUMN = "results"
"""The first column of `runs_csv` and `runs_markdown` over several results folders: the folder."""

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
    "a_invalid",
    "t_first",
    "t_solve",
    "steps",
    "total_steps",
    "complete",
)
"""Columns of `runs_csv`: one row per run and episode kind ("train" / "mr" in `episodes`, and
"mr_greedy" / "mr_eval" for the run's kept greedy / sampled mask-removed `/eval`, if any).
"map" is the run's environment; a_null, a_busy, a_owner are empty for an env other than μRTS,
t_first is empty when never and when the env has no first threshold."""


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
        """True if a contributing run has not trained to its end (a log salvaged from a
        truncated or damaged file, or a clean one of a run stopped before its last step)."""
        return any(not r.finished for r in self.runs)

    @property
    def kind(self) -> int:
        """Position within its algorithm's rows: 0 training, 1 MR (`EvalRow`: 2 and 3)."""
        return int(self.mr)

    def episode_metrics(self) -> list[EpisodeMetrics]:
        """The contributing runs' training or MR metrics, in seed order."""
        return [_kind(r, self.mr) for r in self.runs]


@dataclass(frozen=True)
class EvalRow:
    """A row of `iamx eval` results: the kept mask-removed `/eval` of each run of one algorithm
    on one map, greedy ("X-MR (greedy)") or sampled ("X-MR (eval)").

    Attributes:
        algo: algorithm as in the configs.
        map: map name.
        deterministic: True for the greedy row.
        runs: every run of the algorithm on the map, ordered by seed: those without such an
            evaluation are counted ("2/4 runs evaluated"), never averaged in.
    """

    algo: str
    map: str
    deterministic: bool
    runs: tuple[RunMetrics, ...]

    @property
    def label(self) -> str:
        """ "on-piam-MR (greedy)", "on-piam-MR (eval)"; "penalty-0.1 (greedy)" for a variant
        without a mask, whose mask-removed policy is its only one."""
        base = f"{self.algo}-MR" if self.algo in MASKED_ALGOS else self.algo
        return f"{base} ({'greedy' if self.deterministic else 'eval'})"

    @property
    def kind(self) -> int:
        """Position within its algorithm's rows: 2 greedy, 3 sampled (after training and MR)."""
        return 2 if self.deterministic else 3

    def evals(self) -> list[EvalMetrics | None]:
        """Per run (seed order) its kept evaluation of this kind with statistics, else None."""
        out = []
        for run in self.runs:
            e = run.eval(mask_removed=True, deterministic=self.deterministic)
            out.append(e if e is not None and e.r_episode is not None else None)
        return out

    @property
    def evaluated(self) -> tuple[RunMetrics, ...]:
        """The runs that have such an evaluation."""
        return tuple(r for r, e in zip(self.runs, self.evals(), strict=True) if e is not None)

    @property
    def partial(self) -> bool:
        """True if an evaluated run has not trained to its end (as `Row.partial`)."""
        return any(not r.finished for r in self.evaluated)

    @property
    def stale(self) -> list[tuple[RunMetrics, EvalMetrics]]:
        """(run, evaluation) of each run evaluated at a checkpoint before its last logged step."""
        return [
            (r, e)
            for r, e in zip(self.runs, self.evals(), strict=True)
            if e is not None and e.step < r.steps
        ]


TableRow = Row | EvalRow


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


def _has_mr_eval(runs: Sequence[RunMetrics], deterministic: bool) -> bool:
    return any(r.eval(mask_removed=True, deterministic=deterministic) for r in runs)


def table2_rows(metrics: Sequence[RunMetrics]) -> list[TableRow]:
    """Table 2's rows: `table_rows` with each algorithm's `EvalRow`s after its MR row.

    A masked variant gets a greedy row wherever it has an MR row or any mask-removed `/eval`, so
    a missing greedy evaluation shows as "0/n runs evaluated"; the sampled-eval row, and any row
    of a variant without a mask, appears only where some run has such an evaluation.
    """
    groups: dict[tuple[str, str], list[Row]] = {}
    for row in table_rows(metrics):
        groups.setdefault((row.map, row.algo), []).append(row)
    out: list[TableRow] = []
    for (map_name, algo), rows in groups.items():  # insertion order: table order
        out += rows
        runs = rows[0].runs  # the training row holds every run of the group
        greedy, sampled = _has_mr_eval(runs, True), _has_mr_eval(runs, False)
        has_mr = len(rows) > 1 or greedy or sampled
        if greedy or (algo in MASKED_ALGOS and has_mr):
            out.append(EvalRow(algo, map_name, True, runs))
        if sampled:
            out.append(EvalRow(algo, map_name, False, runs))
    return out


# ------------------------------------------------------------------------------------------------
# Cells


def value_cell(
    values: Sequence[float | None], digits: int = 2, *, counted: int | None = None
) -> str:
    """ "mean ± std (n)" over the values present; "mean (1)" for one; "–" for none. Without
    "(n)" when n is `counted` (a count the row already shows elsewhere)."""
    present = [v for v in values if v is not None]
    if not present:
        return "–"
    mean, std = mean_std(present, ddof=STD_DDOF)
    n = "" if len(present) == counted else f" ({len(present)})"
    if std is None:
        return f"{mean:.{digits}f}{n}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}{n}"


def time_cell(
    fractions: Sequence[float | None], reached: str = "solved", *, zero_filled: bool = False
) -> str:
    """A t_solve / t_first cell in % of training steps over the seeds that got there.

    "12.3 ± 4.0 % (3/4 solved)"; "never (0/4 solved)" when no seed got there; "(3/4)" with
    `reached` "" (Table 2, whose caption says what k/n counts). `zero_filled` (paper-compat
    t_solve, where never-solved runs count as 0) gives the reference's plain "mean ± std %
    (n)" over all seeds.
    """
    word = f" {reached}" if reached else ""
    present = [100.0 * f for f in fractions if f is not None]
    if not present:
        return f"never (0/{len(fractions)}{word})"
    mean, std = mean_std(present, ddof=STD_DDOF)
    spread = "" if std is None else f" ± {std:.1f}"
    count = f"{len(present)}" if zero_filled else f"{len(present)}/{len(fractions)}{word}"
    return f"{mean:.1f}{spread} % ({count})"


def row_cells(row: Row, *, paper_compat: bool = False) -> dict[str, str]:
    """The metric cells of `row`, keyed by column name (`COLUMNS`).

    t_first counts only the runs whose env has a first threshold, and is "–" when none has
    one; t_solve is "never (no solve threshold)" when no run's env has a solve threshold (a run
    without one, among runs with one, counts as not solved). Time cells give k/n without its
    word ("solved", "scored"): the caption says it, and the table stays a screen wide.
    """
    episodes = row.episode_metrics()
    cells = {c: value_cell([getattr(e, c) for e in episodes]) for c in VALUE_COLUMNS}
    defined = [e for e in episodes if e.t_first_defined]
    cells["t_first"] = time_cell([e.t_first for e in defined], "") if defined else "–"
    if all(e.solve_threshold is None for e in episodes):
        cells["t_solve"] = "never (no solve threshold)"
    else:
        cells["t_solve"] = time_cell([e.t_solve for e in episodes], "", zero_filled=paper_compat)
    return cells


def eval_row_cells(row: EvalRow) -> dict[str, str]:
    """The cells of an `EvalRow`: r_episode "mean ± std (k/n evaluated)", a_* as in
    `value_cell` over the evaluated runs (without "(k)" when every one of them has it), "–"
    for t_solve / t_first (an evaluation of one checkpoint has no time to solve)."""
    evals = [e for e in row.evals() if e is not None]
    cells = {
        c: value_cell([e.mean.get(c) for e in evals], counted=len(evals)) for c in VALUE_COLUMNS
    }
    count = f"{len(evals)}/{len(row.runs)} evaluated"
    if evals:
        mean, std = mean_std([e.mean["r_episode"] for e in evals], ddof=STD_DDOF)
        spread = "" if std is None else f" ± {std:.2f}"
        cells["r_episode"] = f"{mean:.2f}{spread} ({count})"
    else:
        cells["r_episode"] = f"– ({count})"
    for c in TIME_COLUMNS:
        cells[c] = "–"
    return cells


def cells_of(row: TableRow, *, paper_compat: bool = False) -> dict[str, str]:
    """The metric cells of any Table 2 row, keyed by column name (`COLUMNS`)."""
    if isinstance(row, EvalRow):
        return eval_row_cells(row)
    return row_cells(row, paper_compat=paper_compat)


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_escape(c) for c in row) + " |" for row in rows]
    return lines


def _threshold(value: float | None) -> str:
    return "none" if value is None else f"{value:g}"


def thresholds_text(envs: Sequence[EnvInfo]) -> str:
    """ "4x4: 40 / 0; Taxi-v4: 8 / none": each environment's solve / first thresholds, in
    table order (an env whose runs disagree lists each pair, "or"-separated)."""
    pairs: dict[str, list[str]] = {}
    for env in envs:
        pair = f"{_threshold(env.solve_threshold)} / {_threshold(env.first_threshold)}"
        if pair not in pairs.setdefault(env.name, []):
            pairs[env.name].append(pair)
    return "; ".join(
        f"{name}: {' or '.join(pairs[name])}" for name in sorted(pairs, key=map_sort_key)
    )


def table2_caption(
    *,
    paper_compat: bool = False,
    evals: bool = False,
    envs: Sequence[EnvInfo] = (),
    value_based: bool = False,
) -> str:
    """The caption of Table 2: how every cell was computed (`evals`: it has `EvalRow`s;
    `envs`: the runs' environments, whose thresholds it states; none or only μRTS ones with
    the study's thresholds give the study's wording; `value_based`: it has dqn-... rows)."""
    study = all(env.is_microrts and env.study_thresholds for env in envs)
    if study:
        times = (
            f"t_solve / t_first: global step of the first episode with return ≥ {SOLVE_RETURN:g} "
            f"/ > 0, in % of the run's training steps (config total_steps), over the seeds that "
            f'got there, with k/n the seeds that did ("solved": return ≥ {SOLVE_RETURN:g}, '
            f'"scored": return > 0); "never" when none did.'
        )
        where = ""
    else:
        times = (
            f"t_solve / t_first: global step of the first episode with return ≥ the "
            f"environment's solve threshold / > its first threshold (solve / first: "
            f"{thresholds_text(envs)}), in % of the run's training steps (config total_steps), "
            f'over the seeds that got there, with k/n the seeds that did ("solved", "scored"); '
            f'"never" when none did or the environment has no solve threshold; t_first "–" '
            f"where it has no first threshold (undefined)."
        )
        where = (
            " map: the environment (a μRTS map, or the name of any other environment); "
            "a_null, a_busy, a_owner are μRTS's own counters, – for other environments."
        )
    text = (
        f"**Table 2.** Mean ± sample standard deviation (ddof = 1) over seeds, number of seeds in "
        f"parentheses (a single seed shows its value alone). r_episode, a_null, a_busy, a_owner, "
        f"a_invalid: mean over each run's last {LAST_N} episodes (return before any penalty; "
        f"per-episode invalid-action counts; a_invalid: actions the environment's mask marked "
        f"invalid, for μRTS a_null + a_busy + a_owner).{where} {times} X-MR rows: the "
        f"masking-removed evaluation episodes of variant X, played after each update with "
        f"sampled actions; an MR episode's step is the step of the update it evaluated."
    )
    if evals:
        text += (
            " X-MR (greedy) / X-MR (eval) rows: one `/eval` message of each run of X with "
            "the mask removed (of its latest step evaluated, the one with the most episodes), "
            "greedy (`iamx eval RUN --mask-removed --greedy`) or "
            "sampled (without `--greedy`); r_episode, a_*: that evaluation's means over "
            "its episodes, averaged over the runs that have one, with k/n the runs that do (a "
            "run without one is left out, never counted as 0); t_solve / t_first do not apply "
            "(–). A variant without a mask (penalty-R, none) has such rows only where it was "
            'evaluated, named "X (greedy)" / "X (eval)".'
        )
    text += " One table per map, smallest first."
    if value_based:
        text += VALUE_BASED_NOTE
    if paper_compat:
        text += (
            " **Paper-compat mode** (the quirks of the study's own analysis): t_solve is 0 for a "
            "run that never solved, and such runs count in its mean; each training curve also "
            "contains every update's first MR episode (the logging collision); X-MR rows reuse "
            "the training t_first."
        )
    return text


def _footnotes(rows: Sequence[TableRow]) -> list[str]:
    """† partial runs, ‡ runs evaluated before their last step: one line each, if any."""
    lines = []
    partial = sorted(
        {
            r.run_id
            for row in rows
            if row.partial
            for r in (row.evaluated if isinstance(row, EvalRow) else row.runs)
            if not r.finished
        }
    )
    if partial:
        lines += [
            "",
            "† includes partial runs (stopped before their last step, or truncated or damaged "
            "logs; metrics use what the log holds): " + ", ".join(partial) + ".",
        ]
    stale = sorted(
        {
            (r.run_id, e.step, r.steps)
            for row in rows
            if isinstance(row, EvalRow)
            for r, e in row.stale
        }
    )
    if stale:
        lines += [
            "",
            "‡ evaluated at a checkpoint before the run's last logged step: "
            + ", ".join(f"{run_id} (step {step} of {steps})" for run_id, step, steps in stale)
            + ".",
        ]
    return lines


def _marks(rows: Sequence[TableRow]) -> str:
    mark = ""
    if any(row.partial for row in rows):
        mark += " †"
    if any(isinstance(row, EvalRow) and row.stale for row in rows):
        mark += " ‡"
    return mark


def _row_means(row: Row) -> dict[str, float | None]:
    """iamx's mean over the row's runs of each column, the number its cell shows before "±"
    (t_* in %, over the seeds that got there; t_first over the runs whose env defines it)."""
    episodes = row.episode_metrics()
    out: dict[str, float | None] = {}
    for column in COLUMNS:
        used = episodes
        if column == "t_first":
            used = [e for e in episodes if e.t_first_defined]
        values = [getattr(e, column) for e in used]
        present = [v for v in values if v is not None]
        if not present:
            out[column] = None
            continue
        mean = math.fsum(present) / len(present)
        out[column] = 100.0 * mean if column in TIME_COLUMNS else mean
    return out


def reference_values(row: TableRow, reference: Reference | None) -> Mapping[str, float] | None:
    """The published values `reference` gives for `row` (a training row: kind "trained"; an MR
    row: "mr-sampled"), or None: evaluation rows (`iamx eval`) have no published twin."""
    if reference is None or isinstance(row, EvalRow):
        return None
    return reference.get(row.algo, "mr-sampled" if row.mr else "trained", row.map)


def reference_cells(row: Row, published: Mapping[str, float]) -> dict[str, str]:
    """The cells of the row under `row` that sets the published values beside it: each value as
    published (t_* in %), and with it Δ = iamx's mean − the published value; "–" where the
    publication gives none, "(iamx: never)" where it gives a time iamx's runs never reached."""
    means = _row_means(row)
    out = {}
    for column in COLUMNS:
        value = published.get(column)
        if value is None:
            out[column] = "–"
            continue
        text = f"{value:.2f}{' %' if column in TIME_COLUMNS else ''}"
        mine = means[column]
        if mine is not None:
            text += f" (Δ {mine - value:+.2f})"
        elif column in TIME_COLUMNS:
            text += " (iamx: never)"
        out[column] = text
    return out


def reference_label(reference: Reference) -> str:
    """The first cell of a row of published values: "↳ Hou et al. 2023"."""
    return f"↳ {reference.name}"


def reference_caption(reference: Reference, *, times: bool = True) -> str:
    """What the rows of published values are (`times`: the table has t_solve / t_first)."""
    unit = " (t_solve / t_first in % of training steps, as published)" if times else ""
    return (
        f"Rows {reference_label(reference)}: the values published by {reference.citation()} "
        f"(file `{reference.path}`) for the row above{unit}, with Δ = iamx's mean − the "
        f"published value; – where the publication gives no value (for t_solve: it never "
        f"solved). Its X-MR values are MR episodes sampled during training, like iamx's X-MR "
        f"row; the greedy and eval rows have no published twin."
    )


def table2_markdown(metrics: Sequence[RunMetrics], *, reference: Reference | None = None) -> str:
    """Table 2 as markdown: caption, one table per map (environment, smallest first: a row per
    algorithm and kind, a column per metric), and footnotes naming partial runs (†) and runs
    evaluated before their last step (‡) if any; the marks follow the row's label.

    With `reference`, each row it covers is followed by a row of the published values with
    their differences (`reference_cells`); rows it does not cover are as they are without.
    The mode (default or paper-compat) is that of the metrics (`RunMetrics.paper_compat`).
    """
    paper_compat = paper_compat_mode(metrics)
    rows = table2_rows(metrics)
    caption = table2_caption(
        paper_compat=paper_compat,
        evals=any(isinstance(row, EvalRow) for row in rows),
        envs=[m.env for m in metrics],
        value_based=any(m.algo.startswith(DQN_PREFIX) for m in metrics),
    )
    lines = [caption]
    if reference is not None:
        lines += ["", reference_caption(reference)]
    for map_name in _maps(rows):
        body = []
        for row in (r for r in rows if r.map == map_name):
            cells = cells_of(row, paper_compat=paper_compat)
            body.append([row.label + _marks([row]), *(cells[c] for c in COLUMNS)])
            published = reference_values(row, reference)
            if published is not None:
                assert reference is not None and isinstance(row, Row)
                ref = reference_cells(row, published)
                body.append([reference_label(reference), *(ref[c] for c in COLUMNS)])
        lines += ["", f"### {map_name}", "", *_markdown_table(["algorithm", *COLUMNS], body)]
    lines += _footnotes(rows)
    return "\n".join(lines) + "\n"


def _maps(rows: Sequence[TableRow]) -> list[str]:
    return sorted({row.map for row in rows}, key=map_sort_key)


def _by_label(rows: Sequence[TableRow]) -> list[tuple[str, dict[str, TableRow]]]:
    """(label, {map: row}) per algorithm and row kind, in table order: the rows of the by-map
    layouts, one line per label spanning every map."""
    by_key: dict[tuple[str, int], dict[str, TableRow]] = {}
    for row in rows:
        by_key.setdefault((row.algo, row.kind), {})[row.map] = row
    return [
        (next(iter(by_key[key].values())).label, by_key[key])
        for key in sorted(by_key, key=lambda k: (algo_sort_key(k[0]), k[1]))
    ]


def _reference_cell(row: TableRow | None, reference: Reference, column: str) -> str:
    published = reference_values(row, reference) if row is not None else None
    if published is None:
        return "–"
    assert isinstance(row, Row)
    return reference_cells(row, published)[column]


ACROSS_MAPS_COLUMNS = ("r_episode", "a_invalid", "t_solve")
"""The metrics `across_maps_markdown` sets map beside map: the study's claims about scale are
about return (with and without the mask), invalid actions and time to solve."""


def across_maps_markdown(
    metrics: Sequence[RunMetrics], *, reference: Reference | None = None
) -> str:
    """Table 2 one metric at a time (`ACROSS_MAPS_COLUMNS`), one column per map in order of
    size, so that each variant's line reads as the map grows: the same cells as Table 2's (and
    its marks), only transposed. The t_solve table leaves out the evaluation rows, whose
    t_solve never applies. With `reference`, a line it covers is followed by one of the
    published values and their differences, as in Table 2."""
    paper_compat = paper_compat_mode(metrics)
    rows = table2_rows(metrics)
    maps = _maps(rows)
    lines = [
        "**Table 2 across maps.** Table 2's cells, one metric at a time, with one column per map "
        "(smallest first), so each variant's line reads as the map grows; – where a variant has "
        "no such row on a map. The t_solve table leaves out the evaluation rows (an evaluation "
        "of one policy has no time to solve).",
    ]
    for column in ACROSS_MAPS_COLUMNS:
        body = []
        for label, per_map in _by_label(rows):
            if column in TIME_COLUMNS and all(isinstance(r, EvalRow) for r in per_map.values()):
                continue
            line = [label]
            for m in maps:
                row = per_map.get(m)
                line.append(
                    "–"
                    if row is None
                    else cells_of(row, paper_compat=paper_compat)[column] + _marks([row])
                )
            body.append(line)
            if reference is not None:
                published = [_reference_cell(per_map.get(m), reference, column) for m in maps]
                if any(cell != "–" for cell in published):
                    body.append([reference_label(reference), *published])
        lines += ["", f"**{column}**", "", *_markdown_table(["algorithm", *maps], body)]
    if reference is not None:
        lines[1:1] = ["", reference_caption(reference, times="t_solve" in ACROSS_MAPS_COLUMNS)]
    lines += _footnotes(rows)
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------
# The headline: returns only, per map and variant


def _compact(values: Sequence[float | None], total: int) -> str:
    """ "mean ± std" over the values present ("mean" for one), followed by "(k/n)" when only k
    of the row's n runs have one; "– (0/n)" for none."""
    present = [v for v in values if v is not None]
    if not present:
        return f"– (0/{total})"
    mean, std = mean_std(present, ddof=STD_DDOF)
    text = f"{mean:.2f}" if std is None else f"{mean:.2f} ± {std:.2f}"
    return text if len(present) == total else f"{text} ({len(present)}/{total})"


def _published(reference: Reference | None, algo: str, kind: str, map_name: str) -> str:
    values = reference.get(algo, kind, map_name) if reference is not None else None
    value = values.get("r_episode") if values is not None else None
    return "–" if value is None else f"{value:.2f}"


def headline_markdown(metrics: Sequence[RunMetrics], *, reference: Reference | None = None) -> str:
    """The report's opening table: per map and variant, the trained policy's return, the same
    policy with its mask removed, sampled (MR episodes during training) and greedy (`iamx eval
    --mask-removed --greedy`), and with `reference` the published returns beside them.
    Returns only, as Table 2's r_episode cells without their seed counts: the full tables
    follow."""
    rows = table2_rows(metrics)
    by_key = {(row.map, row.algo, row.kind): row for row in rows}
    groups = dict.fromkeys((row.map, row.algo) for row in rows)  # table order
    header = ["map", "variant", "seeds", "trained"]
    if reference is not None:
        header.append("study")
    header.append("MR sampled")
    if reference is not None:
        header.append("study")
    header.append("MR greedy")
    body = []
    for map_name, algo in groups:
        trained = by_key[map_name, algo, 0]
        assert isinstance(trained, Row)
        n = len(trained.runs)
        line = [
            map_name,
            algo,
            str(n),
            _compact([e.r_episode for e in trained.episode_metrics()], n),
        ]
        if reference is not None:
            line.append(_published(reference, algo, "trained", map_name))
        mr = by_key.get((map_name, algo, 1))
        masked = algo in MASKED_ALGOS
        if isinstance(mr, Row):
            line.append(_compact([e.r_episode for e in mr.episode_metrics()], n))
        else:
            line.append("–" if not masked else f"– (0/{n})")
        if reference is not None:
            line.append(_published(reference, algo, "mr-sampled", map_name))
        greedy = by_key.get((map_name, algo, 2))
        if isinstance(greedy, EvalRow):
            line.append(_compact([e.mean["r_episode"] if e else None for e in greedy.evals()], n))
        else:
            line.append(f"– (0/{n})" if masked else "–")
        body.append(line)
    study = f", beside the values {reference.name} published" if reference is not None else ""
    caption = (
        f"**Headline.** The return per map and variant (each run's mean over its last {LAST_N} "
        f"episodes; mean ± sample std over seeds): as trained, then with the mask removed (MR), "
        f"sampled and greedy{study}."
    )
    notes = (
        "trained: the policy as it trained (masked where the variant masks). MR sampled: the "
        "same policy without its mask, actions sampled, in the evaluation episodes played "
        "during training (Table 2's X-MR row; what the study measured). MR greedy: the final "
        "policy without its mask, taking its most likely action (`iamx eval RUN --mask-removed "
        "--greedy`). (k/n): only k of the n seeds have that value. A penalty variant "
        "trains without a mask, so it has no MR sampled row."
    )
    if any(algo.startswith(DQN_PREFIX) for _, algo in groups):
        notes += VALUE_BASED_NOTE
    if reference is not None:
        notes += (
            f" study: the published return for the column on its left (`{reference.path}`), – "
            f"where it gives none; Table 2 below sets every published metric beside iamx's, "
            f"with the difference."
        )
    return "\n".join([caption, "", *_markdown_table(header, body), "", notes]) + "\n"


# ------------------------------------------------------------------------------------------------
# IQM per map (environment), raw returns


def _iqm_values(row: Row, column: str) -> list[float]:
    """One value per run of `row` for the IQM: t_* in % with "never" as +inf; None dropped, and
    t_first dropped for a run whose env has no first threshold (undefined, not "never").

    (In paper-compat mode a never-solved t_solve is already 0 in the metrics, not None.)
    """
    out = []
    for e in row.episode_metrics():
        value = getattr(e, column)
        if column == "t_first" and not e.t_first_defined:
            continue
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
class IqmRow:
    """The IQM of one Table 2 row (training or MR episodes of one algorithm on one map).

    Attributes:
        row: the Table 2 row; its runs are the sample.
        intervals: per Table 2 column, the IQM over the row's runs with its 95% bootstrap
            interval (t_* in %, +inf for "never"); None where no run has a value.
    """

    row: Row
    intervals: dict[str, Interval | None]


def iqm_rows(metrics: Sequence[RunMetrics]) -> list[IqmRow]:
    """One `IqmRow` per training / MR row of Table 2, in table order.

    Runs are pooled only within a map: each interval is a bootstrap over one map's seeds (a
    stratified bootstrap with that single stratum), never over several maps' raw values.
    """
    out = []
    for row in table_rows(metrics):
        intervals: dict[str, Interval | None] = {}
        for column in COLUMNS:
            values = _iqm_values(row, column)
            intervals[column] = iqm_ci([values]) if values else None
        out.append(IqmRow(row, intervals))
    return out


def iqm_caption(*, paper_compat: bool = False, normalize: str = "none") -> str:
    """The caption of the IQM table: what is pooled, and how the intervals are drawn
    (`normalize`: "threshold" when the report also has the pooled table, `pooled_iqm_markdown`)."""
    caption = (
        f"**IQM per environment.** Interquartile mean (IQM) of the runs of one algorithm on one "
        f"map, i.e. one environment (the mean of the middle 50% of its seeds' values; with fewer "
        f"than 4 runs, the plain mean), with a 95% percentile confidence interval from a "
        f"bootstrap that resamples those runs with replacement ({BOOTSTRAP_REPS:,} resamples, "
        f"fixed RNG seed), "
        f'as in Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice". Runs '
        f"are pooled only within a map, never across maps (environments): their returns, counts "
        f"and times are on different scales, so an IQM over several would mostly say which "
        f"environments an algorithm ran on. Returns are raw here (not normalized). Per-run "
        f"values as in Table 2; for t_solve / t_first a run that never got there counts as +∞ "
        f'("never"), so the IQM reads "never" when such runs reach the middle 50%; t_first is '
        f"– for an environment without a first threshold."
    )
    if normalize == "threshold":
        caption += (
            " Pooled over environments, with each return divided by its environment's solve "
            "threshold: the next table."
        )
    else:
        caption += (
            " (`--normalize threshold` adds an IQM pooled over environments, each return divided "
            "by its environment's solve threshold.)"
        )
    if paper_compat:
        caption += " Paper-compat mode: t_solve is 0 for a run that never solved."
    return caption


def iqm_markdown(metrics: Sequence[RunMetrics], *, normalize: str = "none") -> str:
    """The IQM tables: one per map (environment), a row per algorithm and kind, IQM [95%
    bootstrap CI] per column."""
    paper_compat = paper_compat_mode(metrics)
    by_map: dict[str, list[list[str]]] = {}
    for item in iqm_rows(metrics):  # table order: maps smallest first
        cells = []
        for column in COLUMNS:
            interval = item.intervals[column]
            timed = column in TIME_COLUMNS
            cells.append(
                "–"
                if interval is None
                else _interval_text(interval, " %" if timed else "", 1 if timed else 2)
            )
        by_map.setdefault(item.row.map, []).append(
            [item.row.label, str(len(item.row.runs)), *cells]
        )
    lines = [iqm_caption(paper_compat=paper_compat, normalize=normalize)]
    for map_name, body in by_map.items():
        table = _markdown_table(["algorithm", "runs", *COLUMNS], body)
        lines += ["", f"### {map_name}", "", *table]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------
# IQM pooled over environments, returns normalized by the solve threshold


def check_normalize(normalize: str | None) -> str:
    """`normalize` as one of `NORMALIZE_CHOICES` (None is "none"); ValueError otherwise."""
    value = "none" if normalize is None else normalize
    if value not in NORMALIZE_CHOICES:
        raise ValueError(
            f"expected normalize {' or '.join(map(repr, NORMALIZE_CHOICES))}, got {normalize!r}"
        )
    return value


def normalized_return(run: RunMetrics, episodes: EpisodeMetrics) -> float | None:
    """The run's return on a common "higher is better" scale where 1.0 solves its env.

    A positive solve threshold divides the return (`r / threshold`). A negative one is a cost
    to get under (JobShop: a return is minus the makespan, solved at -20), so the threshold is
    divided by the return instead (`threshold / r`, the cost ratio): 1.0 at the threshold,
    above 1 for a lower cost, falling towards 0 as the cost grows; a return of 0 or more there
    is not on that scale. None without a return, a threshold of 0 or none, or such a return.
    """
    threshold, r = run.env.solve_threshold, episodes.r_episode
    if r is None or threshold is None or threshold == 0:
        return None
    if threshold > 0:
        return r / threshold
    return threshold / r if r < 0 else None


@dataclass(frozen=True)
class PooledIqmRow:
    """The IQM of one algorithm's training or MR runs over every environment it ran on, each
    run's return normalized by its env's solve threshold (`normalized_return`).

    Attributes:
        algo: algorithm as in the configs.
        mr: True for the MR row.
        envs: the environments pooled (strata of the bootstrap), in table order.
        runs: how many runs are pooled.
        interval: the IQM with its 95% stratified-bootstrap interval; None if no run could be
            normalized.
        left_out: environments of this algorithm whose runs could not be normalized (no
            solve threshold on a common scale), in table order.
    """

    algo: str
    mr: bool
    envs: tuple[str, ...]
    runs: int
    interval: Interval | None
    left_out: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """ "on-piam" or "on-piam-MR"."""
        return f"{self.algo}-MR" if self.mr else self.algo


def pooled_iqm_rows(metrics: Sequence[RunMetrics]) -> list[PooledIqmRow]:
    """One `PooledIqmRow` per algorithm and episode kind (training, then MR), in the study's
    variant order. The strata are the environments, so the bootstrap resamples runs within each
    environment and every replicate keeps each environment's number of runs."""
    groups: dict[tuple[str, bool], list[Row]] = {}
    for row in table_rows(metrics):  # env order within each group
        groups.setdefault((row.algo, row.mr), []).append(row)
    out = []
    for algo, mr in sorted(groups, key=lambda k: (algo_sort_key(k[0]), k[1])):
        strata: list[list[float]] = []
        envs: list[str] = []
        left_out: list[str] = []
        for row in groups[algo, mr]:
            values = [
                v
                for run, e in zip(row.runs, row.episode_metrics(), strict=True)
                if (v := normalized_return(run, e)) is not None
            ]
            if values:
                strata.append(values)
                envs.append(row.map)
            elif any(e.r_episode is not None for e in row.episode_metrics()):
                left_out.append(row.map)
        n = sum(len(s) for s in strata)
        interval = iqm_ci(strata) if n else None
        out.append(PooledIqmRow(algo, mr, tuple(envs), n, interval, tuple(left_out)))
    return out


def pooled_iqm_caption(left_out: Sequence[str] = ()) -> str:
    """The caption of the pooled IQM table (`left_out`: environments without a usable solve
    threshold, whose runs it leaves out)."""
    caption = (
        f"**IQM over environments, returns normalized by the solve threshold** "
        f"(`--normalize threshold`). Each run's r_episode (mean of its last {LAST_N} episodes, "
        f"as in Table 2) divided by its environment's solve threshold, so 1.00 is the return "
        f"that solves it (a negative threshold, a cost to get under such as JobShop's minus "
        f"makespan, is divided by the return instead: threshold / r, 1.00 at the threshold, "
        f"higher for a lower cost); the IQM of all of an algorithm's runs over every "
        f"environment it ran on, with a 95% percentile confidence interval from a stratified "
        f"bootstrap (runs "
        f"resampled with replacement within each environment, so every resample keeps each "
        f"environment's number of runs and the environments' weights; {BOOTSTRAP_REPS:,} "
        f"resamples, fixed RNG seed; Agarwal et al. 2021). Only returns are pooled: counts and "
        f"times stay per environment (previous table)."
    )
    if left_out:
        caption += (
            " Left out (no solve threshold to divide by, or returns off its scale): "
            + ", ".join(f"`{name}`" for name in left_out)
            + "."
        )
    return caption


def pooled_iqm_markdown(metrics: Sequence[RunMetrics]) -> str:
    """The pooled IQM table: per algorithm (training and MR), the IQM [95% CI] of normalized
    returns over environments, with the environments and runs pooled."""
    rows = pooled_iqm_rows(metrics)
    body = []
    for item in rows:
        cell = "–" if item.interval is None else _interval_text(item.interval, "", 2)
        envs = ", ".join(item.envs) if item.envs else "–"
        body.append([item.label, envs, str(item.runs), cell])
    left_out = sorted({name for item in rows for name in item.left_out}, key=map_sort_key)
    table = _markdown_table(
        ["algorithm", "environments", "runs", "r_episode / solve_threshold"], body
    )
    return "\n".join([pooled_iqm_caption(left_out), "", *table]) + "\n"


# ------------------------------------------------------------------------------------------------
# Runs list and CSV


def runs_markdown(metrics: Sequence[RunMetrics], sources: Mapping[str, str] | None = None) -> str:
    """One line per run: ids, progress, episode counts, and whether the log is partial.

    With `sources` (run_id -> results folder label; several folders), a first column names each
    run's folder and runs are listed by folder (in the given folders' order), then run id.
    """
    order = {label: i for i, label in enumerate(dict.fromkeys((sources or {}).values()))}

    def key(r: RunMetrics) -> tuple[int, str]:
        return (order[sources[r.run_id]] if sources is not None else 0, r.run_id)

    body = []
    for r in sorted(metrics, key=key):
        if not r.complete:
            status = f"(partial) {r.error}"
        elif not r.finished:  # a clean log of a run stopped before its last step
            status = f"stopped at {r.steps / r.total_steps:.0%}"
        else:
            status = "complete"
        if r.missing_updates:
            status += f"; {gap_text(r.missing_updates)}"
        body.append(
            ([sources[r.run_id]] if sources is not None else [])
            + [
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
    if sources is not None:
        header.insert(0, SOURCE_COLUMN)
    return "\n".join(_markdown_table(header, body)) + "\n"


def _csv_number(value: float | int | None) -> str:
    # repr is the shortest string that round-trips, so equal numbers give equal files.
    return "" if value is None else repr(value)


REFERENCE_CSV_PREFIX = "ref_"
"""`runs_csv` with a reference: a column `ref_<metric>` per column of Table 2 after the others."""


def _reference_csv(reference: Reference | None, run: RunMetrics, kind: str) -> list[str]:
    """The published values for one CSV row ("train": kind "trained", "mr": "mr-sampled"; none
    for the evaluations), t_* as fractions like the row's own t_*."""
    if reference is None:
        return []
    ref_kind = {"train": "trained", "mr": "mr-sampled"}.get(kind)
    values = reference.get(run.algo, ref_kind, run.map) if ref_kind is not None else None
    out = []
    for column in COLUMNS:
        value = values.get(column) if values is not None else None
        if value is not None and column in TIME_COLUMNS:
            value = value / 100.0
        out.append(_csv_number(value))
    return out


def runs_csv(
    metrics: Sequence[RunMetrics],
    sources: Mapping[str, str] | None = None,
    *,
    reference: Reference | None = None,
) -> str:
    """The raw per-run numbers: one row per run and episode kind, columns `CSV_COLUMNS`.

    t_first / t_solve are fractions of total_steps, empty when never; r_episode and a_* are
    last-10 means, empty without episodes. Rows "mr_greedy" / "mr_eval" (a run's kept greedy /
    sampled mask-removed `/eval`, if it has one) hold that evaluation's episodes and means, no
    t_*, and in `steps` the evaluated checkpoint's step. No wall-clock values, so two sweeps with
    the same seeds give identical files. Rows follow the given run order, "train" before "mr".
    With `sources` (run_id -> results folder label; several folders), a first column
    `SOURCE_COLUMN` names each run's folder. With `reference`, columns `ref_<metric>` follow:
    its published values for the run's variant, kind and map (t_* as fractions), empty where it
    gives none and on the evaluation rows.
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    extra = tuple(REFERENCE_CSV_PREFIX + c for c in COLUMNS) if reference is not None else ()
    writer.writerow(((SOURCE_COLUMN,) if sources is not None else ()) + CSV_COLUMNS + extra)
    for run in metrics:
        lead = [sources[run.run_id]] if sources is not None else []
        kinds: list[tuple[str, EpisodeMetrics]] = [("train", run.train)]
        if run.mr is not None:
            kinds.append(("mr", run.mr))
        for kind, e in kinds:
            writer.writerow(
                lead
                + [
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
                    _csv_number(e.a_invalid),
                    _csv_number(e.t_first),
                    _csv_number(e.t_solve),
                    run.steps,
                    run.total_steps,
                    "true" if run.complete else "false",
                    *_reference_csv(reference, run, kind),
                ]
            )
        for name, deterministic in (("mr_greedy", True), ("mr_eval", False)):
            ev = run.eval(mask_removed=True, deterministic=deterministic)
            if ev is None:
                continue
            writer.writerow(
                lead
                + [
                    run.run_id,
                    run.algo,
                    run.map,
                    run.seed,
                    name,
                    ev.episodes,
                    *(_csv_number(ev.mean.get(c)) for c in VALUE_COLUMNS),
                    "",
                    "",
                    ev.step,
                    run.total_steps,
                    "true" if run.complete else "false",
                    *_reference_csv(reference, run, name),
                ]
            )
    return buffer.getvalue()
