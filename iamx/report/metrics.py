"""Per-run metrics of the study's Table 2, from a run log (pure functions, no training code).

Definitions (the study's Table 2), applied to one episode sequence in file order, training or MR:

- r_episode: mean return of the last `LAST_N` (10) episodes (fewer if the run has fewer);
- a_invalid: mean per-episode count, over the same episodes, of the actions the env's mask marked
  invalid (μRTS: a_null + a_busy + a_owner; a log written before a_invalid was recorded gets
  that sum); a_null, a_busy, a_owner: μRTS's own counters, None for any other env;
- t_first: global step at the end of the first episode with return > the env's first threshold
  (μRTS: 0); None ("undefined", not "never") when the env has none;
- t_solve: global step at the end of the first episode with return >= the env's solve threshold
  (μRTS: `SOLVE_RETURN`, 40, the near pile's 20 harvests + 20 returns); "never" when
  the env has none;
- both also as fractions of the run's total steps T (`config.total_steps`); None when never.

The environment of a run (`EnvInfo`) is the `"env"` key of its `/run/config` messages: its name
(the run id's middle part), kind, thresholds and invalid-action counters. A log written before
the environment axis has none: it is a μRTS run named by its config's map, with the study's
thresholds (40 and 0), so its numbers are exactly those computed before.

An MR episode's step is the step of the update whose evaluation produced it (MR does not advance
the global step), so MR t_first / t_solve are "the first update after which the unmasked policy
scored", at that update's step.

`paper_compat=True` reproduces the quirks of the study's own analysis; see
`compute_metrics`. The default is the principled computation.

Besides the episodes logged during training, a run's log may hold `/eval` messages appended by
`iamx eval` (one per evaluation of a checkpoint: its step, mask_removed, deterministic, the
number of episodes and mean / std of r_episode, length, the a_* counts). Per run the
report keeps one message of each kind (mask removed or not, greedy or sampled): of the latest
step evaluated, the one with the most episodes, the latest of equals (`kept_evals`). So playing
a finished run for a 5-game look (which `iamx eval` records too) does not replace its 20-game
final evaluation in a report, while a longer or a repeated evaluation of the same size does:
`EvalMetrics`, `RunMetrics.evals`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from iamx.runlog import Channel, RunLog

LAST_N = 10
"""Episodes averaged for r_episode and the a_* counts (the study: "the last 10 episodes")."""

SOLVE_RETURN = 40.0
"""Return at or above which an episode counts as solved (near pile: 20 harvests + 20 returns)."""

MASKED_ALGOS = (
    *("on-piam", "off-piam", "co-iam"),
    *("dqn-mask", "dqn-mask-select", "dqn-mask-floor", "dqn-mask-elim"),
    "sb3-maskable-ppo",
)
"""Variants that sample from the masked policy and get an MR evaluation (as in the study), PPO's
and the value-based ones, and the reference row (`iamx.learn.reference`): the variant tables'
rows with mr_eval, spelled here because the report imports no trainer
(tests/learn/test_dqn_cli.py checks that the two agree)."""

MICRORTS_COUNTS = ("a_null", "a_busy", "a_owner")
"""μRTS's own invalid-action counters; a_invalid is their sum."""

COUNT_FIELDS = (*MICRORTS_COUNTS, "a_invalid")
"""Per-episode counts of Table 2: μRTS's three, then a_invalid, which every env has."""

MICRORTS_FIRST_RETURN = 0.0
"""t_first of the study: the first episode with a return above 0."""

Episode = Mapping[str, Any]
"""One `/episode/train` or `/episode/mr` message: {step, update, r_episode, length, a_*}."""


class ReportError(Exception):
    """Input the report cannot use: a run log without a usable `/run/config`, a results folder
    that does not exist or holds no runs, an output path that names the wrong kind of file. The
    message names the culprit and what would be valid; the CLI prints it after "iamx: "."""


