"""``iamx sweep``: train every run of a grid file, resumably, locally or on a Ray cluster.

A results directory (default ``results/<grid name>/``, relative to the current directory)::

    RESULTS/
      .lock            flock'ed by the sweep that runs this directory (see iamx.runner.lock)
      grid.toml        copy of the grid file last run here
      manifest.json    every run's state, attempts and last error (see iamx.runner.manifest)
      <run id>/        one run: config.json, train.log, progress.json, run.mcap, checkpoints/

Running the same command again is always safe and is how a sweep is resumed: done runs (final
checkpoint present) are skipped, interrupted ones continue from their checkpoint (the train
command resumes itself, truncating its log back to the checkpoint, so no metric is lost or
duplicated), and failed ones are tried again, up to ``1 + retries`` attempts per sweep.

A grid with ``[final_eval]`` also evaluates every finished run's final policy with the mask
removed (iamx.learn.final_eval): the train command plays, after training, each evaluation that
the run's log does not hold yet, so a run is done once it is trained *and* evaluated. A run
trained before the grid asked, or killed while evaluating, is evaluated by the next sweep
without being trained again; one evaluated by hand with the same settings is left as it is.

Editing the grid file afterwards: adding algorithms, maps or seeds is allowed (the new runs are
added). Changing anything that alters the config of a run that already exists here is refused,
naming the differing settings, because that run's checkpoint and log belong to the old settings;
``--force`` discards those runs' results and trains them again. Comments and formatting do not
matter: the expanded run configs are compared, not the files.

``--only`` (SweepOptions.only) narrows a sweep to the runs whose id matches a glob: everything
above then applies to those runs alone, and the others keep their files and manifest records.

Thread counts: each run gets one torch thread unless ``--threads`` asks for more (the networks
are small: a second thread cost more than it saved, most of all on a busy machine), and keeps
the count it started with (it is written to its config.json), so a run resumed under another
``--threads`` still reproduces an uninterrupted one bit for bit on CPU.

``--set KEY=VALUE`` (SweepOptions.train) sets a config field for every run as the grid's
``[train]`` table would; a run that already exists with another value is refused as for an
edited grid file.
"""

from __future__ import annotations

import fnmatch
import json
import os
import shutil
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from iamx.learn.config import MACHINE_FIELDS, TrainConfig
from iamx.learn.config import config_changes as learn_config_changes
from iamx.learn.final_eval import (
    DONE_MARKER,
    FINAL_CHECKPOINT,
    LATEST_CHECKPOINT,
    RUN_LOG,
    FinalEval,
    missing_final_evals,
    recorded_final_evals,
)
from iamx.learn.spaces import parse_hw
from iamx.runner.executors import (
    EXECUTORS,
    Executor,
    ExecutorError,
    JobOutcome,
    LocalExecutor,
    RayExecutor,
    TrainJob,
    attempts_alone,
    available_cores,
    log_tail,
)
from iamx.runner.grid import Grid, GridError, RunSpec, load_grid
from iamx.runner.lock import ResultsLock, ResultsLocked, is_locked
from iamx.runner.manifest import (
    MANIFEST,
    Manifest,
    ManifestError,
    RunState,
    now_iso,
    write_bytes_atomic,
    write_text_atomic,
)
from iamx.runner.progress import RunProgress, SweepDisplay, format_duration, read_progress

__all__ = [
    "ConfigChanged",
    "SweepError",
    "SweepOptions",
    "SweepResult",
    "config_changes",
    "run_sweep",
    "sweep_main",
]

EXIT_OK, EXIT_FAILED, EXIT_REFUSED, EXIT_INTERRUPTED = 0, 1, 2, 130
GRID_COPY = "grid.toml"
CONFIG = "config.json"


def _finished(run_dir: Path) -> bool:
    # done.json is written by the trainer last and committed with the log, unlike checkpoints
    return (run_dir / FINAL_CHECKPOINT).exists() or (run_dir / DONE_MARKER).exists()


_POLL_S = 0.5
#: SweepOptions.lockstep's default: group runs where it was measured faster (choose_lockstep)
LOCKSTEP_AUTO = "auto"


class SweepError(RuntimeError):
    """A sweep that was refused before any run started; the message says why and what to do."""


class ConfigChanged(SweepError):
    """The grid now gives runs that already exist in the results directory another config."""


class _Terminated(Exception):
    """SIGTERM (a scheduler's preemption, `kill`): stop like Ctrl-C."""


