"""Real local sweeps of tiny grids: results, manifest, logs, lock, config changes, failures."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys

import pytest

from iamx.cli import main
from iamx.learn.checkpoint import LATEST
from iamx.learn.config import TrainConfig
from iamx.learn.final_eval import LATEST_CHECKPOINT
from iamx.learn.ppo import CHECKPOINTS
from iamx.runlog import read_run_log
from iamx.runner import executors
from iamx.runner.executors import LocalExecutor, TrainJob, child_env, log_tail, train_command
from iamx.runner.grid import load_grid
from iamx.runner.lock import is_locked
from iamx.runner.progress import RunProgress, SweepDisplay
from iamx.runner.sweep import (
    EXIT_INTERRUPTED,
    SweepError,
    SweepOptions,
    _config_for_machine,
    run_sweep,
)
from tests.runner.conftest import (
    ONE,
    TINY,
    assert_no_orphans,
    manifest,
    run_sweep_cli,
    sweep_argv,
    sweep_here,
    sweep_metrics,
    tiny_run_ids,
    wait_for,
    write_grid,
)


def test_local_sweep_hostile_results_path(tmp_path, capsys, tiny_reference):
    """2 runs with --jobs 2 into a directory whose name needs quoting everywhere."""
    grid = write_grid(tmp_path / "tiny.toml", TINY, header="# a comment")
    results = tmp_path / "res 'q\" \n dir"
    proc = run_sweep_cli(grid, results, "--jobs", "2")
    assert proc.returncode == 0, proc.stderr
    ids = tiny_run_ids()
    # not a terminal: one line per finished run, and a summary
    assert "[1/2]" in proc.stderr and "[2/2]" in proc.stderr
    assert "2/2 runs done" in proc.stderr
    m = manifest(results)
    assert m["format"] == "iamx-manifest-v1" and m["grid"] == "tiny"
    assert list(m["runs"]) == ids
    for rid in ids:
        rec = m["runs"][rid]
        assert rec["state"] == "done" and rec["attempts"] == 1 and rec["error"] is None
        assert rec["returncode"] == 0 and rec["executor"] == "local"
        run_dir = results / rid
        assert (run_dir / "checkpoints" / "final.pt").exists()
        cfg = json.loads((run_dir / "config.json").read_text())
        assert TrainConfig.from_dict(cfg).torch_threads == 1  # the grid pins it
        log = read_run_log(run_dir / "run.mcap")
        assert log.complete and log.config["config"] == cfg
        assert "trained 2048 steps" in (run_dir / "train.log").read_text()
        progress = json.loads((run_dir / "progress.json").read_text())
        assert progress["step"] == progress["total_steps"] == 2048
    assert (results / "grid.toml").read_text() == grid.read_text()
    # same metrics as the reference sweep (same config, same thread count): deterministic
    assert sweep_metrics(results, ids) == tiny_reference
    assert not list(results.rglob("*.tmp"))  # atomic writes leave no temp files

    # again: nothing to do
    rc, _, err = sweep_here(capsys, grid, results, "--jobs", "2")
    assert rc == 0 and "2 done, 0 to run" in err
    assert manifest(results)["runs"][ids[0]]["attempts"] == 1

    # --dry-run lists them, changes nothing
    before = (results / "manifest.json").read_bytes()
    rc, out, _ = sweep_here(capsys, grid, results, "--dry-run")
    assert rc == 0
    for rid in ids:
        assert any(line.startswith(rid) and " done " in line for line in out.splitlines())
    assert "2 done" in out
    assert (results / "manifest.json").read_bytes() == before


def test_dry_run_of_a_new_grid_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_grid(tmp_path / "g.toml", {**TINY, "name": "g"})
    assert main(["sweep", "g.toml", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "2 runs" in out and "no results yet" in out and "2 pending" in out
    assert "0/2,048" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.toml"]


def test_second_sweep_on_the_same_results_is_refused(tmp_path, capsys):
    grid = write_grid(tmp_path / "one.toml", ONE)
    results = tmp_path / "results"
    first = subprocess.Popen(
        sweep_argv(grid, results), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        lock = results / ".lock"
        wait_for(lambda: lock.exists() and str(first.pid) in lock.read_text(), 30, "the lock")
        rc, _, err = sweep_here(capsys, grid, results)
        assert rc == 2
        assert f"in use by another sweep (pid {first.pid} on host" in err
        _, err = first.communicate(timeout=120)
        assert first.returncode == 0, err
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert manifest(results)["runs"]["on-piam__4x4__s1"]["state"] == "done"
    # the lock goes with its holder: now a sweep may take it
    assert sweep_here(capsys, grid, results)[0] == 0


def test_changed_config_refused_additions_allowed_force_retrains(tmp_path, capsys):
    results = tmp_path / "results"
    grid = write_grid(tmp_path / "one.toml", ONE)
    assert sweep_here(capsys, grid, results, "--threads", "2")[0] == 0
    final = results / "on-piam__4x4__s1" / "checkpoints" / "final.pt"
    stamp = final.stat().st_mtime_ns
    threads = 2  # ONE leaves torch_threads to the sweep
    assert _threads(results / "on-piam__4x4__s1") == threads

    # changed settings: refused, naming the setting, the values and the run; nothing changes
    write_grid(grid, {**ONE, "total_steps": 1024})
    before = {p: p.read_bytes() for p in results.rglob("*.json")}
    rc, _, err = sweep_here(capsys, grid, results)
    assert rc == 2
    assert "total_steps: 512 -> 1024" in err and "on-piam__4x4__s1" in err and "--force" in err
    assert {p: p.read_bytes() for p in results.rglob("*.json")} == before
    rc, out, _ = sweep_here(capsys, grid, results, "--dry-run")
    assert rc == 0 and "would refuse" in out

    # harmless edits (comments, order, formatting) and a new seed: allowed, the old run kept
    text = "# reformatted\n" + "\n".join(
        [
            'algorithms = [ "on-piam" ]',
            "seeds = [1, 2]",
            'maps = ["4x4"]',
            'name = "one"',
            "total_steps = 512",
            "[train]",
            "mr_num_envs = 1",
            "mr_steps = 256",
            "num_steps = 512",
            "update_epochs = 1",
        ]
    )
    grid.write_text(text + "\n")
    # another thread count and layout: machine choices, not config changes
    rc, _, err = sweep_here(capsys, grid, results, "--jobs", "1", "--channels-last")
    assert rc == 0, err
    assert "1 done, 1 to run" in err and "channels-last layout for new runs" in err
    assert final.stat().st_mtime_ns == stamp
    # a run keeps the thread count and layout it started with; a new run gets this sweep's
    assert _threads(results / "on-piam__4x4__s1") == threads
    assert _threads(results / "on-piam__4x4__s2") == LocalExecutor(1).threads_per_run()
    saved = {s: json.loads((results / f"on-piam__4x4__s{s}" / "config.json").read_text())
             for s in (1, 2)}  # fmt: skip
    assert "channels_last" not in saved[1] and saved[2]["channels_last"] is True
    assert manifest(results)["runs"]["on-piam__4x4__s2"]["state"] == "done"

    # --force: changed runs are discarded and trained again with the new settings
    write_grid(grid, {**ONE, "seeds": [1, 2], "total_steps": 1024})
    rc, _, err = sweep_here(capsys, grid, results, "--force")
    assert rc == 0, err
    assert err.count("--force: discarded") == 2
    for seed in (1, 2):
        run_dir = results / f"on-piam__4x4__s{seed}"
        assert len(read_run_log(run_dir / "run.mcap").updates) == 2
        assert manifest(results)["runs"][run_dir.name]["attempts"] == 1


def _threads(run_dir):
    return json.loads((run_dir / "config.json").read_text())["torch_threads"]


def test_only_a_checkpoint_or_a_finished_run_keeps_its_thread_count(tmp_path):
    """Every sweep writes every run's config.json, so a run an earlier sweep never started (or
    whose checkpoint stayed on another machine) has a thread count that binds nothing."""
    grid = load_grid(write_grid(tmp_path / "one.toml", {**ONE, "seeds": [1, 2, 3]}))
    results = tmp_path / "results"
    specs = {spec.config.seed: spec for spec in grid.runs()}
    for spec in specs.values():
        (results / spec.run_id).mkdir(parents=True)
        config = spec.config.replace(torch_threads=3).to_dict()
        (results / spec.run_id / "config.json").write_text(json.dumps(config))
    latest = results / specs[1].run_id / LATEST_CHECKPOINT
    latest.parent.mkdir()
    latest.write_bytes(b"")  # only its existence is read here
    assert LATEST_CHECKPOINT == f"{CHECKPOINTS}/{LATEST}"  # the trainer's own path
    (results / specs[2].run_id / "done.json").write_text("{}")
    machine = {"torch_threads": 2, "channels_last": True}
    configs = {seed: _config_for_machine(spec, grid, results, machine)
               for seed, spec in specs.items()}  # fmt: skip
    assert {seed: c.torch_threads for seed, c in configs.items()} == {1: 3, 2: 3, 3: 2}
    # the layout binds the same way; the saved files lack it, so the bound runs keep the default
    assert {seed: c.channels_last for seed, c in configs.items()} == {1: False, 2: False, 3: True}


def test_failed_run_is_retried_then_reported(tmp_path, capsys):
    # A device that passes config validation but that the trainer cannot use: on a CPU
    # machine it raises ValueError at start, on a GPU machine CUDA rejects the ordinal.
    bad = {**ONE, "name": "bad", "train": {**ONE["train"], "device": "cuda:99"}}
    grid = write_grid(tmp_path / "bad.toml", bad)
    results = tmp_path / "results"
    rc, _, err = sweep_here(capsys, grid, results, "--retries", "1")
    assert rc == 1
    assert "retrying (1 attempts left)" in err and "FAILED" in err
    assert "0/1 runs done, 1 failed (on-piam__4x4__s1)" in err
    rec = manifest(results)["runs"]["on-piam__4x4__s1"]
    assert rec["state"] == "failed" and rec["attempts"] == 2 and rec["returncode"] != 0
    assert "exit status" in rec["error"] and "train.log" in rec["error"]
    assert "cuda" in rec["error"].lower()
    log = (results / "on-piam__4x4__s1" / "train.log").read_text()
    assert log.count("=== iamx sweep: attempt") == 2  # every attempt's output is kept

    # a later sweep tries it again (once more with --retries 0); attempts keep counting
    assert sweep_here(capsys, grid, results, "--retries", "0")[0] == 1
    assert manifest(results)["runs"]["on-piam__4x4__s1"]["attempts"] == 3
    rc, out, _ = sweep_here(capsys, grid, results, "--dry-run")
    assert "failed" in out and "exit status" in out


def test_ray_missing_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` raise ImportError
    write_grid(tmp_path / "g.toml", {**ONE, "name": "g"})
    assert main(["sweep", "g.toml", "--executor", "ray"]) == 2
    err = capsys.readouterr().err
    assert "--executor ray needs Ray" in err and "pip install 'iamx[ray]'" in err
    assert not (tmp_path / "results").exists()


def test_runner_imports_without_ray():
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "import iamx.runner.sweep, iamx.runner.executors, iamx.cli\n"
        "iamx.cli.build_parser().parse_args(['sweep', 'x.toml', '--executor', 'ray'])\n"
        "assert 'ray' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_interrupted_sweep_marks_running_runs_pending(tmp_path, monkeypatch):
    """Ctrl-C (in-process): children stopped, their runs pending, the lock released."""
    grid = write_grid(tmp_path / "tiny.toml", TINY)
    results = tmp_path / "results"
    real_wait = LocalExecutor.wait
    calls = {"n": 0}

    def wait_then_interrupt(self, timeout):
        calls["n"] += 1
        if calls["n"] == 4:  # ~1.5 s in: both runs started, none finished
            raise KeyboardInterrupt
        return real_wait(self, timeout)

    monkeypatch.setattr(LocalExecutor, "wait", wait_then_interrupt)
    opts = SweepOptions(results=results, jobs=2, live=False)
    result = run_sweep(grid, opts, stream=io.StringIO())
    assert result.interrupted and result.exit_code == EXIT_INTERRUPTED
    assert_no_orphans(str(results))
    runs = manifest(results)["runs"]
    assert {r["state"] for r in runs.values()} == {"pending"}
    assert all(r["attempts"] == 1 for r in runs.values())
    assert is_locked(results) is None


def test_live_display_shows_bar_and_run_lines():
    out = io.StringIO()
    display = SweepDisplay("g", total_runs=3, total_steps=3000, slots=2, stream=out, live=True)
    display.refresh(1, 1500, {"a__4x4__s1": RunProgress(500, 1, 1000, 1.25, 812.0), "b": None})
    display.event("[1/3] c done")
    display.close()
    text = out.getvalue()
    assert "runs 1/3" in text and "1.50k/3.00k" in text
    assert "a__4x4__s1" in text and "500/1,000 steps" in text and "812 sps" in text
    assert "return 1.25" in text and "starting" in text and "[1/3] c done" in text


def test_plain_display_writes_a_status_when_due():
    """Without a terminal: nothing until `status_every` has passed, then the grid's steps and
    one line per running run with its time left at its speed, then nothing until the next."""
    now = [0.0]
    out = io.StringIO()
    display = SweepDisplay(
        "g", total_runs=3, total_steps=4000, slots=2, stream=out, live=False,
        status_every=600, clock=lambda: now[0],
    )  # fmt: skip
    running = {"a__4x4__s1": RunProgress(400, 1, 1000, 1.25, 0.5), "b": None}
    display.refresh(0, 400, running)
    assert out.getvalue() == ""
    now[0] = 600.0
    display.refresh(1, 1400, running)
    text = out.getvalue()
    assert " g: 1/3 runs done, 1,400/4,000 steps (35 %)\n" in text
    assert "a__4x4__s1  " in text and "400/1,000 steps" in text and "return 1.25" in text
    assert "20m left" in text  # 600 steps at 0.5 steps/s
    assert "\n  b           starting\n" in text
    now[0] = 1199.0
    display.refresh(1, 1500, running)
    assert out.getvalue() == text
    now[0] = 1200.0
    display.refresh(1, 1500, {"a__4x4__s1": RunProgress(400, 1, 1000, None, 0.1)})
    assert out.getvalue().count("runs done") == 2 and "1h40m left" in out.getvalue()

    quiet = io.StringIO()
    off = SweepDisplay("g", 1, 10, 1, stream=quiet, live=False, status_every=0, clock=lambda: 1e9)
    off.refresh(0, 5, {"a": None})
    off.event("[1/1] a done")
    assert quiet.getvalue() == "[1/1] a done\n"


def test_status_every_is_checked():
    with pytest.raises(SweepError, match="--status-every must be >= 0"):
        SweepOptions(status_every=-1).validate()
    with pytest.raises(SweepError, match="--status-every"):
        SweepOptions(status_every=float("nan")).validate()


def test_log_tail_reads_the_latest_attempt(tmp_path):
    log = tmp_path / "train.log"
    log.write_text(
        "\n=== iamx sweep: attempt 1 of x\n=== ['cmd']\nold error\n"
        "\n=== iamx sweep: attempt 2 of x\n=== ['cmd']\nline 1\nline 2\nnew error\n"
    )
    assert log_tail(tmp_path) == "line 1\nline 2\nnew error"
    assert log_tail(tmp_path, lines=1) == "new error"
    assert log_tail(tmp_path / "missing") == ""


@pytest.mark.parametrize("jobs,cores", [(1, 2), (2, 2), (3, 2), (2, 16)])
def test_local_threads_per_run(jobs, cores):
    # one thread a run, however many cores each could have: a second thread cost more than it
    # saved for networks this small, most of all with the cores busy
    assert LocalExecutor(jobs, cores=cores).threads_per_run() == 1


def test_threads_flag_overrides_the_default_and_is_checked():
    assert LocalExecutor(1, cores=2, threads=1).threads_per_run() == 1
    assert LocalExecutor(2, cores=2, threads=3).threads_per_run() == 3
    with pytest.raises(SweepError, match="--threads must be >= 1"):
        SweepOptions(threads=0).validate()
    with pytest.raises(SweepError, match="--cpus-per-run"):
        SweepOptions(threads=1, executor="ray").validate()


def test_child_processes_get_thread_limits(tmp_path):
    env = child_env(3, {"PATH": "/bin"})
    assert env["OMP_NUM_THREADS"] == env["MKL_NUM_THREADS"] == env["NUMBA_NUM_THREADS"] == "3"
    assert env["OMP_WAIT_POLICY"] == "PASSIVE" and env["PATH"] == "/bin"
    assert child_env(1, {"OMP_WAIT_POLICY": "ACTIVE"})["OMP_WAIT_POLICY"] == "ACTIVE"
    cmd = train_command(TrainJob("r", tmp_path / "r dir", 3, 1), parent_pid=42)
    tail = cmd[cmd.index("-m") :]
    assert tail[:3] == ["-m", "iamx", "train"]
    assert tail[tail.index("--out") + 1] == str(tmp_path / "r dir")
    assert tail[-2:] == ["--threads", "3"] and "--quiet" in tail
    if sys.platform.startswith("linux"):
        assert "_die_with_parent.py" in cmd[3] and cmd[4] == "42"


def test_die_with_parent_wrapper_refuses_when_parent_is_gone():
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux only")
    wrapper = executors._WRAPPER
    # pid 1 is not our parent: the wrapper must notice and not start the command
    proc = subprocess.run(
        [sys.executable, "-I", "-S", str(wrapper), "1", "/bin/echo", "started"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode != 0 and "started" not in proc.stdout
    assert "died before its run started" in proc.stderr
    ok = subprocess.run(
        [sys.executable, "-I", "-S", str(wrapper), str(os.getpid()), "/bin/echo", "x"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert ok.returncode == 0 and ok.stdout == "x\n"


@pytest.mark.skipif(not os.path.exists("/proc/self/autogroup"), reason="no autogroup scheduler")
def test_a_niced_run_in_its_own_session_nices_its_session():
    """Linux's autogroup shares the CPU between sessions before niceness counts: a local run,
    which starts a session of its own, must carry the sweep's niceness to that session."""

    def autogroup_of_wrapped(*, nice: int, own_session: bool) -> str:
        return subprocess.run(
            ["nice", "-n", str(nice), sys.executable, "-I", "-S", str(executors._WRAPPER),
             str(os.getpid()), "/bin/cat", "/proc/self/autogroup"],
            capture_output=True, text=True, timeout=30, start_new_session=own_session, check=True,
        ).stdout  # fmt: skip

    base = os.nice(0)  # `nice -n N` adds to it: the suite itself may run niced
    assert autogroup_of_wrapped(nice=7, own_session=True).endswith(f" nice {min(base + 7, 19)}\n")
    assert autogroup_of_wrapped(nice=0, own_session=True).endswith(f" nice {base}\n")
    # sharing this test's session: its autogroup is left as it was
    with open("/proc/self/autogroup") as f:
        ours = f.read()
    assert autogroup_of_wrapped(nice=7, own_session=False) == ours
    with open("/proc/self/autogroup") as f:
        assert f.read() == ours