@dataclass(frozen=True)
class EnvInfo:
    """The environment of a run, as its log records it (the `"env"` of `/run/config`).

    Attributes:
        name: the env's label: the run id's middle part ("4x4", "Taxi-v4"); the report's "map"
            dimension (rows, panels, IQM strata).
        kind: "microrts" or "gymnasium".
        solve_threshold: t_solve is the first episode with return >= this; None: never solved.
        first_threshold: t_first is the first episode with return > this; None: undefined.
        invalid_names: the env's own invalid-action counters (μRTS: a_null, a_busy, a_owner).
        source: what the run was started with (a map, an XML path, a gymnasium id); None if
            not recorded.
        recorded: False for a log written before the environment axis, whose env is assumed:
            μRTS with the study's thresholds, named by the config's map.
        action_components: how many components the env's action has (the length of its
            recorded nvec: 1 for a Discrete action); None if not recorded.
    """

    name: str
    kind: str = "microrts"
    solve_threshold: float | None = SOLVE_RETURN
    first_threshold: float | None = MICRORTS_FIRST_RETURN
    invalid_names: tuple[str, ...] = MICRORTS_COUNTS
    source: str | None = None
    recorded: bool = True
    # describes the env rather than naming it: two EnvInfo are equal when they name one env
    action_components: int | None = field(default=None, compare=False)

    @property
    def is_microrts(self) -> bool:
        """True for a μRTS map (the native env)."""
        return self.kind == "microrts"

    @property
    def study_thresholds(self) -> bool:
        """True if the thresholds are the study's (solve 40, first 0)."""
        return (self.solve_threshold, self.first_threshold) == (
            SOLVE_RETURN,
            MICRORTS_FIRST_RETURN,
        )

    def to_json(self) -> dict[str, Any]:
        """{name, kind, source, solve_threshold, first_threshold, invalid_names, recorded}."""
        return {
            "name": self.name,
            "kind": self.kind,
            "source": self.source,
            "solve_threshold": self.solve_threshold,
            "first_threshold": self.first_threshold,
            "invalid_names": list(self.invalid_names),
            "recorded": self.recorded,
        }


@dataclass(frozen=True)
class RunConfig:
    """The parts of a run's config the report needs.

    Attributes:
        algo: variant name as in the config ("on-piam", "penalty-0.01", ...).
        map: map as in the config ("4x4", "10x10", an XML path, "Taxi-v4", ...).
        seed: the run's seed.
        total_steps: the run's T, the denominator of t_first / t_solve.
        env: the run's environment (`EnvInfo`; assumed μRTS for a log from before it was
            recorded). `env.name` is what the report groups by.
    """

    algo: str
    map: str
    seed: int
    total_steps: int
    env: EnvInfo = None  # type: ignore[assignment]  # filled in by __post_init__

    def __post_init__(self) -> None:
        if self.env is None:
            object.__setattr__(self, "env", EnvInfo(self.map, source=self.map, recorded=False))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def env_info(env: Any, map_name: str) -> EnvInfo:
    """The `EnvInfo` of a `/run/config` "env" value (None: not recorded, an older log of the
    μRTS map `map_name`). Raises ReportError naming the field of a malformed one.

    A threshold key that is absent takes the kind's default: μRTS the study's (40, 0), any
    other env none (a null value always means none)."""
    if env is None:
        return EnvInfo(map_name, source=map_name, recorded=False)
    if not isinstance(env, Mapping):
        raise ReportError(f"has an unusable /run/config: env: expected an object, found {env!r}")
    problems = []
    name = env.get("name", map_name)
    kind = env.get("kind", "microrts")
    source = env.get("source")
    for key, value in (("name", name), ("kind", kind)):
        if not isinstance(value, str) or not value:
            problems.append(f"env.{key}: expected a non-empty string, found {value!r}")
    if source is not None and not isinstance(source, str):
        problems.append(f"env.source: expected a string, found {source!r}")
    microrts = kind == "microrts"
    thresholds = {}
    for key, default in (
        ("solve_threshold", SOLVE_RETURN),
        ("first_threshold", MICRORTS_FIRST_RETURN),
    ):
        value = env.get(key, default if microrts else None)
        if value is not None and not _is_number(value):
            problems.append(f"env.{key}: expected a finite number or null, found {value!r}")
        thresholds[key] = None if value is None else float(value)
    names = env.get("invalid_names", list(MICRORTS_COUNTS) if microrts else [])
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        problems.append(f"env.invalid_names: expected a list of strings, found {names!r}")
        names = []
    if problems:
        raise ReportError("has an unusable /run/config: " + "; ".join(problems))
    return EnvInfo(
        name=name,
        kind=kind,
        solve_threshold=thresholds["solve_threshold"],
        first_threshold=thresholds["first_threshold"],
        invalid_names=tuple(names),
        source=source,
        action_components=len(nvec) if isinstance(nvec := env.get("nvec"), list) else None,
    )


