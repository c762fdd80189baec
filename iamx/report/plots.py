"""Learning curves of the study (its Figures 4 and 5) as PNG files, from run logs only.

Files (fixed names, so a report can link them): `returns.png` (training episode return vs global
step), `mr_returns.png` (MR evaluation return vs step, masked variants), `approx_kl.png` (approx
KL of each update vs step), `valid_mass.png` (the unmasked policy's probability that its
whole action is valid, `/update` valid_mass_joint: masked variants, newer logs). One panel per map
(environment: a μRTS map or any other env), one line per variant: the mean over seeds with
±1 standard deviation shading (sample std, ddof = 1, as in Table 2; no shading for one seed).

How seeds are averaged: each seed's episode returns are smoothed by a trailing moving average of
10 episodes (the first episodes average what exists so far), episodes that end at the same step
(the MR episodes of one update) are collapsed to the smoothed value after the last of them, and
the result is linearly interpolated onto a common grid of 100 steps spanning the panel's runs.
A seed contributes only inside its own first..last logged step: it is never extrapolated, so a
truncated or still-running seed simply drops out of the mean where its log ends.

The MR figure also marks, per variant, the greedy mask-removed evaluation (`iamx eval
--mask-removed --deterministic`, the one Table 2 keeps of each run): a diamond at the mean
checkpoint step and the mean return over the runs that have one, ±1 std, labelled with how many
runs do ("2/4").

Figures are drawn with matplotlib's Agg canvas directly (no pyplot, no display, no global backend
state), and written atomically.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from iamx.report.files import write_atomic
from iamx.report.metrics import (
    MASKED_ALGOS,
    EnvInfo,
    RunConfig,
    collide_mr_into_train,
    kept_evals,
)
from iamx.report.table import STD_DDOF, algo_sort_key, map_sort_key
from iamx.runlog import RunLog

GRID_POINTS = 100
"""Points of the common step grid each seed is interpolated onto."""

SMOOTH_EPISODES = 10
"""Window of the trailing moving average applied to episode returns before interpolation."""

RETURNS_PNG = "returns.png"
MR_RETURNS_PNG = "mr_returns.png"
APPROX_KL_PNG = "approx_kl.png"
VALID_MASS_PNG = "valid_mass.png"


@dataclass(frozen=True)
class Series:
    """A metric of one run against the global step.

    Attributes:
        steps: global steps, non-decreasing, shape (n,) int64.
        values: the metric at those steps, shape (n,) float64.
    """

    steps: np.ndarray
    values: np.ndarray

    @classmethod
    def of(cls, messages: Sequence[dict], field: str) -> Series:
        """`field` of every message against its "step", stably sorted by step.

        A run log's messages are already in step order (resume keeps it so); the stable sort
        only guards the interpolation, which needs increasing steps, and keeps file order.
        """
        steps = np.array([m["step"] for m in messages], dtype=np.int64)
        values = np.array([m[field] for m in messages], dtype=np.float64)
        order = np.argsort(steps, kind="stable")
        return cls(steps[order], values[order])


@dataclass(frozen=True)
class RunCurves:
    """What the plots need from one run.

    Attributes:
        algo, seed: from the run's config; map: its environment's name (`EnvInfo.name`), the
            panel it is drawn in.
        train: training episode returns (in paper-compat mode with the MR collision, as the
            reference's curve had it; see `metrics.collide_mr_into_train`).
        mr: MR evaluation episode returns (empty for unmasked variants).
        approx_kl: `/update` approx_kl.
        valid_mass: `/update` valid_mass_joint, the unmasked policy's probability that its
            whole action is valid (empty for unmasked variants and older logs; see
            `_joint_valid_mass`).
        greedy_mr: (checkpoint step, mean return) of the run's kept greedy mask-removed
            `/eval` (`kept_evals`); None without one.
    """

    algo: str
    map: str
    seed: int
    train: Series
    mr: Series
    approx_kl: Series
    valid_mass: Series
    greedy_mr: tuple[int, float] | None = None


def run_curves(log: RunLog, config: RunConfig, *, paper_compat: bool = False) -> RunCurves:
    """The curves of one run's log."""
    train = log.train_episodes
    if paper_compat:
        train = collide_mr_into_train(train, log.mr_episodes)  # QUIRK: the logging collision
    greedy = next(
        (
            (e.step, e.r_episode)
            for e in kept_evals(log.evals)
            if e.mask_removed and e.deterministic and e.r_episode is not None
        ),
        None,
    )
    return RunCurves(
        algo=config.algo,
        map=config.env.name,
        seed=config.seed,
        train=Series.of(train, "r_episode"),
        mr=Series.of(log.mr_episodes, "r_episode"),
        approx_kl=Series.of(log.updates, "approx_kl"),
        valid_mass=_joint_valid_mass(log, config.env),
        greedy_mr=greedy,
    )


def _joint_valid_mass(log: RunLog, env: EnvInfo) -> Series:
    """`/update` valid_mass_joint: the unmasked policy's probability that its whole action is
    valid. A log from before it was logged has only valid_mass, the mean over components,
    which is the same number for a one-component (Discrete) action and is plotted for one;
    for a MultiDiscrete action it can hide the failing component, so such a log has no curve."""
    joint = [u for u in log.updates if "valid_mass_joint" in u]
    if joint:
        return Series.of(joint, "valid_mass_joint")
    one = env.action_components == 1
    return Series.of([u for u in log.updates if one and "valid_mass" in u], "valid_mass")


# ------------------------------------------------------------------------------------------------
# Smoothing and averaging over seeds


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean of the last `window` values at each index (fewer at the start)."""
    if window < 1:
        raise ValueError(f"expected a window >= 1, got {window}")
    v = np.asarray(values, dtype=np.float64)
    csum = np.concatenate([[0.0], np.cumsum(v)])
    idx = np.arange(1, v.size + 1)
    start = np.maximum(idx - window, 0)
    return (csum[idx] - csum[start]) / (idx - start)


def on_grid(series: Series, grid: np.ndarray, window: int) -> np.ndarray:
    """`series` smoothed over `window` points and interpolated onto `grid`; NaN outside it."""
    if series.steps.size == 0:
        return np.full(grid.shape, np.nan)
    smooth = moving_average(series.values, window)
    # Collapse equal steps to the last smoothed value: np.interp needs increasing x.
    last_of_step = np.r_[series.steps[1:] != series.steps[:-1], True]
    x, y = series.steps[last_of_step].astype(np.float64), smooth[last_of_step]
    out = np.interp(grid, x, y)
    out[(grid < x[0]) | (grid > x[-1])] = np.nan  # never extrapolate a seed
    return out


def mean_std_over_seeds(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample std over axis 0 of (seeds, points), ignoring NaN; std 0 for one seed.

    Points where no seed has a value are NaN in the mean (matplotlib leaves a gap there).
    """
    valid = ~np.isnan(curves)
    count = valid.sum(axis=0)
    total = np.where(valid, curves, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        dev = np.where(valid, curves - mean, 0.0)
        var = (dev**2).sum(axis=0) / np.maximum(count - STD_DDOF, 1)
    std = np.where(count > STD_DDOF, np.sqrt(var), 0.0)
    return mean, std


# ------------------------------------------------------------------------------------------------
# Figures


def _color(algo: str, algos: Sequence[str]) -> str:
    # Study variants keep one colour in every figure; others take the next ones in order.
    order = sorted(set(algos), key=algo_sort_key)
    return f"C{order.index(algo) % 10}"


def _greedy_marker(ax: Any, seeds: Sequence[RunCurves], color: str, algo: str) -> None:
    """The greedy MR evaluations of `seeds`: mean ± sample std of their returns, at their mean
    checkpoint step; nothing if no seed has one."""
    points = [r.greedy_mr for r in seeds if r.greedy_mr is not None]
    if not points:
        return
    steps, values = np.array(points, dtype=np.float64).T
    std = float(np.std(values, ddof=STD_DDOF)) if values.size > STD_DDOF else 0.0
    ax.errorbar(
        [steps.mean()],
        [values.mean()],
        yerr=[std],
        color=color,
        marker="D",
        markersize=6,
        capsize=3,
        linestyle="none",
        label=f"{algo} greedy eval ({len(points)}/{len(seeds)})",
    )


def plot_panels(
    runs: Sequence[RunCurves],
    which: str,
    path: str | os.PathLike[str],
    *,
    ylabel: str,
    title: str,
    window: int,
) -> Path | None:
    """Write one PNG with a panel per map and a mean ± std line per variant; None if no data.

    `which` names the `RunCurves` series to plot ("train", "mr", "approx_kl" or "valid_mass").
    """
    runs = [r for r in runs if getattr(r, which).steps.size]
    if not runs:
        return None
    maps = sorted({r.map for r in runs}, key=map_sort_key)
    all_algos = [r.algo for r in runs]
    # at least 7 inches wide, so the title fits over a single panel
    fig = Figure(figsize=(max(7.0, 4.6 * len(maps)), 3.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(maps), squeeze=False)[0]
    for ax, map_name in zip(axes, maps, strict=True):
        panel = [r for r in runs if r.map == map_name]
        lo = min(int(getattr(r, which).steps[0]) for r in panel)
        hi = max(int(getattr(r, which).steps[-1]) for r in panel)
        grid = np.linspace(lo, hi, GRID_POINTS)
        for algo in sorted({r.algo for r in panel}, key=algo_sort_key):
            seeds = sorted((r for r in panel if r.algo == algo), key=lambda r: r.seed)
            curves = np.stack([on_grid(getattr(r, which), grid, window) for r in seeds])
            mean, std = mean_std_over_seeds(curves)
            color = _color(algo, all_algos)
            ax.plot(grid, mean, color=color, label=f"{algo} ({len(seeds)})")
            ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
            if which == "mr":
                _greedy_marker(ax, seeds, color, algo)
        ax.set_title(map_name)
        ax.set_xlabel("global step")
        ax.set_ylabel(ylabel)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", title="variant (seeds)", title_fontsize="small")
    fig.suptitle(title)
    return write_atomic(path, lambda temp: fig.savefig(temp, format="png", dpi=100))


def write_plots(runs: Sequence[RunCurves], plots_dir: str | os.PathLike[str]) -> list[Path]:
    """Write the report's figures into `plots_dir`; returns the files written, in fixed order.

    A figure without data (e.g. no MR episodes anywhere) is not written.
    """
    directory = Path(plots_dir)
    smooth = f"mean ± 1 std over seeds, {SMOOTH_EPISODES}-episode moving average"
    specs = [
        (
            "train",
            RETURNS_PNG,
            "episode return",
            f"Training episode return\n({smooth})",
            SMOOTH_EPISODES,
        ),
        (
            "mr",
            MR_RETURNS_PNG,
            "MR episode return",
            f"Masking-removed evaluation return\n({smooth})",
            SMOOTH_EPISODES,
        ),
        # approx KL is one value per update and the updates of all seeds share their steps, so
        # it is averaged unsmoothed.
        ("approx_kl", APPROX_KL_PNG, "approx KL", "Approx KL per update (mean ± 1 std)", 1),
        (
            "valid_mass",
            VALID_MASS_PNG,
            "valid mass I(s)",
            "Unmasked policy's probability that its action is valid, per update (mean ± 1 std)",
            1,
        ),
    ]
    written = []
    for which, name, ylabel, title, window in specs:
        chosen = [r for r in runs if which != "mr" or r.algo in MASKED_ALGOS]
        path = plot_panels(
            chosen, which, directory / name, ylabel=ylabel, title=title, window=window
        )
        if path is not None:
            written.append(path)
    return written
