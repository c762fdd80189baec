"""MR retention against the hidden fraction: the cross-domain figure ``mr_retention.png``.

One mark per run that has an MR result, one colour per algorithm:

- **x, the hidden fraction** of the run's environment: the mean joint share of the action space
  that the mask forbids over the states masked random play visits (`iamx.envs.census`, as
  `iamx envs` prints it). It is measured here, once per environment and report
  (`HiddenFractions`), by `CENSUS_STEPS_REPORT` steps of masked random play (seconds each; chess,
  whose every step copies a board, tens of seconds), the numbers `iamx envs ENV` prints. Drawn
  on a log-odds scale (`log_odds`), ticks labelled as the fraction: the domains crowd near 1,
  where a linear axis would put μRTS's four maps, JobShop and chess in one column.
- **y, MR retention**: how much of its trained return a policy keeps with its mask removed,
  ``(MR - floor) / (trained - floor)``, with the trained return the mean of the last training
  episodes and MR the mean of the last MR evaluation episodes (sampled, as Table 2's columns).

The floor normalises returns per domain (`iamx report --retention-floor`, `FLOORS`):

- ``random`` (the default): the mean episodic return of **masked uniform random play** in the
  environment (each action component drawn uniformly among its valid entries, any entry where
  none is valid: `iamx.envs.census.random_return`), over `RANDOM_EPISODES` episodes with seed 0,
  measured once per environment and report (`RandomReturns`), the number `iamx envs ENV`
  prints. So 0 is no better than masked random play, 1 keeps the whole trained return, and
  below 0 the unmasked policy does worse than acting at random among the valid actions (it
  takes invalid ones). The floor is a property of the environment alone: a run's retention
  does not change with which other runs are in the report.
- ``worst``: 0 where every run of the domain has non-negative returns (μRTS, Knapsack:
  retention is then the plain share MR / trained), else the lowest trained or MR return of any
  of the domain's runs in the report (card and board games lose -1 for an illegal move,
  JobShop's returns are negative makespans). It depends on the runs reported: the domain's
  worst run reads 0, and on a domain whose worst run falls far below the rest (Taxi: an
  unmasked policy's -10 per illegal move) every other run reads near 1.

A run whose trained return is at or below its floor has no share to keep and is left out (the
table says how many), and so are the runs of an environment whose floor could not be measured.
Above the ``random`` floor, "at" is within one standard error of it: the trained return is a
mean of the last `LAST_N` episodes, and one within the standard error of such a mean of masked
random play (its std / sqrt(10): 12.5 on Taxi, 0.6 chips on Leduc) cannot be told from random
play, and its ratio would divide by that noise (a Taxi run 0.15 above the floor read
-11920). Retention is unbounded below (an unmasked policy that takes invalid actions
falls far under random play: Taxi's -10 an illegal move); the figure draws the marks beyond
its y range at the range's edge (`Y_RANGE`), the table gives their values.

Retention near 1 at every hidden fraction says masking's benefit carries over; a fall with the
hidden fraction says the unmasked policy loses more as the mask hides more.
"""

from __future__ import annotations

import functools
import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from iamx.envs.census import CENSUS_STEPS, RANDOM_EPISODES, Census, RandomReturn, format_hidden
from iamx.report.metrics import LAST_N, RunMetrics

__all__ = [
    "CENSUS_STEPS_REPORT",
    "FLOORS",
    "MR_RETENTION_PNG",
    "RANDOM_EPISODES",
    "RETENTION_FLOOR",
    "Y_RANGE",
    "HiddenFractions",
    "RandomReturns",
    "Retention",
    "RetentionPoint",
    "check_floor",
    "measure_retention",
    "retention_figure",
    "retention_points",
    "write_retention",
]

MR_RETENTION_PNG = "mr_retention.png"
CENSUS_STEPS_REPORT = CENSUS_STEPS
"""Steps of masked random play per environment for the figure's hidden fraction: `iamx envs`'s
default, with its seed 0, so that `iamx envs ENV` prints the very number a report plots."""