def run_config(log: RunLog) -> RunConfig:
    """The report's view of a run's config; raises ReportError if it is missing or malformed.

    Config messages are merged in file order, so the last `/run/config` message wins for every key
    it sets (a resumed segment may re-state the config) while keys only an earlier message set
    survive. The fields are read from the message's "config" dict; `seed` falls back to the
    message's top-level "seed" (the writer records it there too). The environment is the
    message's top-level "env" (the last one given; `env_info`).
    """
    merged: dict[str, Any] = {}
    top_seed: Any = None
    env: Any = None
    for message in log.configs:
        inner = message.get("config")
        if isinstance(inner, dict):
            merged.update(inner)
        if "seed" in message:
            top_seed = message["seed"]
        if message.get("env") is not None:
            env = message["env"]
    if not log.configs:
        raise ReportError("has no /run/config message (the log is damaged before its first one)")
    merged.setdefault("seed", top_seed)
    problems = []
    for key, kind in (("algo", str), ("map", str), ("seed", int), ("total_steps", int)):
        value = merged.get(key)
        if not isinstance(value, kind) or isinstance(value, bool):
            problems.append(f"config.{key}: expected {kind.__name__}, found {value!r}")
    if not problems and merged["total_steps"] <= 0:
        problems.append(f"config.total_steps: expected > 0, found {merged['total_steps']!r}")
    if problems:
        raise ReportError("has an unusable /run/config: " + "; ".join(problems))
    return RunConfig(
        merged["algo"],
        merged["map"],
        merged["seed"],
        merged["total_steps"],
        env_info(env, merged["map"]),
    )


# ------------------------------------------------------------------------------------------------
# Pure functions on episode sequences


def last_mean(values: Sequence[float], n: int = LAST_N) -> float | None:
    """Mean of the last `n` values (all of them if fewer); None for an empty sequence."""
    tail = list(values)[-n:]
    return math.fsum(tail) / len(tail) if tail else None


def first_step(episodes: Sequence[Episode], threshold: float | None, *, strict: bool) -> int | None:
    """Step of the first episode (file order) whose return is > (strict) or >= `threshold`;
    None if none is, or if there is no threshold."""
    if threshold is None:
        return None
    for episode in episodes:
        r = episode["r_episode"]
        if r > threshold if strict else r >= threshold:
            return int(episode["step"])
    return None


SOLVED_WINDOW = 100
"""Episodes in gymnasium's "solved" convention: the mean return of 100 consecutive episodes."""


def first_mean_step(
    episodes: Sequence[Episode], threshold: float | None, window: int = SOLVED_WINDOW
) -> int | None:
    """Step of the episode (file order) that first completes `window` consecutive episodes
    whose mean return is >= `threshold` (gymnasium's "solved"); None if never, if there are
    fewer than `window` episodes, or without a threshold."""
    if threshold is None or len(episodes) < window:
        return None
    returns = np.array([float(e["r_episode"]) for e in episodes])
    means = np.convolve(returns, np.ones(window) / window, mode="valid")
    # the float sum of 100 returns can land a hair below an exact threshold
    hits = np.flatnonzero(means >= threshold - 1e-9 * max(1.0, abs(threshold)))
    return int(episodes[hits[0] + window - 1]["step"]) if hits.size else None


def collide_mr_into_train(train: Sequence[Episode], mr: Sequence[Episode]) -> list[Episode]:
    """The reference's training curve: `train` with each update's FIRST MR episode inserted.

    Models the logging collision of the study's analysis (its training curve received one MR
    episode per update): for every update that has MR episodes, its first one (file order) is
    placed in the training sequence at its step, after every training episode with step <= that
    step (the MR evaluation runs after the update's rollout), before any later one.
    """
    firsts: list[Episode] = []
    seen: set[int] = set()
    for episode in mr:
        if episode["update"] not in seen:
            seen.add(episode["update"])
            firsts.append(episode)
    firsts.sort(key=lambda e: e["step"])  # stable: ties keep file order
    out: list[Episode] = []
    i = 0
    for episode in train:
        while i < len(firsts) and firsts[i]["step"] < episode["step"]:
            out.append(firsts[i])
            i += 1
        out.append(episode)
    out.extend(firsts[i:])
    return out


def episode_count(episode: Episode, name: str) -> int | float | None:
    """The count `name` of one episode; None if it has none. An episode without "a_invalid"
    (written before it was recorded) that has μRTS's three counters gets their sum."""
    value = episode.get(name)
    if value is None and name == "a_invalid" and all(f in episode for f in MICRORTS_COUNTS):
        value = sum(episode[f] for f in MICRORTS_COUNTS)
    return value


def last_count_mean(episodes: Sequence[Episode], name: str, n: int = LAST_N) -> float | None:
    """Mean of count `name` (`episode_count`) over those of the last `n` episodes that have it;
    None if none does."""
    values = [episode_count(e, name) for e in list(episodes)[-n:]]
    present = [float(v) for v in values if v is not None]
    return math.fsum(present) / len(present) if present else None