@dataclass(frozen=True)
class SweepOptions:
    """The ``iamx sweep`` flags, as plain data."""

    results: Path | None = None
    """Results directory; None: ``results/<grid name>`` under the current directory."""
    jobs: int | None = None
    """Runs at once (local: default the number of cores; ray: default what the cluster fits)."""
    threads: int | None = None
    """torch threads per run (local only; default 1). New runs only: a run that has started
    keeps the count in its config.json, since results depend on it."""
    train: Mapping[str, Any] = field(default_factory=dict)
    """TrainConfig fields set for every run (``--set KEY=VALUE``, ``--device``), as if the
    grid's ``[train]`` table held them (over its own values)."""
    channels_last: bool = False
    """Train new runs with `TrainConfig.channels_last` (a faster memory layout for the
    convolutions on large maps); like `threads`, a run that has checkpointed keeps its own."""
    retries: int = 1
    """Extra attempts per sweep for a run that fails."""
    force: bool = False
    """Discard and retrain existing runs whose config the grid file has changed."""
    executor: str = "local"
    """One of EXECUTORS."""
    address: str | None = None
    """Ray cluster address HOST:PORT (ray only; None: start or join a local instance)."""
    cpus_per_run: float | None = None
    """Ray CPUs per run (ray only; default 1); also its torch threads (rounded down)."""
    gpus_per_run: float | None = None
    """Ray GPUs per run (ray only; default 0)."""
    dry_run: bool = False
    """List the runs and their state; change nothing."""
    only: tuple[str, ...] = ()
    """Run-id glob patterns (``*__s2``, ``co-iam__*``): the sweep acts only on the runs that
    match one, as if the grid held no others; the rest keep their files and manifest records.
    Empty: every run. This is how a long study runs in its own order of priority."""
    ray_max_retries: int = 3
    """Ray re-runs of a task whose worker died (not a flag: a sweep rarely needs another)."""
    live: bool | None = None
    """Progress bar and per-run lines; None: when stderr is a terminal."""
    status_every: float = 600.0
    """Seconds between plain-text status lines when the display is not live (0: none)."""
    lockstep: int | str = LOCKSTEP_AUTO
    """Up to this many runs of one environment with same-shaped networks train in one process,
    their rollouts' policy forwards batched (iamx.runner.lockstep; local only); 0 or 1: each run
    in its own process; "auto" (the default): where it was measured to be faster, as
    :func:`choose_lockstep` decides."""

    def validate(self) -> None:
        if self.executor not in EXECUTORS:
            raise SweepError(
                f"--executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}"
            )
        if self.jobs is not None and self.jobs < 1:
            raise SweepError(f"--jobs must be >= 1, got {self.jobs}")
        if self.retries < 0:
            raise SweepError(f"--retries must be >= 0, got {self.retries}")
        if not self.status_every >= 0:  # also refuses NaN
            raise SweepError(f"--status-every must be >= 0 seconds, got {self.status_every}")
        if self.threads is not None and self.threads < 1:
            raise SweepError(f"--threads must be >= 1, got {self.threads}")
        if self.lockstep != LOCKSTEP_AUTO and not (
            type(self.lockstep) is int and self.lockstep >= 0
        ):
            raise SweepError(
                f"--lockstep {self.lockstep}: expected auto (the default: where it was measured "
                "faster), 0 (off: one process per run) or N >= 1 (up to N runs per process)"
            )
        if self.lockstep != LOCKSTEP_AUTO and self.lockstep > 1 and self.executor != "local":
            raise SweepError("--lockstep only applies to --executor local")
        if self.threads is not None and self.executor == "ray":
            raise SweepError("--threads only applies to --executor local (ray: --cpus-per-run)")
        if self.executor != "ray":
            given = [
                flag
                for flag, value in (
                    ("--address", self.address),
                    ("--cpus-per-run", self.cpus_per_run),
                    ("--gpus-per-run", self.gpus_per_run),
                )
                if value is not None
            ]
            if given:
                raise SweepError(
                    f"{', '.join(given)} only apply to --executor ray (locally, --jobs sets how "
                    "many runs share the cores)"
                )


@dataclass(frozen=True)
class SweepResult:
    """How a sweep ended."""

    results: Path
    total: int
    done: tuple[str, ...]
    failed: tuple[str, ...] = ()
    interrupted: bool = False
    wall_s: float = 0.0
    errors: dict[str, str] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return EXIT_INTERRUPTED
        return EXIT_OK if len(self.done) == self.total else EXIT_FAILED


def select_runs(runs: list[RunSpec], patterns: tuple[str, ...]) -> list[RunSpec]:
    """The runs whose id matches one of the glob patterns (all of them if there are none), in
    the grid's order. A pattern that matches no run is refused: it is a typo, or a run the grid
    does not have, and a sweep that silently does nothing would look like a finished one."""
    if not patterns:
        return runs
    ids = [spec.run_id for spec in runs]
    unmatched = [p for p in patterns if not any(fnmatch.fnmatchcase(i, p) for i in ids)]
    if unmatched:
        shown = ", ".join(ids[:6]) + (f", … ({len(ids)} runs)" if len(ids) > 6 else "")
        raise SweepError(
            f"--only {', '.join(unmatched)}: matches none of the grid's runs. Run ids read "
            f"ALGORITHM__MAP__sSEED, e.g. {shown}; patterns are globs ('*__s2', 'co-iam__*')"
        )
    return [spec for spec in runs if any(fnmatch.fnmatchcase(spec.run_id, p) for p in patterns)]