def test_only_runs_with_results_count_as_changed(tmp_path):
    """A run that never started has nothing tied to its old config.json: it is rewritten."""
    from iamx.runner.grid import load_grid
    from iamx.runner.sweep import _changed_runs

    grid = load_grid(write_grid(tmp_path / "one.toml", ONE))
    run_dir = tmp_path / "results" / "on-piam__4x4__s1"
    run_dir.mkdir(parents=True)
    old = {**grid.runs()[0].config.to_dict(), "total_steps": 99, "torch_threads": 7}
    (run_dir / "config.json").write_text(json.dumps(old))
    assert _changed_runs(grid, grid.runs(), tmp_path / "results") == {}
    (run_dir / "run.mcap").write_bytes(b"")  # now it has (the start of) a log
    changed = _changed_runs(grid, grid.runs(), tmp_path / "results")
    # torch_threads is the sweep's choice, not the grid's: not a change
    assert changed == {"on-piam__4x4__s1": {"total_steps": (99, 512)}}


def test_only_narrows_the_sweep_and_the_rest_follow_later(tmp_path, capsys, tiny_reference):
    """--only trains the matching runs and leaves the others untouched; the plain sweep after it
    trains the rest, and every metric is what one uninterrupted sweep gives."""
    grid = write_grid(tmp_path / "tiny.toml", TINY)
    results = tmp_path / "results"
    on, pen = tiny_run_ids()

    # a pattern matching no run: refused before anything is written, naming the run ids
    rc, _, err = sweep_here(capsys, grid, results, "--only", "*__s1,*__s9")
    assert rc == 2
    assert "--only *__s9: matches none" in err and on in err and pen in err
    assert not results.exists()

    rc, out, _ = sweep_here(capsys, grid, results, "--only", "penalty-*", "--dry-run")
    assert rc == 0 and "1 of 2 runs (--only penalty-*)" in out
    assert pen in out and on not in out

    rc, _, err = sweep_here(capsys, grid, results, "--only", "penalty-*", "--jobs", "2")
    assert rc == 0, err
    assert "1 of 2 runs (--only penalty-*), 0 done, 1 to run" in err
    assert "[1/1] penalty-0.01__4x4__s1 done" in err and "1/1 runs done" in err
    assert (results / pen / "done.json").exists()
    assert not (results / on).exists()  # not even its config.json
    # the manifest still names every run of the grid, in its order: reports count from it
    assert list(manifest(results)["runs"]) == [on, pen]
    assert manifest(results)["runs"][on]["state"] == "pending"

    # not a terminal: a status line (here every 0.3 s) names the run still training
    rc, _, err = sweep_here(capsys, grid, results, "--jobs", "2", "--status-every", "0.3")
    assert rc == 0, err
    assert "2 runs, 1 done, 1 to run" in err and "[2/2] on-piam__4x4__s1 done" in err
    assert " tiny: 1/2 runs done, " in err and f"\n  {on}  " in err
    assert manifest(results)["runs"][pen]["attempts"] == 1  # not trained again
    assert sweep_metrics(results, [on, pen]) == tiny_reference