@dataclass(frozen=True)
class EpisodeMetrics:
    """Table 2 metrics of one episode sequence (training or MR) of one run.

    Attributes:
        episodes: number of episodes in the sequence.
        r_episode: mean return of the last 10 episodes; None without episodes.
        a_null, a_busy, a_owner: mean per-episode μRTS counts over the last 10; None without
            episodes or for an env without them.
        t_first_step, t_solve_step: global step of the first episode with return >
            first_threshold / >= solve_threshold; None when never or without a threshold (0 for
            t_solve in paper-compat mode, as the reference reported, when there is one).
        t_first, t_solve: the same as fractions of the run's total steps; None when never.
        a_invalid: mean per-episode count of actions the mask marked invalid, over the last 10.
        solve_threshold, first_threshold: the thresholds used (the run's env's); None: t_solve
            is "never", t_first undefined.
        t_solve_mean_step, t_solve_mean: step (and fraction) at which the mean of 100
            consecutive episodes first reaches solve_threshold (gymnasium's "solved"; not in
            the study, whose t_solve is one episode's return); None when never.
    """

    episodes: int
    r_episode: float | None
    a_null: float | None
    a_busy: float | None
    a_owner: float | None
    t_first_step: int | None
    t_solve_step: int | None
    t_first: float | None
    t_solve: float | None
    a_invalid: float | None = None
    solve_threshold: float | None = SOLVE_RETURN
    first_threshold: float | None = MICRORTS_FIRST_RETURN
    t_solve_mean_step: int | None = None
    t_solve_mean: float | None = None

    @property
    def t_first_defined(self) -> bool:
        """False when the env has no first threshold: t_first is undefined, not "never"."""
        return self.first_threshold is not None

    def to_json(self) -> dict[str, Any]:
        """{"r_episode", "a_null", "a_busy", "a_owner", "a_invalid", "t_first", "t_solve",
        "t_solve_mean100"}, t_* as fractions (null when never, or for t_first when undefined)."""
        return {
            "r_episode": self.r_episode,
            "a_null": self.a_null,
            "a_busy": self.a_busy,
            "a_owner": self.a_owner,
            "a_invalid": self.a_invalid,
            "t_first": self.t_first,
            "t_solve": self.t_solve,
            "t_solve_mean100": self.t_solve_mean,
        }


def episode_metrics(
    episodes: Sequence[Episode],
    total_steps: int,
    *,
    t_first_step: int | None = None,
    override_t_first: bool = False,
    never_solved_as_zero: bool = False,
    solve_threshold: float | None = SOLVE_RETURN,
    first_threshold: float | None = MICRORTS_FIRST_RETURN,
) -> EpisodeMetrics:
    """Metrics of one episode sequence in file order, with the run's env's thresholds.

    `override_t_first` replaces the sequence's own t_first by `t_first_step` (paper-compat MR
    rows); `never_solved_as_zero` reports t_solve = 0 for a run that never solved (paper-compat;
    not for an env without a solve threshold, whose t_solve stays "never"). Without a
    `first_threshold` t_first is None (undefined) whatever `t_first_step` says.
    """
    returns = [float(e["r_episode"]) for e in episodes]
    counts = {f: last_count_mean(episodes, f) for f in COUNT_FIELDS}
    if not override_t_first:
        t_first_step = first_step(episodes, first_threshold, strict=True)
    if first_threshold is None:
        t_first_step = None
    t_solve_step = first_step(episodes, solve_threshold, strict=False)
    if t_solve_step is None and never_solved_as_zero and solve_threshold is not None:
        t_solve_step = 0  # QUIRK (paper-compat only): failed runs look fastest
    t_mean_step = first_mean_step(episodes, solve_threshold)
    return EpisodeMetrics(
        episodes=len(episodes),
        r_episode=last_mean(returns),
        a_null=counts["a_null"],
        a_busy=counts["a_busy"],
        a_owner=counts["a_owner"],
        t_first_step=t_first_step,
        t_solve_step=t_solve_step,
        t_first=None if t_first_step is None else t_first_step / total_steps,
        t_solve=None if t_solve_step is None else t_solve_step / total_steps,
        a_invalid=counts["a_invalid"],
        solve_threshold=solve_threshold,
        first_threshold=first_threshold,
        t_solve_mean_step=t_mean_step,
        t_solve_mean=None if t_mean_step is None else t_mean_step / total_steps,
    )