FLOORS = ("random", "worst")
"""The floors retention can be measured above (module docstring)."""
RETENTION_FLOOR = "random"
"""The default: masked random play's return, a property of the environment alone."""


def check_floor(floor: str) -> str:
    """`floor` if it is one of `FLOORS`; else ValueError, one line naming them."""
    if floor not in FLOORS:
        raise ValueError(f"--retention-floor: expected one of {', '.join(FLOORS)}, got {floor!r}")
    return floor


class _PerEnv:
    """A number measured once per env source; one that cannot be measured (its extra is not
    installed here, an unknown id: a ValueError or ImportError) is None, its reason kept in
    `failures`. A measure may return the number or the whole result (of type `_kind`), whose
    field `_number` is the number; whole results are kept in `full`, for the report's table."""

    _kind: type
    _number: str

    def __init__(self, measure: Callable[[str], object]) -> None:
        self._measure = measure
        self._cache: dict[str, float | None] = {}
        self.failures: dict[str, str] = {}
        self.full: dict[str, Any] = {}

    def __call__(self, source: str) -> float | None:
        if source not in self._cache:
            try:
                measured = self._measure(source)
            except (ValueError, ImportError) as e:  # a missing extra is both
                self._cache[source] = None
                self.failures[source] = str(e)
            else:
                if isinstance(measured, self._kind):
                    self.full[source] = measured
                    measured = getattr(measured, self._number)
                self._cache[source] = float(measured)  # type: ignore[arg-type]
        return self._cache[source]


class HiddenFractions(_PerEnv):
    """The hidden fraction of each environment, measured once (`iamx.envs.census`).

    `measure` maps an env source to its census (default: `CENSUS_STEPS_REPORT` steps, seed 0,
    what `iamx envs SOURCE` prints) or to its joint hidden fraction alone; an env it cannot
    measure (its extra is not installed here, an unknown id) is None, and its runs get no mark.
    `censuses` keeps each full census measured, for the report's table (`hidden_markdown`).
    """

    _kind, _number = Census, "joint"

    def __init__(self, measure: Callable[[str], Census | float] | None = None) -> None:
        super().__init__(measure or _census_joint)
        self.censuses: dict[str, Census] = self.full


class RandomReturns(_PerEnv):
    """The mean return of masked uniform random play in each environment, measured once: the
    ``random`` floor (module docstring).

    `measure` maps an env source to its play (default: `RANDOM_EPISODES` episodes, seed 0,
    `iamx.envs.census.random_return`, what `iamx envs SOURCE` prints) or to its mean return
    alone; an env it cannot play is None, and its runs get no mark. `played` keeps each full
    result, for the report's table (`hidden_markdown`).
    """

    _kind, _number = RandomReturn, "mean"

    def __init__(self, measure: Callable[[str], RandomReturn | float] | None = None) -> None:
        super().__init__(measure or _random_return)
        self.played: dict[str, RandomReturn] = self.full


@functools.cache  # one census per env and process: reports built one after another share it
def _census_joint(source: str) -> Census:
    from iamx.envs.census import census

    return census(source, steps=CENSUS_STEPS_REPORT)


@functools.cache  # as the census: once per env and process
def _random_return(source: str) -> RandomReturn:
    from iamx.envs.census import random_return

    return random_return(source, episodes=RANDOM_EPISODES)


@dataclass(frozen=True)
class RetentionPoint:
    """One run's mark: its environment, algorithm, hidden fraction and MR retention."""

    run_id: str
    env: str
    algo: str
    hidden: float
    retention: float
    floor: float = 0.0
    """The domain's normalising floor (module docstring) the retention is measured above."""


@dataclass(frozen=True)
class Retention:
    """The marks of ``mr_retention.png`` and what was left out of them."""

    floor: str
    """Which floor (`FLOORS`) the retention is measured above."""
    points: tuple[RetentionPoint, ...]
    at_floor: tuple[str, ...] = ()
    """Run ids with an MR result whose trained return is at or below their floor (for
    ``random``: within one standard error of it, `_band`): no share to keep, so no mark."""