def _scope(selected: int, total: int, only: tuple[str, ...]) -> str:
    """'20 runs', or with --only '10 of 20 runs (--only *__s2)'."""
    if not only:
        return f"{total} runs"
    return f"{selected} of {total} runs (--only {','.join(only)})"


# ---- lockstep's default ----------------------------------------------------------------------

#: The most runs `--lockstep auto` puts in one process: the widest stack measured (8 stacked
#: networks: 1.50x one forward each, docs/performance.md); more would only make each run's
#: checkpoints and end wait for the whole group.
AUTO_LOCKSTEP_MAX = 8
#: Games a rollout step plays, at least, for a run to join an auto group: `fast`'s 16 fill the
#: stacked forward (1.30x less CPU per update); `paper`'s one game did not (0.95x).
AUTO_LOCKSTEP_MIN_GAMES = 16


@dataclass(frozen=True)
class LockstepChoice:
    """How a sweep groups its runs into processes, and why (its start line says both)."""

    size: int
    """Runs per process at most; 1: each run in its own process."""
    why: str
    runs: frozenset[str] | None = None
    """The runs that may join a group (None: any that iamx.runner.lockstep.group_key allows)."""

    def line(self) -> str:
        if self.size > 1:
            return f"lockstep groups of up to {self.size} ({self.why})"
        return f"lockstep off ({self.why})"


def _auto_refusal(cfg: TrainConfig) -> str | None:
    """Why `--lockstep auto` leaves this run in a process of its own (None: it may join a
    group): it groups only what docs/performance.md measured faster."""
    from iamx.runner.lockstep import group_key

    if group_key(cfg) is None:
        return "value-based, reference-row and shared-trunk runs train one per process"
    if cfg.preset == "paper":
        # one game a step: a group's update cost 1.05x the runs' alone, only the start-ups
        # were saved, and the study's protocol is timed and compared one run per process
        return "preset paper: at one game a step a group was not faster"
    if cfg.num_envs < AUTO_LOCKSTEP_MIN_GAMES:
        return f"{cfg.num_envs} games a step: it paid at {AUTO_LOCKSTEP_MIN_GAMES}"
    if cfg.device != "cpu":
        return f"device {cfg.device}: not measured there"
    try:
        parse_hw(cfg.map)
    except ValueError:  # another domain's networks stack through vmap: not measured
        return f"{cfg.map}: measured on the μRTS maps only"
    return None