EVAL_FIELDS = ("r_episode", "length", "a_null", "a_busy", "a_owner", "a_invalid")
"""Per-episode metrics an `/eval` message summarises by mean and std (`iamx.learn.evaluate`).
A gymnasium run's messages have no a_null, a_busy, a_owner; a message from before a_invalid
was recorded gets its mean as the sum of the three means (its std cannot be recovered)."""


@dataclass(frozen=True)
class EvalMetrics:
    """The `/eval` message of one kind a report keeps of a run's log (`kept_evals`).

    Attributes:
        mask_removed: True if the policy played without its mask.
        deterministic: True for a greedy evaluation (each component's mode), False for sampled
            (a message without the field, from before it was recorded, counts as sampled: that
            was the only kind then).
        step: global step of the evaluated checkpoint.
        episodes: number of completed evaluation episodes.
        mean, std: per metric of `EVAL_FIELDS`, the mean and (population) std over the episodes;
            a metric is absent when the message has none (an evaluation that finished no
            episode, a μRTS counter of another env). An older message's a_invalid has a mean
            (the sum of the three counters' means) but no std.
        recorded: how many messages of this kind the log holds (this is one of them).
    """

    mask_removed: bool
    deterministic: bool
    step: int
    episodes: int
    # not hashed (dicts), so a RunMetrics stays hashable; still compared
    mean: Mapping[str, float] = field(hash=False)
    std: Mapping[str, float] = field(hash=False)
    recorded: int = 1

    @property
    def kind(self) -> str:
        """ "mask removed, greedy", "masked, sampled", ..."""
        return (
            f"{'mask removed' if self.mask_removed else 'masked'}, "
            f"{'greedy' if self.deterministic else 'sampled'}"
        )

    @property
    def r_episode(self) -> float | None:
        """Mean return over the evaluation episodes; None if it finished none."""
        return self.mean.get("r_episode")

    def to_json(self) -> dict[str, Any]:
        """The message's content: {mask_removed, deterministic, step, episodes, recorded,
        r_episode: {mean, std}, ...} (a metric without statistics is null)."""
        out: dict[str, Any] = {
            "mask_removed": self.mask_removed,
            "deterministic": self.deterministic,
            "step": self.step,
            "episodes": self.episodes,
            "recorded": self.recorded,
        }
        for name in EVAL_FIELDS:
            out[name] = (
                {"mean": self.mean[name], "std": self.std.get(name)} if name in self.mean else None
            )
        return out


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def eval_kind(message: Mapping[str, Any]) -> tuple[bool, bool] | None:
    """(mask_removed, deterministic) of an `/eval` message; None if it is not one iamx wrote
    (mask_removed not a boolean, or step / episodes not integers)."""
    mask_removed = message.get("mask_removed")
    deterministic = message.get("deterministic", False)
    ints = [message.get("step"), message.get("episodes")]
    if not isinstance(mask_removed, bool) or not isinstance(deterministic, bool):
        return None
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in ints):
        return None
    return mask_removed, deterministic


EVAL_KINDS = ((True, True), (True, False), (False, True), (False, False))
"""(mask_removed, deterministic) kinds in the order reports list them: greedy MR first."""


def kept_evals(messages: Sequence[Mapping[str, Any]]) -> tuple[EvalMetrics, ...]:
    """One `/eval` message of each kind, in `EVAL_KINDS` order: of the latest step evaluated,
    the one with the most episodes, and of those the latest in file order.

    The step comes first because the report describes the run's last policy; the episodes next,
    so that a short look at a run does not replace the longer evaluation it already has.

    Messages that are not iamx `/eval` messages (`eval_kind`) are ignored; a metric whose
    statistics are missing or not finite numbers is left out of `mean` / `std`.
    """
    kept: dict[tuple[bool, bool], Mapping[str, Any]] = {}
    counts: dict[tuple[bool, bool], int] = {}
    for message in messages:
        kind = eval_kind(message)
        if kind is None:
            continue
        # >=: of equal (step, episodes) the later message wins
        held = kept.get(kind)
        if held is None or (message["step"], message["episodes"]) >= (
            held["step"],
            held["episodes"],
        ):
            kept[kind] = message
        counts[kind] = counts.get(kind, 0) + 1
    out = []
    for kind in EVAL_KINDS:
        if kind not in kept:
            continue
        message = kept[kind]
        mean, std = {}, {}
        for name in EVAL_FIELDS:
            stats = message.get(name)
            if (
                isinstance(stats, Mapping)
                and _finite(stats.get("mean"))
                and _finite(stats.get("std"))
            ):
                mean[name], std[name] = float(stats["mean"]), float(stats["std"])
        if "a_invalid" not in mean and all(f in mean for f in MICRORTS_COUNTS):
            # written before a_invalid was recorded: the mean of a sum is the sum of the means
            mean["a_invalid"] = math.fsum(mean[f] for f in MICRORTS_COUNTS)
        out.append(
            EvalMetrics(
                mask_removed=kind[0],
                deterministic=kind[1],
                step=int(message["step"]),
                episodes=int(message["episodes"]),
                mean=mean,
                std=std,
                recorded=counts[kind],
            )
        )
    return tuple(out)