def _worst(runs: Sequence[RunMetrics]) -> float:
    """The ``worst`` floor of one domain's runs (module docstring)."""
    values = [m.train.r_episode for m in runs] + [m.mr.r_episode for m in runs]
    values = [float(v) for v in values if v is not None]
    return min(0.0, *values) if values else 0.0


def _band(random: Callable[[str], float | None] | None, source: str) -> float:
    """How far above the ``random`` floor a trained return must be to be told from it: the
    standard error of a mean of `LAST_N` masked random episodes (the trained return is such a
    mean), where `random` measured the spread; else 0."""
    played = getattr(random, "played", {}).get(source)
    return 0.0 if played is None else played.std / math.sqrt(LAST_N)


def measure_retention(
    metrics: Sequence[RunMetrics],
    hidden: Callable[[str], float | None],
    *,
    floor: str = RETENTION_FLOOR,
    random: Callable[[str], float | None] | None = None,
) -> Retention:
    """The figure's marks above `floor` (module docstring): every run with a trained and an MR
    (sampled) return whose env has a hidden fraction and a floor, ordered by env and algorithm.
    `random` gives the ``random`` floor of an env source (default: a `RandomReturns`, which
    plays it); ``worst`` plays nothing."""
    check_floor(floor)
    if floor == "random" and random is None:
        random = RandomReturns()
    with_mr = [m for m in metrics if m.mr is not None and m.mr.r_episode is not None]
    with_mr = [m for m in with_mr if m.train.r_episode is not None]
    by_env: dict[str, list[RunMetrics]] = {}
    for m in with_mr:
        by_env.setdefault(m.map, []).append(m)
    points, at_floor = [], []
    for env, runs in sorted(by_env.items()):
        source = runs[0].env.source or env
        fraction = hidden(source)
        if fraction is None:
            continue
        base = _worst(runs) if random is None or floor == "worst" else random(source)
        if base is None:
            continue
        band = _band(random, source) if floor == "random" else 0.0
        for m in sorted(runs, key=lambda r: (r.algo, r.seed)):
            span = float(m.train.r_episode) - base
            if span <= band:
                at_floor.append(m.run_id)  # trained at (or below) the floor: nothing to keep
                continue
            share = (float(m.mr.r_episode) - base) / span
            points.append(RetentionPoint(m.run_id, env, m.algo, fraction, share, base))
    return Retention(floor, tuple(points), tuple(at_floor))


def retention_points(
    metrics: Sequence[RunMetrics],
    hidden: Callable[[str], float | None],
    *,
    floor: str = RETENTION_FLOOR,
    random: Callable[[str], float | None] | None = None,
) -> list[RetentionPoint]:
    """The marks of `measure_retention`, alone."""
    return list(measure_retention(metrics, hidden, floor=floor, random=random).points)


Y_RANGE = (-1.0, 2.0)
"""The figure's retention axis: 0 (the floor) to 1 (all kept) with room either side; a mark
beyond it is drawn at its edge (an unmasked policy far below random play reads -9 on Taxi)."""

_FLOOR_WORDS = {
    "random": "returns above each domain's masked random play (0: no better than it)",
    "worst": "returns above each domain's floor (0, or its worst run)",
}


