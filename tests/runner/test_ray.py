"""The Ray executor against a real two-node cluster on this machine.

The fixture starts a head and a worker node (1 CPU each) with ``ray start --block`` in their own
sessions, with a fresh auth token and a short ``--temp-dir`` (Ray's unix socket paths must stay
under ~107 bytes). It stops them by killing the processes of those two sessions, by pid, rather
than ``ray stop --force``, which would also stop every other Ray cluster of this user on the
machine (another test run's, a colleague's).

Ray rewrites ``--node-ip-address=127.0.0.1`` to the machine's own address and binds its servers
on all interfaces; the cluster is reachable at 127.0.0.1 either way, and the token keeps others
out.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tests.runner.conftest import (
    TINY,
    assert_stopped_runs_checkpointed_their_update,
    ctrl_c_after_first_update,
    manifest,
    parent_of,
    run_sweep_cli,
    sweep_argv,
    sweep_metrics,
    tiny_run_ids,
    train_pids,
    wait_for,
    write_grid,
)

pytest.importorskip("ray")
RAY = Path(sys.executable).with_name("ray")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not RAY.exists(), reason="the `ray` command is not installed"),
]
START_TIMEOUT = 90


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session_pids(sid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if os.getsid(int(entry.name)) == sid:
                    out.append(int(entry.name))
            except OSError:
                pass
    return out


class Cluster:
    def __init__(self) -> None:
        self.tmp = Path(tempfile.mkdtemp(prefix="iray", dir="/tmp"))
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "RAY_AUTH_TOKEN": secrets.token_hex(32),
            "RAY_USAGE_STATS_ENABLED": "0",
        }
        self.env.pop("RAY_ADDRESS", None)
        self.nodes: list[subprocess.Popen] = []

    def start_node(self, *args: str) -> None:
        log = self.tmp / f"node{len(self.nodes)}.log"
        with open(log, "wb") as f:
            proc = subprocess.Popen(
                [str(RAY), "start", "--block", "--num-cpus=1", "--disable-usage-stats",
                 "--node-ip-address=127.0.0.1", f"--temp-dir={self.tmp}", *args],
                stdout=f,
                stderr=subprocess.STDOUT,
                env=self.env,
                start_new_session=True,  # its processes: the session we stop at the end
            )  # fmt: skip
        self.nodes.append(proc)

        def started() -> bool:
            if proc.poll() is not None:
                raise AssertionError(f"ray start failed:\n{log.read_text()[-3000:]}")
            return "Ray runtime started" in log.read_text()

        wait_for(started, START_TIMEOUT, "ray start", step=0.2)

    def stop(self) -> None:
        for node in reversed(self.nodes):
            for pid in _session_pids(node.pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
            node.wait(30)
        shutil.rmtree(self.tmp, ignore_errors=True)


@pytest.fixture(scope="module")
def ray_cluster():
    cluster = Cluster()
    try:
        cluster.start_node("--head", f"--port={cluster.port}", "--include-dashboard=false")
        cluster.start_node(f"--address={cluster.address}")
        yield cluster
    finally:
        cluster.stop()


def _ray_args(cluster: Cluster) -> tuple[str, ...]:
    return ("--executor", "ray", "--address", cluster.address, "--cpus-per-run", "1")


def _start_ray_sweep(
    grid: Path, results: Path, cluster: Cluster, *, own_session: bool = False
) -> subprocess.Popen[str]:
    """A Ray sweep in the background, its stderr kept; `own_session`: a signal sent to it
    reaches the sweep only."""
    return subprocess.Popen(
        sweep_argv(grid, results, *_ray_args(cluster)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=cluster.env,
        start_new_session=own_session,
    )


def test_ray_sweep_matches_local(tmp_path, ray_cluster, tiny_reference):
    grid = write_grid(tmp_path / "tiny.toml", TINY)
    results = tmp_path / "ray results"
    proc = run_sweep_cli(grid, results, *_ray_args(ray_cluster), env=ray_cluster.env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "2 runs at once" in proc.stderr  # two nodes, one CPU each
    ids = tiny_run_ids()
    runs = manifest(results)["runs"]
    assert all(runs[r]["state"] == "done" and runs[r]["executor"] == "ray" for r in ids)
    assert sweep_metrics(results, ids) == tiny_reference


def test_ray_run_survives_killed_worker_and_killed_train_process(
    tmp_path, ray_cluster, tiny_reference
):
    """Kill one run's Ray worker (Ray retries the task) and the other run's train process
    (the sweep retries the run); both resume from their checkpoints to the same metrics."""
    grid = write_grid(tmp_path / "tiny.toml", TINY)
    results = tmp_path / "results"
    a, b = tiny_run_ids()
    sweep = _start_ray_sweep(grid, results, ray_cluster)
    killed: dict[str, int] = {}  # run id -> pid of the train process it had
    try:

        def update_of(rid: str) -> int:
            try:
                return json.loads((results / rid / "progress.json").read_text())["update"]
            except (OSError, ValueError, KeyError):
                return 0

        def kill_when_ready() -> bool:
            # after the checkpoint of update 2 and well before the end: the kill loses work
            # (the update in progress) that the resumed run must redo exactly
            assert sweep.poll() is None, "the sweep ended before the kills"
            for rid in (a, b):
                if rid not in killed and update_of(rid) == 2:
                    (train,) = train_pids(str(results / rid))
                    if rid == a:
                        worker = parent_of(train)
                        cmdline = Path(f"/proc/{worker}/cmdline").read_bytes()
                        assert cmdline.startswith(b"ray::"), (worker, cmdline)
                        os.kill(worker, signal.SIGKILL)
                    else:
                        os.kill(train, signal.SIGKILL)
                    killed[rid] = train
            return len(killed) == 2

        wait_for(kill_when_ready, 240, "both runs to reach update 2")
        _, err = sweep.communicate(timeout=300)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    assert sweep.returncode == 0, err
    assert f"{b} failed (killed by SIGKILL" in err
    runs = manifest(results)["runs"]
    assert runs[a]["state"] == runs[b]["state"] == "done"
    assert runs[a]["attempts"] == 1  # Ray's own retry: the sweep saw one attempt
    assert runs[b]["attempts"] == 2  # the sweep's --retries
    assert (results / a / "train.log").read_text().count("=== iamx sweep: attempt") == 2
    assert not _train_alive(killed[a])  # died with its worker
    assert sweep_metrics(results, [a, b]) == tiny_reference


def test_stopped_ray_sweep_stops_each_run_at_its_update_with_a_checkpoint(
    tmp_path, ray_cluster, tiny_reference
):
    """Ctrl-C reaches the Ray tasks as a plain ray.cancel; each passes the stop on to its train
    process, which checkpoints the update it was in (as a local sweep's runs do)."""
    # Checkpoints only at the end: whatever is kept at the stop, the stop itself wrote.
    tiny = {**TINY, "train": {**TINY["train"], "checkpoint_interval": 1000}}
    grid = write_grid(tmp_path / "tiny.toml", tiny)
    results = tmp_path / "results"
    ids = tiny_run_ids()
    sweep = _start_ray_sweep(grid, results, ray_cluster, own_session=True)  # Ctrl-C: sweep only
    ctrl_c_after_first_update(sweep, results, group=False, timeout=240)
    wait_for(lambda: not train_pids(str(results)), 30, "the runs to end")
    assert_stopped_runs_checkpointed_their_update(results)

    proc = run_sweep_cli(grid, results, *_ray_args(ray_cluster), env=ray_cluster.env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert sweep_metrics(results, ids) == tiny_reference


def _train_alive(pid: int) -> bool:
    try:
        return bool(Path(f"/proc/{pid}/cmdline").read_bytes())
    except OSError:
        return False


def test_unreachable_cluster_is_a_clear_error(tmp_path):
    grid = write_grid(tmp_path / "tiny.toml", TINY)
    t0 = time.monotonic()
    env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    proc = run_sweep_cli(
        grid, tmp_path / "r", "--executor", "ray", "--address", f"127.0.0.1:{_free_port()}",
        env=env, timeout=180,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "cannot connect to the Ray cluster at 127.0.0.1:" in proc.stderr
    assert not (tmp_path / "r").exists()
    assert time.monotonic() - t0 < 170


def test_sigkilled_ray_sweep_takes_its_runs_with_it(tmp_path, ray_cluster):
    """Ray kills a dead driver's workers; each train process dies with its worker."""
    grid = write_grid(tmp_path / "tiny.toml", TINY)
    results = tmp_path / "results"
    sweep = subprocess.Popen(
        sweep_argv(grid, results, *_ray_args(ray_cluster)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=ray_cluster.env,
        start_new_session=True,  # the kill reaches the sweep only
    )
    try:
        wait_for(lambda: len(train_pids(str(results))) == 2, 120, "both runs to start")
        os.kill(sweep.pid, signal.SIGKILL)
        sweep.wait(30)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    wait_for(lambda: not train_pids(str(results)), 30, "the runs to die with the sweep")