@dataclass(frozen=True)
class RunMetrics:
    """Per-run metrics: what `iamx summary RUN_DIR` prints and Table 2 aggregates.

    Attributes:
        run_id: the run directory's name, e.g. "off-piam__10x10__s3".
        algo, seed, total_steps: from the run's config (`RunConfig`).
        map: the run's environment's name (`EnvInfo.name`: a μRTS map, "Taxi-v4"; the config's
            map for a log from before the environment was recorded), the table's "map".
        steps: the largest global step in the log (episodes and updates); 0 if none.
        complete: True if the log was closed cleanly; False for a salvaged (partial) log. A
            run stopped by a signal closes its log cleanly too (`finished` tells them apart).
        error: the reader's note on where a partial log ends or breaks; None when complete.
        missing_updates: ranges (first, last) of update numbers absent before the log's last
            update (`RunLog.missing_updates`: a run resumed without its log); () when none.
        stopped: True for a run that a signal stopped before its last step (a sweep stopping,
            a preempted job): it closes its log cleanly first, so the log is complete, but its
            returns are mid-training ones and its sweep resumes it. The log cannot tell; the
            report reads it off the run folder's progress.json (`iamx.report.build`).
        train: metrics of the training episodes.
        mr: metrics of the MR evaluation episodes; None when the log has none.
        paper_compat: True if computed with the reference analysis quirks.
        evals: the `/eval` message kept of each kind (`kept_evals`); empty without any.
        env: the run's environment (`EnvInfo`).
        valid_mass: `/update` valid_mass of the first and the last update that logged it (the
            unmasked policy's probability of a valid entry, averaged over the action's
            components); None for an unmasked variant or a log from before it was logged.
        valid_mass_joint: the same for `/update` valid_mass_joint (the probability that an
            unmasked action is valid in every component, what MR plays); None for a log from
            before it was logged.
        valid_mass_components: (k, `valid_mass_c{k}`) of each component at the last update
            that logged them (MultiDiscrete envs); () without them.
    """

    run_id: str
    algo: str
    map: str
    seed: int
    total_steps: int
    steps: int
    complete: bool
    error: str | None
    train: EpisodeMetrics
    mr: EpisodeMetrics | None
    paper_compat: bool = False
    evals: tuple[EvalMetrics, ...] = ()
    env: EnvInfo = None  # type: ignore[assignment]  # filled in by __post_init__
    valid_mass: tuple[float, float] | None = None
    valid_mass_joint: tuple[float, float] | None = None
    valid_mass_components: tuple[tuple[int, float], ...] = ()
    missing_updates: tuple[tuple[int, int], ...] = ()
    stopped: bool = False

    @property
    def finished(self) -> bool:
        """Trained to its end: a complete log of a run that was not `stopped` short of it."""
        return self.complete and not self.stopped

    def __post_init__(self) -> None:
        if self.env is None:
            object.__setattr__(self, "env", EnvInfo(self.map, source=self.map, recorded=False))

    def eval(self, *, mask_removed: bool, deterministic: bool) -> EvalMetrics | None:
        """The kept `/eval` of that kind (`kept_evals`), or None if the run has none."""
        for e in self.evals:
            if (e.mask_removed, e.deterministic) == (mask_removed, deterministic):
                return e
        return None

    def to_json(self) -> dict[str, Any]:
        """Plain-data form (`iamx summary --json`); t_* are fractions of total_steps or null."""
        return {
            "run_id": self.run_id,
            "algo": self.algo,
            "map": self.map,
            "seed": self.seed,
            "env": self.env.to_json(),
            "complete": self.complete,
            "finished": self.finished,
            "missing_updates": [list(gap) for gap in self.missing_updates],
            "steps": self.steps,
            "total_steps": self.total_steps,
            "episodes": {"train": self.train.episodes, "mr": self.mr.episodes if self.mr else 0},
            "train": self.train.to_json(),
            "mr": self.mr.to_json() if self.mr else None,
            "valid_mass": _first_last(self.valid_mass),
            "valid_mass_joint": _first_last(self.valid_mass_joint),
            "valid_mass_components": {str(k): v for k, v in self.valid_mass_components} or None,
        }


