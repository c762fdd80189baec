"""Helpers and fixtures of the runner tests: tiny grids, sweeps as subprocesses, run metrics.

Runs are kept tiny (4x4, updates of 512 steps, a 256-step MR evaluation as one game) so that a
real sweep takes seconds; the reference result of the kill/resume and Ray tests (an
uninterrupted local sweep of TINY) is computed once per session.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from iamx.learn.checkpoint import load_checkpoint
from iamx.runlog import read_run_log
from iamx.runner.progress import read_progress

# 2 runs x 4 updates of 512 steps; checkpoints every 2 updates, so a kill at update 1 or 3 has
# work to redo and a log to truncate.
TINY = {
    "name": "tiny",
    "algorithms": ["on-piam", "penalty-0.01"],
    "maps": ["4x4"],
    "seeds": [1],
    "total_steps": 2048,
    "train": {
        "num_steps": 512,
        "update_epochs": 2,
        "num_minibatches": 4,
        "mr_steps": 256,
        "mr_num_envs": 1,
        "checkpoint_interval": 2,
        # pinned, so that every sweep of TINY (any --jobs, any machine, Ray) trains bit-identically
        "torch_threads": 1,
    },
}
# One run, one update: for tests that need a finished run but not its metrics.
ONE = {
    "name": "one",
    "algorithms": ["on-piam"],
    "maps": ["4x4"],
    "seeds": [1],
    "total_steps": 512,
    "train": {"num_steps": 512, "update_epochs": 1, "mr_steps": 256, "mr_num_envs": 1},
}
TIMING_FIELDS = {"sps", "rollout_s", "update_s", "mr_s"}
SWEEP_TIMEOUT = 180


def toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def write_grid(path: Path, grid: dict, *, header: str = "") -> Path:
    """A grid dict as a TOML file (top-level keys, then its tables: [train], [final_eval])."""
    lines = [header] if header else []
    lines += [f"{k} = {toml_value(v)}" for k, v in grid.items() if not isinstance(v, dict)]
    for name, table in grid.items():
        if isinstance(table, dict):
            lines.append(f"[{name}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in table.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def sweep_argv(grid: Path, results: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "iamx", "sweep", str(grid), "--results", str(results), *args]


def run_sweep_cli(
    grid: Path, results: Path, *args: str, timeout: float = SWEEP_TIMEOUT, env: dict | None = None
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        sweep_argv(grid, results, *args),
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def sweep_here(capsys, grid: Path, results: Path, *args: str) -> tuple[int, str, str]:
    """`iamx sweep` in this process (saves the ~2 s start of a Python with torch): exit
    status, stdout, stderr. Train processes are still subprocesses."""
    from iamx.cli import main

    capsys.readouterr()
    rc = main(["sweep", str(grid), "--results", str(results), *args])
    out, err = capsys.readouterr()
    return rc, out, err


def run_metrics(run_dir: Path) -> dict[str, list[dict]]:
    """Every per-episode and per-update metric of a run, minus wall-clock timings."""
    log = read_run_log(run_dir / "run.mcap")
    return {
        "train": log.train_episodes,
        "mr": log.mr_episodes,
        "update": [{k: v for k, v in u.items() if k not in TIMING_FIELDS} for u in log.updates],
    }


def sweep_metrics(results: Path, run_ids: list[str]) -> dict[str, dict[str, list[dict]]]:
    return {rid: run_metrics(results / rid) for rid in run_ids}


def manifest(results: Path) -> dict:
    return json.loads((results / "manifest.json").read_text())


def train_pids(marker: str) -> list[int]:
    """Live `iamx train` processes whose command line contains `marker` (e.g. a results dir)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in argv]
        if "train" in args and any(marker in a for a in args) and int(entry.name) != os.getpid():
            out.append(int(entry.name))
    return out


def parent_of(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


def wait_for(predicate: Callable[[], object], timeout: float, what: str, step: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def assert_no_orphans(marker: str, timeout: float = 10.0) -> None:
    """No train process of these results survives (the kernel kills them with their parent)."""
    try:
        wait_for(lambda: not train_pids(marker), timeout, "train processes to die")
    except AssertionError:
        raise AssertionError(f"orphan train processes remain: {train_pids(marker)}") from None


def max_update(results: Path) -> int:
    """The furthest update any tiny run has reported (0 before the first)."""
    progress = [read_progress(results / rid) for rid in tiny_run_ids()]
    return max(0 if p is None else p.update for p in progress)


def ctrl_c_after_first_update(
    sweep: subprocess.Popen[str], results: Path, *, group: bool, timeout: float
) -> str:
    """Send a background sweep of the tiny grid a Ctrl-C (SIGINT, to its process group if
    `group`) once one of its runs has logged an update; it must stop as interrupted (exit 130,
    its "stopping:" line). Returns its stderr."""
    try:
        wait_for(lambda: max_update(results) >= 1 or sweep.poll() is not None, timeout, "update 1")
        assert sweep.poll() is None, "the sweep finished before the Ctrl-C"
        (os.killpg if group else os.kill)(sweep.pid, signal.SIGINT)
        _, err = sweep.communicate(timeout=timeout)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    assert sweep.returncode == 130, err
    assert "stopping: " in err and "interrupted after" in err
    return err


def assert_stopped_runs_checkpointed_their_update(results: Path) -> None:
    """After a sweep's graceful stop: each tiny run that had started and not finished was
    stopped by the sweep's SIGTERM and checkpointed the update it was in (the last one its log
    holds), and there is at least one such run."""
    kept = 0
    for rid in tiny_run_ids():
        run = results / rid
        if (run / "done.json").exists() or not (run / "run.mcap").exists():
            continue  # finished before the stop reached it, or never started
        logged = len(read_run_log(run / "run.mcap").updates)
        assert load_checkpoint(run / "checkpoints" / "latest.pt")["update"] == logged >= 1, rid
        assert "stopped by SIGTERM" in (run / "train.log").read_text(), rid
        kept += 1
    assert kept, "no run was stopped part-way"


def tiny_run_ids() -> list[str]:
    return ["on-piam__4x4__s1", "penalty-0.01__4x4__s1"]


@pytest.fixture(scope="session")
def tiny_reference(tmp_path_factory) -> dict[str, dict[str, list[dict]]]:
    """Metrics of an uninterrupted local sweep of TINY (--jobs 2, so 1 torch thread per run)."""
    base = tmp_path_factory.mktemp("reference")
    grid = write_grid(base / "tiny.toml", TINY)
    proc = run_sweep_cli(grid, base / "results", "--jobs", "2")
    assert proc.returncode == 0, proc.stderr
    metrics = sweep_metrics(base / "results", tiny_run_ids())
    for rid, m in metrics.items():
        assert len(m["update"]) == 4, rid
        assert read_run_log(base / "results" / rid / "run.mcap").complete
    assert metrics["on-piam__4x4__s1"]["mr"], "the reference should include MR episodes"
    return metrics
