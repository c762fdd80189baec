"""`iamx sweep --lockstep auto` (the default): runs share a process only where that was measured
faster (iamx.runner.sweep.choose_lockstep), and the start line says what was chosen and why."""

from __future__ import annotations

from pathlib import Path

import pytest

from iamx.learn.config import TrainConfig, preset_config
from iamx.learn.final_eval import DONE_MARKER
from iamx.runner.executors import TrainJob, _open_log
from iamx.runner.sweep import (
    AUTO_LOCKSTEP_MAX,
    SweepError,
    SweepOptions,
    choose_lockstep,
    count_trained_alone,
)
from tests.runner.conftest import manifest, sweep_here, write_grid


def _runs(n: int, preset: str = "fast", algo: str = "on-piam", **kw) -> dict[str, TrainConfig]:
    """n seeds of one variant on 10x10: one group key."""
    return {
        f"{algo}__10x10__s{s}": preset_config(preset, algo=algo, map="10x10", seed=s, **kw)
        for s in range(1, n + 1)
    }


def test_auto_groups_fast_runs_beyond_the_jobs_to_fill_them():
    four = _runs(4)
    choice = choose_lockstep("auto", four, jobs=2)
    assert choice.size == 2 and choice.runs == frozenset(four)
    assert choice.line().startswith("lockstep groups of up to 2 (auto: 4 fast runs")
    assert choose_lockstep("auto", _runs(5), jobs=2).size == 3  # ceil(5 / 2): 2 groups, 1 left
    assert choose_lockstep("auto", _runs(3), jobs=1).size == 3
    assert choose_lockstep("auto", _runs(20), jobs=1).size == AUTO_LOCKSTEP_MAX == 8
    # runs auto leaves alone do not count towards the groups nor join them
    mixed = {**_runs(3), **_runs(3, algo="dqn-mask")}
    choice = choose_lockstep("auto", mixed, jobs=2)
    assert choice.size == 2 and choice.runs == frozenset(_runs(3))


@pytest.mark.parametrize(
    ("configs", "jobs", "executor", "alone", "why"),
    [
        # the study's protocol: one game a step, where a group was not faster
        (_runs(8, "paper"), 2, "local", 0, "preset paper"),
        (_runs(1), 1, "local", 0, "1 run(s) to train, no more than 1 at once"),
        (_runs(2), 2, "local", 0, "2 run(s) to train, no more than 2 at once"),
        (_runs(8), 2, "ray", 0, "the ray executor runs each run as its own task"),
        (_runs(8), 2, "local", 1, "1 run(s) here trained one per process"),
        (_runs(8, algo="dqn-mask"), 2, "local", 0, "value-based"),
        (_runs(8, device="cuda"), 2, "local", 0, "device cuda: not measured"),
        (_runs(8, num_envs=4), 2, "local", 0, "4 games a step"),
        (
            {
                f"on-piam__Taxi-v4__s{s}": preset_config("taxi", map="Taxi-v4", seed=s)
                for s in (1, 2, 3)
            },
            1,
            "local",
            0,
            "measured on the μRTS maps only",
        ),
        (
            {f"on-piam__{m}__s1": preset_config("fast", map=m) for m in ("4x4", "10x10", "24x24")},
            1,
            "local",
            0,
            "no two runs share",
        ),
        ({}, 2, "local", 0, "no run to train"),
    ],
)
def test_auto_keeps_one_process_per_run_elsewhere(configs, jobs, executor, alone, why):
    choice = choose_lockstep("auto", configs, jobs=jobs, executor=executor, trained_alone=alone)
    assert choice.size == 1 and choice.runs is None
    assert choice.line().startswith("lockstep off (auto: ") and why in choice.line()


def test_a_number_is_obeyed():
    assert choose_lockstep(3, _runs(1, "paper"), jobs=4).line() == (
        "lockstep groups of up to 3 (--lockstep 3)"
    )
    off = choose_lockstep(0, _runs(8), jobs=1)
    assert off.size == 1 and off.line() == "lockstep off (--lockstep 0)"


def _trained(run_dir: Path, *executors: str) -> Path:
    """A finished run whose train.log holds one sweep attempt per executor label."""
    run_dir.mkdir(parents=True)
    for attempt, label in enumerate(executors, 1):
        _open_log(TrainJob(run_dir.name, run_dir, 1, attempt), ["cmd"], label).close()
    (run_dir / DONE_MARKER).write_text("{}")
    return run_dir