def _first_last(pair: tuple[float, float] | None) -> dict[str, float] | None:
    return dict(zip(("first", "last"), pair, strict=True)) if pair else None


# Topics whose steps count towards "steps reached" (resume markers restate an old step).
_STEP_TOPICS = frozenset(
    c.topic for c in (Channel.TRAIN_EPISODE, Channel.MR_EPISODE, Channel.UPDATE)
)


def compute_metrics(log: RunLog, run_id: str, *, paper_compat: bool = False) -> RunMetrics:
    """Per-run metrics of `log` (possibly a salvaged prefix of a killed run).

    Default (principled): training rows from `/episode/train` only, MR rows from `/episode/mr`
    only, t_solve None ("never") when no episode reached the env's solve threshold (μRTS: 40),
    or when it has none; t_first None when never, or when the env has no first threshold.

    `paper_compat=True` reproduces the quirks of the study's own analysis:
      1. t_solve = 0 when never solved (failed runs look fastest);
      2. the training curve also received one MR episode per update (a logging collision):
         modelled by `collide_mr_into_train`, inserting each update's first MR episode into the
         training sequence at that update's step, before the last-10 means and t_first/t_solve;
      3. MR rows reuse the training t_first (of the collided training curve of 2.).

    Raises ReportError if the log has no usable config (see `run_config`).
    """
    config = run_config(log)
    env = config.env
    thresholds = {
        "solve_threshold": env.solve_threshold,
        "first_threshold": env.first_threshold,
    }
    train = log.train_episodes
    mr = log.mr_episodes
    if paper_compat:
        train = collide_mr_into_train(train, mr)  # QUIRK 2
    train_m = episode_metrics(
        train, config.total_steps, never_solved_as_zero=paper_compat, **thresholds
    )
    mr_m = None
    if mr:
        mr_m = episode_metrics(
            mr,
            config.total_steps,
            t_first_step=train_m.t_first_step,
            override_t_first=paper_compat,  # QUIRK 3
            never_solved_as_zero=paper_compat,  # QUIRK 1
            **thresholds,
        )
    steps = [
        int(m.data["step"]) for m in log.messages if m.topic in _STEP_TOPICS and "step" in m.data
    ]
    mass = [u["valid_mass"] for u in log.updates if "valid_mass" in u]
    joint = [u["valid_mass_joint"] for u in log.updates if "valid_mass_joint" in u]
    last = next((u for u in reversed(log.updates) if "valid_mass_c0" in u), {})
    prefix = "valid_mass_c"  # k from 0; a component empty in a whole batch is not logged
    components = tuple(
        sorted((int(k[len(prefix) :]), float(v)) for k, v in last.items() if k.startswith(prefix))
    )
    return RunMetrics(
        run_id=run_id,
        algo=config.algo,
        map=env.name,
        seed=config.seed,
        total_steps=config.total_steps,
        steps=max(steps, default=0),
        complete=log.complete,
        error=log.error,
        missing_updates=tuple(log.missing_updates),
        train=train_m,
        mr=mr_m,
        paper_compat=paper_compat,
        evals=kept_evals(log.evals),
        env=env,
        valid_mass=(float(mass[0]), float(mass[-1])) if mass else None,
        valid_mass_joint=(float(joint[0]), float(joint[-1])) if joint else None,
        valid_mass_components=components,
    )


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _fmt_t(step: int | None, fraction: float | None) -> str:
    return "never" if step is None or fraction is None else f"step {step} ({100 * fraction:.1f}%)"


def threshold_text(env: EnvInfo) -> str:
    """ "t_solve at return >= 40, t_first at return > 0", or with "none (never solved)" /
    "undefined (no first threshold)" where the env has no such threshold."""
    solve = (
        "none (never solved)"
        if env.solve_threshold is None
        else f"at return >= {env.solve_threshold:g}"
    )
    first = (
        "undefined (no first threshold)"
        if env.first_threshold is None
        else f"at return > {env.first_threshold:g}"
    )
    return f"t_solve {solve}, t_first {first}"


def env_text(env: EnvInfo) -> str:
    """One line on a run's environment: name, kind, source, thresholds; for an older log, that
    they are assumed."""
    kind = "μRTS" if env.is_microrts else env.kind
    source = f", {env.source}" if env.source not in (None, env.name) else ""
    assumed = "" if env.recorded else " (not recorded in the log: the study's μRTS defaults)"
    return f"env {env.name} ({kind}{source}): {threshold_text(env)}{assumed}"