def choose_lockstep(
    requested: int | str,
    configs: Mapping[str, TrainConfig],
    *,
    jobs: int,
    executor: str = "local",
    trained_alone: int = 0,
) -> LockstepChoice:
    """How many runs share a process: `requested` (--lockstep) when it is a number, else the
    automatic rule, the one place it is stated.

    `configs`: the runs this sweep trains (run id -> config), `jobs` the processes at once,
    `trained_alone` how many of the results folder's runs already trained one per process.

    The rule, from docs/performance.md ("Runs side by side", this project's 2-core CPU): a
    lockstep process saves the start-up of each run but its first (~7 s of CPU) and, at `fast`'s
    16 games a step, 1.30x of the CPU of each update. With `--jobs 2` on a busy machine
    (2026-12-24), this rule made a 4-run 10x10 `fast` grid 1.4x faster than one process per run
    (43.3 against 60.1 s, groups of 2) and an 8-run 4x4 one 1.6x (39.8 against 64.3 s, groups of
    4), and the README's smoke grid (6 runs of 74 updates, groups of 3) 1.04x: longer runs
    amortise the start-ups, and only the rollout's forward is shared. At `paper` (one game a step)
    an update cost 1.05x, so `paper` grids stay one run per process, as the study trained.
    So: the local executor, runs that `_auto_refusal` admits, more of them than `jobs` (up to
    `jobs` runs alone already keep the cores busy), at least two of one group key, and no run
    of the folder trained alone (a grid does not mix the two: a run in a group parts from the
    same run alone in its last bits); then N = ceil(runs / jobs), at most AUTO_LOCKSTEP_MAX, so
    the groups fill the `jobs` slots. Ray runs each run as its own task: off.
    """
    if requested != LOCKSTEP_AUTO:
        n = int(requested)
        return LockstepChoice(max(n, 1), f"--lockstep {n}")
    if executor != "local":
        return LockstepChoice(1, f"auto: the {executor} executor runs each run as its own task")
    if not configs:
        return LockstepChoice(1, "auto: no run to train")
    refusals = {rid: _auto_refusal(cfg) for rid, cfg in configs.items()}
    fit = [rid for rid, why in refusals.items() if why is None]
    if not fit:
        return LockstepChoice(1, f"auto: {next(iter(refusals.values()))}")
    if trained_alone:
        return LockstepChoice(
            1,
            f"auto: {trained_alone} run(s) here trained one per process, so the rest do too and "
            "the grid does not mix the two; --lockstep N groups them anyway",
        )
    if len(fit) <= jobs:
        return LockstepChoice(
            1, f"auto: {len(fit)} run(s) to train, no more than {jobs} at once: one process each"
        )
    from iamx.runner.lockstep import group_key

    keys = [group_key(configs[rid]) for rid in fit]
    if len(set(keys)) == len(keys):
        return LockstepChoice(1, "auto: no two runs share an environment and network shapes")
    size = min(AUTO_LOCKSTEP_MAX, -(-len(fit) // jobs))
    return LockstepChoice(
        size,
        f"auto: {len(fit)} {configs[fit[0]].preset} runs to train on the CPU, more than {jobs} "
        "at once: measured faster there, docs/performance.md; --lockstep 0: one process each",
        frozenset(fit),
    )


def count_trained_alone(results: Path, run_ids: Sequence[str]) -> int:
    """How many of these runs have trained (a checkpoint, or finished) in a process of their own
    at some attempt: an attempt in train.log that was not a lockstep group's, or no attempt at
    all (trained by ``iamx train``, or copied here)."""
    count = 0
    for rid in run_ids:
        run_dir = results / rid
        if _finished(run_dir) or (run_dir / LATEST_CHECKPOINT).exists():
            alone = attempts_alone(run_dir)
            count += not alone or any(alone)
    return count


# ---- configs on disk -------------------------------------------------------------------------


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {"<unreadable config.json>": True}
    return data if isinstance(data, dict) else {"<not an object>": True}


def config_changes(
    old: dict[str, Any], new: TrainConfig, *, ignore: tuple[str, ...] = MACHINE_FIELDS
) -> dict[str, tuple[Any, Any]]:
    """Fields whose value differs between a run's saved config.json and the grid's config.

    The `ignore` fields (by default MACHINE_FIELDS; the sweep passes those its grid does not
    set) are not compared. A TrainConfig field absent from the saved file holds its default
    there (a field added to iamx after the run was written, or one that `to_dict` leaves out
    at its default, is no change); a key that is no longer a field reads ``<absent>``.
    """
    return learn_config_changes(old, new, ignore=ignore)


def _changed_runs(
    grid: Grid, runs: list[RunSpec], results: Path
) -> dict[str, dict[str, tuple[Any, Any]]]:
    """Runs that have results (a log or a checkpoint) made with another config than the
    grid's, with their differing fields."""
    ignore = tuple(name for name in MACHINE_FIELDS if name not in grid.train)
    out = {}
    for spec in runs:
        run_dir = results / spec.run_id
        if not (run_dir / "run.mcap").exists() and not (run_dir / "checkpoints").exists():
            continue  # never started: nothing belongs to its old config; it is rewritten
        old = _read_json(run_dir / CONFIG)
        if old is not None:
            diff = config_changes(old, spec.config, ignore=ignore)
            if diff:
                out[spec.run_id] = diff
    return out


def _describe_changes(changed: dict[str, dict[str, tuple[Any, Any]]]) -> str:
    by_change: dict[tuple[str, str, str], list[str]] = {}
    for rid, diff in changed.items():
        for key, (old, new) in diff.items():
            by_change.setdefault((key, repr(old), repr(new)), []).append(rid)
    lines = []
    for (key, old, new), rids in by_change.items():
        shown = ", ".join(rids[:3]) + (f", … ({len(rids)} runs)" if len(rids) > 3 else "")
        lines.append(f"  {key}: {old} -> {new}   [{shown}]")
    return "\n".join(lines)


def _config_for_machine(
    spec: RunSpec, grid: Grid, results: Path, machine: dict[str, Any]
) -> TrainConfig:
    """The config a run trains with: the grid's, with this sweep's MACHINE_FIELDS values
    (`machine`) for those the grid does not set.

    A run with a checkpoint keeps the values in its config.json: the checkpoint resumes only
    under the config it was made with, and both fields are part of it (they change the
    floating-point sums, so an interrupted run continues exactly as if never stopped). So does a
    finished run, whose committed config.json must not change. Every other run gets this
    sweep's values, also one whose config.json an earlier sweep wrote (every sweep writes all
    of them) but which never checkpointed, or lost its checkpoint on a fresh machine: it starts
    from scratch anyway.
    """
    run_dir = results / spec.run_id
    old = _read_json(run_dir / CONFIG) or {}
    bound = _finished(run_dir) or (run_dir / LATEST_CHECKPOINT).exists()
    chosen = {}
    for name, value in machine.items():
        if name in grid.train:
            continue
        saved = old.get(name, getattr(TrainConfig, name))  # absent: the field's default
        usable = type(saved) is type(value) and (name != "torch_threads" or saved > 0)
        chosen[name] = saved if bound and usable else value
    return spec.config.replace(**chosen)


# ---- the sweep -------------------------------------------------------------------------------


def make_executor(options: SweepOptions) -> Executor:
    """The executor the options name (connecting to Ray if asked)."""
    if options.executor == "ray":
        return RayExecutor(
            address=options.address,
            cpus_per_run=1.0 if options.cpus_per_run is None else options.cpus_per_run,
            gpus_per_run=0.0 if options.gpus_per_run is None else options.gpus_per_run,
            max_retries=options.ray_max_retries,
            jobs=options.jobs,
        )
    return LocalExecutor(options.jobs, threads=options.threads)


def results_dir(grid: Grid, options: SweepOptions) -> Path:
    """Absolute results directory (absolute so that Ray workers, whose working directory is
    not ours, write to the same place; not resolved, so a shared mount keeps its name)."""
    return Path(os.path.abspath(options.results or Path("results") / grid.name))


def run_sweep(
    grid_path: str | os.PathLike[str],
    options: SweepOptions = SweepOptions(),
    *,
    stream: TextIO | None = None,
    out: TextIO | None = None,
) -> SweepResult:
    """Train every run of the grid file that is not done yet; see the module docstring.

    `stream` gets progress and messages (default stderr), `out` the --dry-run listing (default
    stdout).

    Raises GridError (bad grid file: nothing is written), SweepError / ConfigChanged,
    ResultsLocked (another sweep holds the directory), ExecutorError, ManifestError.
    """
    stream = stream if stream is not None else sys.stderr
    options.validate()
    grid = load_grid(grid_path, train=options.train)
    every = grid.runs()
    runs = select_runs(every, options.only)
    scope = _scope(len(runs), len(every), options.only)
    results = results_dir(grid, options)
    if results.exists() and not results.is_dir():
        raise SweepError(f"--out {results}: a file, expected a results directory")
    if (results / RUN_LOG).is_file():  # the runs would go inside one run's folder
        raise SweepError(
            f"--out {results}: a run's folder (it holds {RUN_LOG}), expected a results "
            f"directory, e.g. {results.parent}"
        )
    if options.dry_run:
        _dry_run(grid, runs, results, options, out if out is not None else sys.stdout, scope)
        return SweepResult(results, len(runs), ())

    with make_executor(options) as executor:
        results.mkdir(parents=True, exist_ok=True)
        with ResultsLock(results):
            manifest = _prepare(
                grid, every, runs, results, options, executor, Path(grid_path), stream
            )
            return _execute(grid, runs, results, options, executor, manifest, stream, scope)


def _prepare(
    grid: Grid,
    every: list[RunSpec],
    runs: list[RunSpec],
    results: Path,
    options: SweepOptions,
    executor: Executor,
    grid_path: Path,
    stream: TextIO,
) -> Manifest:
    """Refuse changed configs (unless --force), then write grid.toml, config.json files and the
    manifest, reconciled with what is on disk. `runs` are the runs this sweep acts on (--only),
    `every` all of the grid's: the manifest names every one (reports count a grid's progress
    from it), but the files of runs outside `runs` are left alone."""
    changed = _changed_runs(grid, runs, results)
    if changed and not options.force:
        raise ConfigChanged(
            f"{results} already holds {len(changed)} run(s) that the grid file now configures "
            f"differently:\n{_describe_changes(changed)}\nAdding algorithms, maps or seeds is "
            "fine, but an existing run's checkpoint and log belong to its old settings. Restore "
            "them, use another --out directory, or pass --force to discard these runs' "
            "results and train them again."
        )
    manifest = Manifest.load(results / MANIFEST, grid.name)
    for spec in every:  # in the grid's order
        # RUNNING: its sweep died (we hold the lock now), so it was interrupted
        if spec.run_id not in manifest or manifest.get(spec.run_id).state == RunState.RUNNING:
            manifest.set(spec.run_id, save=False, state=RunState.PENDING)
    for rid in changed:  # --force: these start from scratch
        shutil.rmtree(results / rid, ignore_errors=True)
        manifest.set(rid, save=False, state=RunState.PENDING, attempts=0, error=None)
        print(f"--force: discarded the results of {rid} (config changed)", file=stream)

    write_bytes_atomic(results / GRID_COPY, grid_path.read_bytes())
    machine = {"torch_threads": executor.threads_per_run(), "channels_last": options.channels_last}
    for spec in runs:
        run_dir = results / spec.run_id
        run_dir.mkdir(exist_ok=True)
        cfg = _config_for_machine(spec, grid, results, machine)
        text = json.dumps(cfg.to_dict(), indent=2) + "\n"
        if _read_json(run_dir / CONFIG) != cfg.to_dict():
            write_text_atomic(run_dir / CONFIG, text)
        record = manifest.get(spec.run_id)
        if _finished(run_dir):
            if record.state != RunState.DONE:
                manifest.set(spec.run_id, save=False, state=RunState.DONE, error=None)
        elif record.state == RunState.DONE:
            # DONE without final.pt: its files were removed, so it is to start again
            manifest.set(spec.run_id, save=False, state=RunState.PENDING)
    manifest.save()
    return manifest


def _execute(
    grid: Grid,
    runs: list[RunSpec],
    results: Path,
    options: SweepOptions,
    executor: Executor,
    manifest: Manifest,
    stream: TextIO,
    scope: str,
) -> SweepResult:
    t0 = time.monotonic()
    by_id = {spec.run_id: spec for spec in runs}
    totals = {s.run_id: s.config.num_updates * s.config.batch_size for s in runs}
    steps: dict[str, int] = {}
    for spec in runs:
        p = read_progress(results / spec.run_id)
        done = manifest.get(spec.run_id).state == RunState.DONE
        steps[spec.run_id] = totals[spec.run_id] if done else (p.step if p else 0)
    # A done run whose log lacks an evaluation the grid's [final_eval] asks for goes through the
    # same train command again: training finds nothing to do, then the evaluation is played.
    due = {rid for rid in by_id if missing_final_evals(results / rid, grid.final_eval)}
    queue = deque(rid for rid in by_id if manifest.get(rid).state != RunState.DONE or rid in due)
    budget = dict.fromkeys(queue, 1 + options.retries)
    counts = manifest.counts(by_id)
    to_train = sum(manifest.get(rid).state != RunState.DONE for rid in queue)
    evals = f", {len(queue) - to_train} to evaluate" if len(queue) > to_train else ""
    lockstep = choose_lockstep(
        options.lockstep,
        {
            rid: _saved_config(results / rid) or by_id[rid].config
            for rid in queue
            if manifest.get(rid).state != RunState.DONE
        },
        jobs=executor.capacity(),
        executor=executor.name,
        trained_alone=count_trained_alone(results, [spec.run_id for spec in grid.runs()]),
    )
    print(
        f"sweep {grid.name}: {scope}, {counts[RunState.DONE]} done, "
        f"{to_train} to run{evals} -> {results}\n  executor: {executor.describe()}"
        + (", channels-last layout for new runs" if options.channels_last else "")
        + f"\n  {lockstep.line()}",
        file=stream,
        flush=True,
    )
    display = SweepDisplay(
        grid.name,
        len(runs),
        sum(totals.values()),
        max(1, min(executor.capacity(), len(queue))),
        stream=stream,
        live=options.live,
        status_every=options.status_every,
    )
    # run id -> its progress.json as this attempt found it, to tell what the attempt did
    running: dict[str, RunProgress | None] = {}
    interrupted = False
    previous = _on_sigterm()
    try:
        while queue or executor.in_flight():
            while queue and executor.in_flight() < executor.capacity():
                jobs = []
                for rid in _next_group(queue, results, lockstep.size, lockstep.runs):
                    record = manifest.set(
                        rid,
                        state=RunState.RUNNING,
                        attempts=manifest.get(rid).attempts + 1,
                        started=now_iso(),
                        finished=None,
                        returncode=None,
                        host=None,
                        executor=executor.name,
                    )
                    budget[rid] -= 1
                    running[rid] = read_progress(results / rid)
                    threads = _read_json(results / rid / CONFIG) or {}
                    jobs.append(
                        TrainJob(
                            rid,
                            results / rid,
                            int(threads.get("torch_threads") or 1),
                            record.attempts,
                            grid.final_eval,
                        )
                    )
                if len(jobs) > 1 and isinstance(executor, LocalExecutor):
                    executor.submit_group(jobs)
                else:
                    executor.submit(jobs[0])
            for outcome in executor.wait(_POLL_S):
                before = running.pop(outcome.run_id, None)
                retry = _finish(
                    outcome,
                    results,
                    manifest,
                    budget,
                    display,
                    len(runs),
                    by_id,
                    grid.final_eval,
                    before,
                )
                if retry:
                    queue.append(outcome.run_id)
                if manifest.get(outcome.run_id).state == RunState.DONE:
                    steps[outcome.run_id] = totals[outcome.run_id]
            progress: dict[str, RunProgress | None] = {}
            for rid in running:
                p = read_progress(results / rid)
                progress[rid] = p
                if p is not None:
                    steps[rid] = p.step
            display.refresh(manifest.counts(by_id)[RunState.DONE], sum(steps.values()), progress)
    except (KeyboardInterrupt, _Terminated):
        interrupted = True
        if running:
            display.event(
                f"stopping: {len(running)} run(s) finish the update in progress and checkpoint "
                "(Ctrl-C again: stop them now, losing the updates since their last checkpoint)"
            )
        executor.shutdown()
        for rid in running:
            manifest.set(rid, save=False, state=RunState.PENDING, finished=now_iso())
        manifest.save()
    finally:
        _restore_sigterm(previous)
        display.close()

    counts_now = {rid: manifest.get(rid) for rid in by_id}
    done = tuple(rid for rid, r in counts_now.items() if r.state == RunState.DONE)
    failed = tuple(rid for rid, r in counts_now.items() if r.state == RunState.FAILED)
    return SweepResult(
        results,
        len(runs),
        done,
        failed,
        interrupted,
        time.monotonic() - t0,
        {rid: counts_now[rid].error or "" for rid in failed},
    )


def _saved_config(run_dir: Path) -> TrainConfig | None:
    """The config.json this sweep wrote for a run (None: missing or unreadable)."""
    saved = _read_json(run_dir / CONFIG)
    try:
        return TrainConfig.from_dict(saved) if saved else None
    except (TypeError, ValueError):  # unreadable: the run's own process says why
        return None


def _next_group(
    queue: deque[str], results: Path, size: int, allowed: frozenset[str] | None = None
) -> list[str]:
    """The next runs to start in one process: the queue's first, and with `size` > 1 (--lockstep)
    up to size - 1 more of the queue that can share its group (iamx.runner.lockstep.group_key:
    one environment, same-shaped networks, the same torch threads) and are `allowed` (None:
    any), taken out of the queue in its order."""
    first = queue.popleft()
    if size <= 1 or (allowed is not None and first not in allowed):
        return [first]
    from iamx.runner.lockstep import group_key

    def key(rid: str) -> Any:
        if allowed is not None and rid not in allowed:
            return None
        cfg = _saved_config(results / rid)
        return group_key(cfg) if cfg else None

    own = key(first)
    if own is None:
        return [first]
    group = [first]
    for rid in list(queue):
        if len(group) >= size:
            break
        if key(rid) == own:
            queue.remove(rid)
            group.append(rid)
    return group


def _finish(
    outcome: JobOutcome,
    results: Path,
    manifest: Manifest,
    budget: dict[str, int],
    display: SweepDisplay,
    total: int,
    by_id: dict[str, RunSpec],
    final_eval: FinalEval | None = None,
    before: RunProgress | None = None,
) -> bool:
    """Record an attempt's end; True if the run should be tried again in this sweep.

    `before` is the run's progress report when the attempt started."""
    rid = outcome.run_id
    run_dir = results / rid
    common = {"finished": now_iso(), "returncode": outcome.returncode, "host": outcome.host}
    # Done means the final checkpoint exists (the same test a later sweep uses), whatever the
    # exit status: a process killed after writing it has nothing left to do but the final
    # evaluation, which the next attempt (or sweep) plays.
    missing = missing_final_evals(run_dir, final_eval)
    if _finished(run_dir) and not missing:
        manifest.set(rid, state=RunState.DONE, error=None, **common)
        n_done = manifest.counts(by_id)[RunState.DONE]
        p = read_progress(run_dir)
        ret = "" if p is None or p.recent_return is None else f", return {p.recent_return:.2f}"
        if final_eval is not None:
            played = recorded_final_evals(run_dir, final_eval)
            ret += "".join(f", MR {m} {e['r_episode']['mean']:.2f}" for m, e in played.items())
        # "done in 15m" after a resume would read as the run's time: say where the attempt began
        resumed = p is not None and p != before and p.resumed_from is not None
        took = format_duration(outcome.wall_s) + (
            f" (from step {p.resumed_from:,})" if resumed else ""
        )
        display.event(f"[{n_done}/{total}] {rid} done in {took}{ret}")
        return False
    if missing and _finished(run_dir):
        why = f"trained, but its final evaluation ({', '.join(missing)}) was not recorded"
    elif outcome.returncode is None:
        why = outcome.detail or "the executor lost it"
    elif outcome.returncode < 0:
        why = f"killed by {signal.Signals(-outcome.returncode).name}"
    elif outcome.returncode == 0:
        why = "exited 0 without writing checkpoints/final.pt"
    else:
        why = f"exit status {outcome.returncode}"
    tail = log_tail(run_dir)
    error = why + (f"; last lines of train.log:\n{tail}" if tail else "")
    manifest.set(rid, state=RunState.FAILED, error=error, **common)
    last = tail.splitlines()[-1] if tail else why
    if budget.get(rid, 0) > 0:
        display.event(f"{rid} failed ({why}: {last}); retrying ({budget[rid]} attempts left)")
        return True
    display.event(f"{rid} FAILED ({why}): {last}\n  see {run_dir / 'train.log'}")
    return False


def _on_sigterm() -> Any:
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum: int, frame: FrameType | None) -> None:
        raise _Terminated()

    return signal.signal(signal.SIGTERM, handler)


def _restore_sigterm(previous: Any) -> None:
    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


# ---- --dry-run -------------------------------------------------------------------------------


def _dry_run(
    grid: Grid, runs: list[RunSpec], results: Path, options: SweepOptions, out: TextIO, scope: str
) -> None:
    """Print every run and its state; read only (takes no lock, writes nothing)."""
    manifest = Manifest.load(results / MANIFEST, grid.name) if results.exists() else None
    holder = is_locked(results) if results.exists() else None
    where = str(results) if results.exists() else f"{results} (no results yet)"
    print(f"grid {grid.name}: {scope} -> {where}", file=out)
    if grid.description:
        print(f"  {grid.description}", file=out)
    if holder:
        print(f"  a sweep is running on it now ({holder})", file=out)
    width = max(len(s.run_id) for s in runs)
    print(f"{'run':<{width}}  {'state':<12} {'steps':>21}  attempts", file=out)
    tally: dict[str, int] = {}
    to_train: dict[str, TrainConfig] = {}
    for spec in runs:
        run_dir = results / spec.run_id
        record = manifest.get(spec.run_id) if manifest else None
        total = spec.config.num_updates * spec.config.batch_size
        if _finished(run_dir):
            state, step = "done", total
            if missing_final_evals(run_dir, grid.final_eval):
                state = "to evaluate"  # trained; its [final_eval] is not in its log yet
        else:
            p = read_progress(run_dir)
            step = p.step if p else 0
            state = record.state.value if record else "pending"
            if state == "running" and not holder:
                state = "interrupted"
        tally[state] = tally.get(state, 0) + 1
        if state not in ("done", "to evaluate"):
            to_train[spec.run_id] = _saved_config(run_dir) or spec.config
        attempts = record.attempts if record else 0
        print(
            f"{spec.run_id:<{width}}  {state:<12} {f'{step:,}/{total:,}':>21}  {attempts}",
            file=out,
        )
        if state == "failed" and record and record.error:
            print(f"{'':<{width}}    {record.error.splitlines()[0]}", file=out)
    print(", ".join(f"{n} {s}" for s, n in tally.items()), file=out)
    lockstep = choose_lockstep(
        options.lockstep,
        to_train,
        jobs=options.jobs or available_cores(),
        executor=options.executor,
        trained_alone=count_trained_alone(results, [spec.run_id for spec in grid.runs()]),
    )
    print(lockstep.line(), file=out)
    changed = _changed_runs(grid, runs, results) if results.exists() else {}
    if changed:
        verb = "would discard and retrain" if options.force else "would refuse (without --force)"
        print(f"config changed for {len(changed)} existing run(s); a sweep {verb}:", file=out)
        print(_describe_changes(changed), file=out)


# ---- the command -----------------------------------------------------------------------------


def sweep_main(grid_path: str, options: SweepOptions, *, stream: TextIO | None = None) -> int:
    """``iamx sweep``: run, print the outcome, return the exit status.

    0: every run of the grid is done; 1: some failed (their last error is printed); 2: refused,
    nothing ran (bad grid file, changed configs, directory locked, executor unavailable); 130:
    interrupted (Ctrl-C or SIGTERM; run the same command to resume).
    """
    stream = stream if stream is not None else sys.stderr
    try:
        result = run_sweep(grid_path, options, stream=stream)
    except (GridError, SweepError, ResultsLocked, ExecutorError, ManifestError) as e:
        print(f"iamx sweep: {e}", file=stream)
        return EXIT_REFUSED
    if options.dry_run:
        return EXIT_OK
    took = format_duration(result.wall_s)
    if result.interrupted:
        print(
            f"interrupted after {took}: {len(result.done)}/{result.total} runs done; run the "
            "same command again to resume",
            file=stream,
        )
    elif result.failed:
        print(
            f"{len(result.done)}/{result.total} runs done, {len(result.failed)} failed "
            f"({', '.join(result.failed)}), in {took}; details in {result.results / MANIFEST}. "
            "Run the same command again to retry them.",
            file=stream,
        )
    else:
        print(f"{result.total}/{result.total} runs done in {took} -> {result.results}", file=stream)
    return result.exit_code