def test_runs_trained_alone_are_counted(tmp_path):
    _trained(tmp_path / "alone", "local")
    _trained(tmp_path / "grouped", "local, lockstep", "local, lockstep")
    _trained(tmp_path / "both", "local, lockstep", "local")
    _trained(tmp_path / "by-hand")  # no sweep attempt: `iamx train`, or copied in
    never = tmp_path / "never"  # an attempt that has not checkpointed: it has trained nothing
    never.mkdir()
    _open_log(TrainJob("never", never, 1, 1), ["cmd"], "local").close()
    ids = ["alone", "grouped", "both", "by-hand", "never", "missing"]
    assert count_trained_alone(tmp_path, ids) == 3
    assert count_trained_alone(tmp_path, ["grouped", "never"]) == 0


#: 3 runs of one variant on 4x4 at `fast` (16 games a step), one update of 512 steps each.
FAST = {
    "name": "fast3",
    "algorithms": ["on-piam"],
    "maps": ["4x4"],
    "seeds": [1, 2, 3],
    "preset": "fast",
    "total_steps": 512,
    "train": {
        "num_steps": 32,
        "update_epochs": 1,
        "num_minibatches": 4,
        "mr_steps": 256,
        "mr_num_envs": 1,
        "torch_threads": 1,
    },
}


def test_the_dry_run_says_what_a_sweep_would_choose(tmp_path, capsys):
    grid = write_grid(tmp_path / "fast3.toml", FAST)
    results = tmp_path / "r"
    rc, out, _ = sweep_here(capsys, grid, results, "--jobs", "2", "--dry-run")
    assert rc == 0 and "lockstep groups of up to 2 (auto: 3 fast runs" in out
    rc, out, _ = sweep_here(capsys, grid, results, "--jobs", "2", "--dry-run", "--lockstep", "0")
    assert rc == 0 and "lockstep off (--lockstep 0)" in out
    rc, out, _ = sweep_here(capsys, grid, results, "--executor", "ray", "--dry-run")
    assert rc == 0 and "lockstep off (auto: the ray executor" in out
    paper = write_grid(tmp_path / "paper.toml", {**FAST, "preset": "paper", "train": {}})
    rc, out, _ = sweep_here(capsys, paper, results, "--jobs", "1", "--dry-run")
    assert rc == 0 and "lockstep off (auto: preset paper" in out
    # a run of the folder trained alone: the rest of the grid trains alone too
    _trained(results / "on-piam__4x4__s1", "local")
    rc, out, _ = sweep_here(capsys, grid, results, "--jobs", "1", "--dry-run")
    assert rc == 0 and "lockstep off (auto: 1 run(s) here trained one per process" in out
    assert not (results / "manifest.json").exists()


@pytest.mark.parametrize("value", ["foo", "-1", "1.5", ""])
def test_a_bad_lockstep_value_is_one_line_naming_the_valid_ones(tmp_path, capsys, value):
    grid = write_grid(tmp_path / "fast3.toml", FAST)
    rc, out, err = sweep_here(capsys, grid, tmp_path / "r", "--lockstep", value)
    assert rc == 2 and not out
    assert len(err.strip().splitlines()) == 1, err
    assert f"--lockstep {value}: expected auto" in err and "0 (off" in err and "N >= 1" in err
    assert not (tmp_path / "r").exists()
    with pytest.raises(SweepError, match="expected auto"):
        SweepOptions(lockstep=value).validate()


def test_a_default_sweep_groups_a_fast_grid(tmp_path, capsys):
    grid = write_grid(tmp_path / "fast3.toml", {**FAST, "seeds": [1, 2]})
    results = tmp_path / "r"
    rc, _, err = sweep_here(capsys, grid, results, "--jobs", "1")
    assert rc == 0, err
    start = [ln for ln in err.splitlines() if "lockstep" in ln]
    assert start[0] == (
        "  lockstep groups of up to 2 (auto: 2 fast runs to train on the CPU, more than 1 at "
        "once: measured faster there, docs/performance.md; --lockstep 0: one process each)"
    )
    for rid in ("on-piam__4x4__s1", "on-piam__4x4__s2"):
        assert manifest(results)["runs"][rid]["state"] == "done"
        assert "lockstep: trains in one group with" in (results / rid / "train.log").read_text()