def gap_text(gaps: Sequence[tuple[int, int]]) -> str:
    """A log's `missing_updates` in words: "lacks updates 1-3, 7 (resumed without its log?)"."""
    shown = ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in gaps)
    return f"lacks updates {shown} (resumed without its log?)"


def summary_text(metrics: RunMetrics) -> str:
    """Human-readable summary of one run (the non-JSON form of `iamx summary`), lines joined by
    newlines, without a trailing one."""
    m = metrics
    status = "complete" if m.complete else f"partial log: {m.error}"
    if m.missing_updates:
        status += f"; {gap_text(m.missing_updates)}"
    lines = [
        f"run {m.run_id}: {m.algo} on {m.map}, seed {m.seed}",
        f"  {env_text(m.env)}",
        f"  steps {m.steps} of {m.total_steps} ({100 * m.steps / m.total_steps:.1f}%), {status}",
    ]
    if m.paper_compat:
        lines.append("  (paper-compat metrics: the quirks of the study's own analysis)")
    for name, e in (("train", m.train), ("MR", m.mr)):
        if e is None:
            continue
        # μRTS's own counters where the run has them (a gymnasium env has only a_invalid)
        counts = [
            f"{c} {_fmt(getattr(e, c))}"
            for c in MICRORTS_COUNTS
            if getattr(e, c) is not None or m.env.is_microrts
        ]
        counts.append(f"a_invalid {_fmt(e.a_invalid)}")
        lines.append(
            f"  {name}: {e.episodes} episodes; last {LAST_N}: r_episode {_fmt(e.r_episode)}, "
            + ", ".join(counts)
        )
        t_first = (
            _fmt_t(e.t_first_step, e.t_first) if e.t_first_defined else "– (no first threshold)"
        )
        t_solve = _fmt_t(e.t_solve_step, e.t_solve)
        if e.solve_threshold is None:
            t_solve += " (no solve threshold)"
        else:
            mean100 = _fmt_t(e.t_solve_mean_step, e.t_solve_mean)
            thr = f"{e.solve_threshold:g}"
            t_solve += f"; {SOLVED_WINDOW}-episode mean >= {thr}: {mean100}"
        lines.append(f"    t_first {t_first}, t_solve {t_solve}")
    if m.valid_mass_joint and m.valid_mass_components:  # MultiDiscrete: the mean can hide one
        first, last = m.valid_mass_joint
        worst = min(m.valid_mass_components, key=lambda kv: kv[1])[0]
        lines.append(
            f"  valid mass (the unmasked policy's probability that its action is valid in every "
            f"component, what MR plays): {first:.3g} at the first update that logged it, "
            f"{last:.3g} at the last; per component at the last: "
            + ", ".join(f"{k}: {v:.3g}" for k, v in m.valid_mass_components)
            + f" (lowest: component {worst})"
        )
    elif m.valid_mass:
        first, last = m.valid_mass_joint or m.valid_mass
        averaged = " (averaged over its components)" if m.valid_mass_joint is None else ""
        lines.append(
            f"  valid mass (the unmasked policy's probability of a valid action{averaged}): "
            f"{first:.3f} at the first update that logged it, {last:.3f} at the last"
        )
    if not m.evals:
        lines.append(
            "  eval: none recorded (iamx eval RUN --mask-removed [--greedy] --record adds one)"
        )
    for ev in m.evals:
        of = f" (kept of {ev.recorded}: latest step, most episodes)" if ev.recorded > 1 else ""
        head = f"  eval, {ev.kind}: {ev.episodes} episodes, checkpoint at step {ev.step}{of}"
        if not ev.mean:
            lines.append(head + "; no statistics")
            continue
        stats = ", ".join(
            f"{name} {ev.mean[name]:.2f}"
            + (f" ± {ev.std[name]:.2f}" if name in ev.std else " (a_null + a_busy + a_owner)")
            for name in EVAL_FIELDS
            if name in ev.mean
        )
        lines.append(f"{head}: {stats}")
    return "\n".join(lines)  # no trailing newline: the CLI prints it


def summary_json(metrics: RunMetrics) -> dict[str, Any]:
    """The JSON form of `iamx summary --json`: `RunMetrics.to_json()` (with "env": name, kind,
    source, thresholds, counters, and whether the log recorded them) plus "error" (the reader's
    note on a partial log, else null) and "evals" (`EvalMetrics.to_json()` of the kept
    `/eval` message of each kind, greedy mask-removed first; empty without any)."""
    return {
        **metrics.to_json(),
        "error": metrics.error,
        "evals": [e.to_json() for e in metrics.evals],
    }