def retention_figure(
    points: Sequence[RetentionPoint], floor: str = RETENTION_FLOOR
) -> Figure | None:
    """The scatter of `points` (module docstring), measured above `floor`; None without any."""
    if not points:
        return None
    from iamx.report.plots import DPI, FIGURE_WIDTH_IN, _color  # the report's page, colours

    algos = sorted({p.algo for p in points}, key=_algo_key)
    fig = Figure(figsize=(FIGURE_WIDTH_IN, 5.0), dpi=DPI)  # page width, as every figure
    fig.set_layout_engine("constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    rng = np.random.default_rng(0)  # a fixed jitter: the marks of one env stay apart
    low, high = Y_RANGE
    for algo in algos:
        mine = [p for p in points if p.algo == algo]
        x = log_odds([p.hidden for p in mine]) + rng.uniform(-0.04, 0.04, len(mine))
        y = np.array([p.retention for p in mine])
        inside = (y >= low) & (y <= high)
        color = _color(algo, algos)
        ax.scatter(x[inside], y[inside], s=22, color=color, alpha=0.85)
        # beyond the range: at its edge, pointing the way the value lies
        ax.scatter(x[y < low], np.full((y < low).sum(), low), s=30, marker="v", color=color)
        ax.scatter(x[y > high], np.full((y > high).sum(), high), s=30, marker="^", color=color)
    for x, names in _labels(points):
        # the envs of one column of marks named once at its top (μRTS's maps all sit near 1)
        ax.annotate(
            ", ".join(names),
            (x, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(3, -4),
            textcoords="offset points",
            rotation=90,
            ha="left",
            va="top",
            fontsize="x-small",
            color="dimgrey",
        )
    ax.axhline(1.0, color="grey", linewidth=0.8, linestyle="--")
    ax.axhline(0.0, color="grey", linewidth=0.8)
    _hidden_axis(ax, [p.hidden for p in points])
    ax.set_ylim(low - 0.05, high + 0.05)
    beyond = sum(not low <= p.retention <= high for p in points)
    if beyond:
        ax.annotate(
            f"{beyond} mark{'s' if beyond > 1 else ''} beyond {low:g} to {high:g}, drawn at the "
            "edge (▼ below, ▲ above): their values are in the retention table",
            (0.01, 0.01),
            xycoords="axes fraction",
            fontsize="x-small",
            color="dimgrey",
        )
    ax.set_xlabel(
        "hidden fraction: mean share of the action space the mask forbids (log-odds scale)"
    )
    ax.set_ylabel("MR retention: (MR - floor) / (trained - floor)")
    fig.suptitle(
        "What a policy keeps with its mask removed, against how much the mask hides\n"
        f"a mark per run; {_FLOOR_WORDS[check_floor(floor)]}",
        fontsize="medium",
    )
    ax.grid(alpha=0.3)
    handles = [
        Line2D([], [], color=_color(a, algos), marker="o", linestyle="none", label=a) for a in algos
    ]
    fig.legend(handles=handles, loc="outside right center", fontsize="small", frameon=False)
    return fig


HIDDEN_CLIP = 1e-6
"""How near 0 or 1 a hidden fraction is drawn: its log-odds are infinite at either end."""

HIDDEN_TICKS = (0.01, 0.1, 0.5, 0.9, 0.99, 0.999, 0.9999, 0.99999)


def log_odds(hidden: Sequence[float] | np.ndarray) -> np.ndarray:
    """The figure's x: log10(h / (1 - h)), which spreads the hidden fractions where domains
    differ most, near 1 (μRTS 4x4 hides 98.2% jointly, JobShop 99.6%, 24x24 99.999%: a linear
    axis stacks them in one column) and near 0, and leaves the middle as it is."""
    h = np.clip(np.asarray(hidden, float), HIDDEN_CLIP, 1.0 - HIDDEN_CLIP)
    return np.log10(h / (1.0 - h))


def _hidden_axis(ax: Any, hidden: Sequence[float]) -> None:
    """x limits around the marks, with ticks at 1%, 10%, 50%, 90%, 99%, ... labelled as the
    hidden fraction itself."""
    x, at = log_odds(hidden), log_odds(HIDDEN_TICKS)
    ten, ninety = log_odds([0.1, 0.9])  # the axis spans at least 10% to 90%
    lo, hi = min(x.min(), ten) - 0.3, max(x.max(), ninety) + 0.3
    shown = (at >= lo) & (at <= hi)
    ax.set_xticks(
        at[shown], [f"{t * 100:g}%" for t, s in zip(HIDDEN_TICKS, shown, strict=True) if s]
    )
    ax.set_xlim(lo, hi)


LABEL_GAP = 0.25
"""Envs closer than this on the figure's x (log-odds) share one label atop it."""


def _labels(points: Sequence[RetentionPoint]) -> list[tuple[float, list[str]]]:
    """(x, env names) of each label, x in log-odds: the envs by hidden fraction, those within
    `LABEL_GAP` of the previous one joined to its label, which sits at the group's first x."""
    first: dict[str, float] = {}
    for p in points:
        first.setdefault(p.env, p.hidden)
    xs = dict(zip(first, log_odds(list(first.values())).tolist(), strict=True))
    out: list[tuple[float, list[str]]] = []
    last = -math.inf
    for env, x in sorted(xs.items(), key=lambda item: (item[1], item[0])):
        # short enough to stay above the marks: iamx_LeducHoldemVsRandom-v0 -> LeducHoldem
        name = re.sub(r"-v\d+$", "", env.removeprefix("iamx_")).replace("VsRandom", "")
        if out and x - last < LABEL_GAP:
            out[-1][1].append(name)
        else:
            out.append((x, [name]))
        last = x
    return out


def _algo_key(name: str) -> tuple[int, str]:
    from iamx.report.table import algo_sort_key

    return algo_sort_key(name)


def write_retention(
    metrics: Sequence[RunMetrics],
    plots_dir: str | os.PathLike[str],
    hidden: Callable[[str], float | None] | None = None,
    *,
    floor: str = RETENTION_FLOOR,
    random: Callable[[str], float | None] | None = None,
) -> Path | None:
    """Draw ``mr_retention.png`` into `plots_dir` for `metrics`, retention above `floor`
    (`measure_retention`); the file, or None when no run has a mark (no MR result, or no env
    whose hidden fraction and floor could be measured)."""
    from iamx.report.plots import _save

    kept = measure_retention(metrics, hidden or HiddenFractions(), floor=floor, random=random)
    figure = retention_figure(kept.points, floor)
    if figure is None:
        return None
    return _save(figure, Path(plots_dir) / MR_RETENTION_PNG)


def hidden_markdown(
    metrics: Sequence[RunMetrics],
    hidden: HiddenFractions,
    random: RandomReturns | None = None,
) -> str:
    """The report's "Hidden fraction per environment" table: each environment of `metrics` as
    `hidden` measured it (the x of ``mr_retention.png``), in Table 2's order, with its masked
    random return as `random` measured it (the ``random`` floor; no column without `random`);
    one it could not measure says why (its runs have no mark). `iamx envs SOURCE` prints the
    same row."""
    from iamx.report.table import map_sort_key

    sources: dict[str, str] = {}
    for m in metrics:
        sources.setdefault(m.map, m.env.source or m.map)
    rows = []
    for env in sorted(sources, key=map_sort_key):
        source = sources[env]
        fraction = hidden(source)
        c = hidden.censuses.get(source)
        if fraction is None:
            why = hidden.failures.get(source, "not measured").replace("|", "/")
            cells = ["–", "–", f"not measured: {why}", "–"]
        elif c is None:
            cells = ["–", "–", format_hidden(fraction), "–"]
        else:
            per = "–" if c.discrete else ", ".join(format_hidden(h) for h in c.components)
            cells = [c.action_space.replace("|", "/"), c.mask_source, format_hidden(c.joint), per]
        if random is not None:
            cells.append(_random_cell(random, source))
        rows.append(f"| {env} | " + " | ".join(cells) + " |")
    steps = {c.steps for c in hidden.censuses.values()}
    shown = ", ".join(str(s) for s in sorted(steps)) or str(CENSUS_STEPS_REPORT)
    caption = (
        "**Hidden fraction per environment**: the mean share of the action space the mask "
        f"forbids over the states of {shown} steps of masked random play (seed 0), the x of "
        "`mr_retention.png`; joint = 1 - prod_k valid_k / n_k over the components of a "
        "MultiDiscrete action, the mask factorising per component as the policy reads it "
        "(`iamx.envs.census`)."
    )
    header = "| environment | action space | mask | hidden (joint) | hidden per component |"
    rule = "|---|---|---|---:|---|"
    if random is not None:
        played = {r.episodes for r in random.played.values()}
        episodes = ", ".join(str(n) for n in sorted(played)) or str(RANDOM_EPISODES)
        caption += (
            " Masked random return: the mean (± std) episodic return of that play, each "
            "action component drawn uniformly among its valid entries, over "
            f"{episodes} episodes (seed 0), the floor of MR retention's default (`iamx report "
            "--retention-floor random`): 0 retention is no better than this."
        )
        header += " masked random return |"
        rule += "---:|"
    caption += " `iamx envs ENV` prints the same numbers."
    return "\n".join([caption, "", header, rule, *rows]) + "\n"


def _random_cell(random: RandomReturns, source: str) -> str:
    mean = random(source)
    if mean is None:
        why = random.failures.get(source, "not measured").replace("|", "/")
        return f"not measured: {why}"
    r = random.played.get(source)
    return f"{mean:.4g}" if r is None else f"{r.mean:.4g} ± {r.std:.3g}"


_CAPTION_FLOORS = {
    "random": (
        "above the environment's masked random return (the hidden-fraction table's last "
        "column; `iamx report --retention-floor random`, the default, so that a run's "
        "retention depends on its environment alone and not on which other runs are "
        "reported), so 1.00 keeps the whole trained return, 0.00 is no better than masked "
        "random play and below 0 worse than it (the unmasked policy takes invalid actions); "
        f"a trained return within one standard error of a {LAST_N}-episode mean of that play "
        "(the trained return's own count) counts as at the floor"
    ),
    "worst": (
        "above the domain's floor (0 where every run's returns are non-negative, else its "
        "worst run's: `iamx report --retention-floor worst`, which depends on the runs "
        "reported), so 1.00 keeps the whole trained return and 0.00 falls to the floor"
    ),
}


def retention_markdown(
    points: Sequence[RetentionPoint],
    floor: str = RETENTION_FLOOR,
    at_floor: Sequence[str] = (),
) -> str:
    """The report's "MR retention per environment" table: per environment (its hidden fraction
    and floor) and algorithm, the IQM of its runs' MR retention above `floor`
    (`measure_retention`, the marks of ``mr_retention.png``) with a 95% bootstrap interval and
    the number of runs, and how many runs `at_floor` left out; "" without any point."""
    if not points:
        return ""
    from iamx.report.stats import BOOTSTRAP_REPS, iqm_ci
    from iamx.report.table import map_sort_key

    algos = sorted({p.algo for p in points}, key=_algo_key)
    envs = sorted({p.env for p in points}, key=map_sort_key)
    rows = []
    for env in envs:
        mine = [p for p in points if p.env == env]
        cells = []
        for algo in algos:
            values = [p.retention for p in mine if p.algo == algo]
            if not values:
                cells.append("–")
                continue
            ci = iqm_ci([values])
            cells.append(f"{ci.point:.2f} [{ci.low:.2f}, {ci.high:.2f}] ({len(values)})")
        rows.append(
            f"| {env} | {format_hidden(mine[0].hidden)} | {mine[0].floor:.4g} | "
            + " | ".join(cells)
            + " |"
        )
    if at_floor:
        runs = "1 run" if len(at_floor) == 1 else f"{len(at_floor)} runs"
        left = (
            f"{runs} trained at or below the floor, with no share to keep, "
            f"{'is' if len(at_floor) == 1 else 'are'} left out ("
            + ", ".join(f"`{r}`" for r in at_floor)
            + ")"
        )
    else:
        left = "no run trained at or below its floor (such a run has no share to keep)"
    caption = (
        "**MR retention per environment**: each run's MR return (sampled, Table 2's X-MR row) "
        "as a share of its trained return, (MR - floor) / (trained - floor), both "
        f"{_CAPTION_FLOORS[check_floor(floor)]}; the IQM over the runs of one algorithm on one "
        "environment (fewer than 4 runs: the plain mean), with a 95% percentile bootstrap "
        f"interval ({BOOTSTRAP_REPS:,} resamples, fixed RNG seed) and the number of runs in "
        f"parentheses. These are the marks of `mr_retention.png`; {left}, and a variant "
        "without a mask has no MR row."
    )
    header = ["environment", "hidden (joint)", "floor", *algos]
    table = [
        "| " + " | ".join(header) + " |",
        "|---|---:|---:|" + "---|" * len(algos),
        *rows,
    ]
    return "\n".join([caption, "", *table]) + "\n"
