"""A sweep SIGKILLed at different moments, then run again, reproduces an uninterrupted sweep.

Every `/episode/train` and `/episode/mr` message and every `/update` message (minus wall-clock
timings) must equal the reference: no episode lost, none duplicated. The kill also must take the
sweep's train processes with it (PR_SET_PDEATHSIG), and must not leave a stale lock.
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest

from iamx.runlog import read_run_log
from tests.runner.conftest import (
    TINY,
    assert_no_orphans,
    assert_stopped_runs_checkpointed_their_update,
    ctrl_c_after_first_update,
    manifest,
    max_update,
    sweep_argv,
    sweep_here,
    sweep_metrics,
    tiny_run_ids,
    train_pids,
    wait_for,
    write_grid,
)


def _alive(pids):
    """Those of `pids` still running (a zombie has an empty command line)."""
    out = []
    for pid in pids:
        try:
            if Path(f"/proc/{pid}/cmdline").read_bytes():
                out.append(pid)
        except OSError:
            pass
    return out


# When to kill, as a condition on the results directory. TINY runs 4 updates with checkpoints
# after updates 2 and 4, so: after update 1 nothing is checkpointed (the run restarts from
# scratch); during update 3 the log has messages past the checkpoint (truncated on resume);
# after update 4 a run may be writing or have written its final checkpoint.
MOMENTS = {
    "first-progress": lambda r: max_update(r) >= 1,
    "mid-run": lambda r: max_update(r) >= 3,
    "near-end": lambda r: (
        max_update(r) >= 4
        or any((r / rid / "checkpoints" / "final.pt").exists() for rid in tiny_run_ids())
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("moment", list(MOMENTS))
def test_sigkilled_sweep_resumes_to_identical_metrics(tmp_path, capsys, tiny_reference, moment):
    grid = write_grid(tmp_path / "tiny.toml", TINY)
    results = tmp_path / "results"
    sweep = subprocess.Popen(
        sweep_argv(grid, results, "--jobs", "2"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,  # so the kill below reaches the sweep only, not its runs
    )
    try:
        wait_for(lambda: MOMENTS[moment](results) or sweep.poll() is not None, 120, moment)
        assert sweep.poll() is None, "the sweep finished before the kill"
        children = train_pids(str(results))
        os.kill(sweep.pid, signal.SIGKILL)
        sweep.wait(30)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
        sweep.stderr.close()
    if moment != "near-end":
        assert children, "the runs should have been running at the kill"
    # The kernel kills the runs with their sweep, at once: long before they could finish.
    wait_for(lambda: not _alive(children), 2.0, f"train processes {children} to die with it")
    assert_no_orphans(str(results))
    states = {r["state"] for r in manifest(results)["runs"].values()}
    assert "running" in states  # what a SIGKILLed sweep leaves; the next one fixes it

    rc, _, err = sweep_here(capsys, grid, results, "--jobs", "2")  # the lock died with it
    assert rc == 0, err
    ids = tiny_run_ids()
    assert sweep_metrics(results, ids) == tiny_reference
    for rid in ids:
        # A run that trained on from its checkpoint says so in its "done in" line: that time is
        # the attempt's, not the run's. One resumed at its last update had nothing to train.
        log = read_run_log(results / rid / "run.mcap")
        lines = [ln for ln in err.splitlines() if f"{rid} done in" in ln]
        if not lines:  # trained to the end before the kill, in one attempt: nothing to redo
            assert not log.resumes
            continue
        (line,) = lines
        trained_on = log.resumes and log.resumes[-1]["step"] < log.updates[-1]["step"]
        note = f"(from step {log.resumes[-1]['step']:,})" if trained_on else "(from step"
        assert (note in line) == bool(trained_on), line
    runs = manifest(results)["runs"]
    assert all(runs[rid]["state"] == "done" for rid in ids)
    assert all(runs[rid]["attempts"] in (1, 2) for rid in ids)
    if moment == "mid-run":
        # at least one run continued from its checkpoint (rather than starting over)
        assert any(read_run_log(results / rid / "run.mcap").resumes for rid in ids)


@pytest.mark.slow
def test_ctrl_c_stops_each_run_at_its_update_with_a_checkpoint(tmp_path, capsys, tiny_reference):
    # Checkpoints only at the end: whatever is kept at the stop, the stop itself wrote.
    grid = write_grid(
        tmp_path / "tiny.toml", {**TINY, "train": {**TINY["train"], "checkpoint_interval": 1000}}
    )
    results = tmp_path / "results"
    sweep = subprocess.Popen(
        sweep_argv(grid, results, "--jobs", "2"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # a terminal's Ctrl-C goes to the sweep's process group only
    )
    ctrl_c_after_first_update(sweep, results, group=True, timeout=120)
    assert_no_orphans(str(results))
    assert_stopped_runs_checkpointed_their_update(results)

    rc, _, err = sweep_here(capsys, grid, results, "--jobs", "2")
    assert rc == 0, err
    assert sweep_metrics(results, tiny_run_ids()) == tiny_reference
