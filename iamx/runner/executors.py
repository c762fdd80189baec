"""Where runs execute: a local process pool or a Ray cluster, behind one small interface.

Both executors run exactly the same thing for a run — the subprocess

    python -m iamx train --config RUN_DIR/config.json --out RUN_DIR --quiet --threads T
        [--final-eval N --final-eval-modes sampled,greedy]   (a grid with [final_eval])

with stdout and stderr appended to ``RUN_DIR/train.log`` — so a run's resume semantics (the
train command continues from its checkpoint and truncates its log back to it) are identical
everywhere, and the sweep (manifest, progress, retries, resume) is one piece of code that only
sees :class:`Executor`. The interface is poll-based: the sweep submits jobs while
:meth:`Executor.capacity` allows, then collects :class:`JobOutcome` s from :meth:`Executor.wait`.

Children die with their parent: each train process is started through
``_die_with_parent.py``, which sets Linux's ``PR_SET_PDEATHSIG`` (SIGKILL) and then execs the
train command, so a SIGKILLed sweep (or Ray worker) takes its runs with it instead of leaving
them to write into a directory that the next sweep will also write into. They also stay in the
sweep's process group, so Ctrl-C in a terminal reaches them.

Ray (``pip install 'iamx[ray]'``) is imported only by :class:`RayExecutor`.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from iamx.learn.final_eval import FinalEval

__all__ = [
    "EXECUTORS",
    "Executor",
    "ExecutorError",
    "JobOutcome",
    "LocalExecutor",
    "RayExecutor",
    "TrainJob",
    "attempts_alone",
    "available_cores",
    "child_env",
    "lockstep_command",
    "log_tail",
    "train_command",
]

#: ``--executor`` choices.
EXECUTORS = ("local", "ray")
TRAIN_LOG = "train.log"
#: How each sweep attempt's header in train.log begins.
ATTEMPT_HEADER = "=== iamx sweep: attempt"
TRAIN_MODULE = "iamx"  # python -m iamx: the `iamx` command, with this interpreter
#: How long a stopping sweep waits for its runs to finish their update and checkpoint (one
#: 24x24 update, MR evaluation included, took about 20 s on a busy 2-core laptop).
STOP_GRACE_S = 60.0
_WRAPPER = Path(__file__).with_name("_die_with_parent.py")
_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS")


class ExecutorError(RuntimeError):
    """An executor that cannot be used here (Ray missing, cluster unreachable, no resources)."""


@dataclass(frozen=True)
class TrainJob:
    """One attempt of one run, as an executor needs it (plain data: Ray ships it to a worker)."""

    run_id: str
    run_dir: Path
    """Absolute; holds config.json. On a cluster, a path every node sees."""
    threads: int
    """torch threads (and OMP/MKL/NUMBA threads) of the train process."""
    attempt: int
    """1 for a run's first start (counted over all sweeps), for the train.log header."""
    final_eval: FinalEval | None = None
    """The grid's ``[final_eval]``: the train process then evaluates the finished run."""


@dataclass(frozen=True)
class JobOutcome:
    """How an attempt ended. Success is decided by the sweep: returncode 0 *and* final.pt."""

    run_id: str
    returncode: int | None
    """The train process's exit status (negative: killed by that signal); None when it was
    never seen to exit (its Ray task failed; see `detail`)."""
    detail: str | None = None
    """Why there is no returncode (e.g. the Ray worker died more than max_retries times)."""
    host: str | None = None
    wall_s: float = 0.0


# ---- the train subprocess, shared by both executors ------------------------------------------


def train_command(job: TrainJob, *, parent_pid: int | None = None) -> list[str]:
    """argv of one attempt: the train command, behind the die-with-parent wrapper on Linux."""
    cmd = [
        sys.executable,
        "-m",
        TRAIN_MODULE,
        "train",
        "--config",
        str(job.run_dir / "config.json"),
        "--out",
        str(job.run_dir),
        "--quiet",
        "--threads",
        str(job.threads),
        *(job.final_eval.cli_args() if job.final_eval is not None else ()),
    ]
    return _behind_wrapper(cmd, parent_pid)


def _behind_wrapper(cmd: list[str], parent_pid: int | None) -> list[str]:
    """`cmd` behind the die-with-parent wrapper on Linux (elsewhere as it is)."""
    if not sys.platform.startswith("linux"):
        return cmd
    # -I -S: the wrapper needs only the standard library; start it fast and isolated.
    pid = os.getpid() if parent_pid is None else parent_pid
    return [sys.executable, "-I", "-S", str(_WRAPPER), str(pid), *cmd]


def lockstep_command(jobs: Sequence[TrainJob], *, parent_pid: int | None = None) -> list[str]:
    """argv of one attempt of a lockstep group (iamx.runner.lockstep): its runs in one process,
    each run's own lines in its train.log, behind the die-with-parent wrapper on Linux."""
    first = jobs[0]
    cmd = [
        sys.executable,
        "-m",
        "iamx.runner.lockstep",
        "--per-run-logs",
        "--threads",
        str(first.threads),
        *(first.final_eval.cli_args() if first.final_eval is not None else ()),
        *(str(job.run_dir) for job in jobs),
    ]
    return _behind_wrapper(cmd, parent_pid)


def child_env(threads: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a train process: thread pools sized to its share of the cores, so
    parallel runs do not oversubscribe the machine (each pool would otherwise take them all)."""
    env = dict(os.environ if base is None else base)
    for var in _THREAD_VARS:
        env[var] = str(threads)
    # OpenMP threads that wait by spinning collapse when the cores are busy (another sweep, a
    # colleague's job): a 2-thread smoke run took 82 s spinning vs 25 s passive on a loaded
    # 2-core machine. Results do not depend on it; a value the user set is kept.
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    env["PYTHONUNBUFFERED"] = "1"  # a killed run's last words still reach train.log
    return env


def _open_log(job: TrainJob, cmd: list[str], executor: str) -> Any:
    """train.log, appended to (earlier attempts stay readable), with a header per attempt."""
    log = open(job.run_dir / TRAIN_LOG, "ab")  # closed by the caller once the child has it
    header = (
        f"\n{ATTEMPT_HEADER} {job.attempt} of {job.run_id} on {socket.gethostname()} "
        f"({executor}), {time.strftime('%Y-%m-%d %H:%M:%S')}\n=== {cmd!r}\n"
    )
    log.write(header.encode())
    log.flush()
    return log


def attempts_alone(run_dir: Path) -> list[bool]:
    """For each sweep attempt in a run's train.log, in order: whether it trained the run in a
    process of its own (False: in a lockstep group). Empty without a train.log."""
    try:
        text = (run_dir / TRAIN_LOG).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    # the header names the executor in parentheses: "(local), ..." or "(local, lockstep), ..."
    return [
        ", lockstep), " not in line for line in text.splitlines() if line.startswith(ATTEMPT_HEADER)
    ]


def log_tail(run_dir: Path, lines: int = 15) -> str:
    """The last `lines` lines of the latest attempt in a run's train.log ("" if none)."""
    try:
        data = (run_dir / TRAIN_LOG).read_bytes()[-64_000:]
    except OSError:
        return ""
    text = data.decode("utf-8", errors="replace")
    text = text.rsplit("\n" + ATTEMPT_HEADER, 1)[-1]
    body = [ln for ln in text.splitlines()[1:] if not ln.startswith("=== ")]
    return "\n".join(body[-lines:]).strip()


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, which a cluster scheduler narrows;
    os.cpu_count() would count the whole machine)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


# ---- the interface ---------------------------------------------------------------------------


class Executor(ABC):
    """Runs :class:`TrainJob` s; used as a context manager (``__exit__`` stops what still runs)."""

    name: str

    @abstractmethod
    def capacity(self) -> int:
        """How many jobs may be in flight now (the sweep submits while fewer are)."""

    @abstractmethod
    def threads_per_run(self) -> int:
        """torch threads a new run gets on this executor."""

    @abstractmethod
    def submit(self, job: TrainJob) -> None:
        """Start one attempt (returns at once)."""

    @abstractmethod
    def wait(self, timeout: float) -> list[JobOutcome]:
        """Attempts that ended, waiting up to `timeout` seconds for the first one."""

    @abstractmethod
    def in_flight(self) -> int:
        """Jobs submitted and not yet returned by :meth:`wait`."""

    @abstractmethod
    def shutdown(self) -> None:
        """Stop every job still in flight (their runs resume on the next sweep)."""

    def describe(self) -> str:
        """One line for the sweep's header."""
        return self.name

    def __enter__(self) -> Executor:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.shutdown()


# ---- local: a pool of subprocesses ---------------------------------------------------------


def _spawn(job: TrainJob, cmd: list[str], executor: str) -> subprocess.Popen[bytes]:
    """Start one train process, its output appended to the run's train.log."""
    log = _open_log(job, cmd, executor)
    try:
        return subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=child_env(job.threads),
            # Local runs get their own session, so that a Ctrl-C in the terminal reaches only the
            # sweep, which then stops each run once (SIGTERM: finish the update, checkpoint);
            # the terminal's SIGINT on top would be a second signal and stop them at once.
            # They still die with the sweep (PR_SET_PDEATHSIG, `_die_with_parent`).
            start_new_session=executor == "local",
        )
    finally:
        log.close()  # the child has its own copy of the descriptor


class LocalExecutor(Executor):
    """Up to `jobs` train processes at once on this machine (default: one per core), each with
    `threads` torch threads (default 1: the networks are small, and a second thread per run
    cost more than it saved, most of all with the cores busy)."""

    name = "local"

    def __init__(
        self, jobs: int | None = None, *, cores: int | None = None, threads: int | None = None
    ) -> None:
        self.cores = cores or available_cores()
        self.jobs = jobs or self.cores
        if self.jobs < 1:
            raise ExecutorError(f"--jobs must be >= 1, got {self.jobs}")
        if threads is not None and threads < 1:
            raise ExecutorError(f"--threads must be >= 1, got {threads}")
        self.threads = threads
        # one entry per process: its runs (one, or a lockstep group's) and its start
        self._procs: dict[str, tuple[subprocess.Popen[bytes], float, tuple[str, ...]]] = {}

    def capacity(self) -> int:
        return self.jobs

    def threads_per_run(self) -> int:
        return self.threads or 1

    def describe(self) -> str:
        return f"local, {self.jobs} at once, {_plural(self.threads_per_run(), 'thread')} each"

    def submit(self, job: TrainJob) -> None:
        proc = _spawn(job, train_command(job), self.name)
        self._procs[job.run_id] = (proc, time.monotonic(), (job.run_id,))

    def submit_group(self, jobs: Sequence[TrainJob]) -> None:
        """Start one attempt of several runs in one lockstep process (one slot of `jobs`).
        The process's own output goes to the first run's train.log; every run's log gets the
        attempt's header and its own lines. Each run's outcome is the process's."""
        if len(jobs) == 1:
            self.submit(jobs[0])
            return
        cmd = lockstep_command(jobs)
        for job in jobs[1:]:
            _open_log(job, cmd, f"{self.name}, lockstep").close()
        proc = _spawn(jobs[0], cmd, self.name)
        self._procs[jobs[0].run_id] = (proc, time.monotonic(), tuple(j.run_id for j in jobs))

    def wait(self, timeout: float) -> list[JobOutcome]:
        deadline = time.monotonic() + timeout
        while True:
            done = []
            for key, (proc, t0, run_ids) in list(self._procs.items()):
                if proc.poll() is not None:
                    del self._procs[key]
                    done += [
                        JobOutcome(
                            run_id,
                            proc.returncode,
                            None,
                            socket.gethostname(),
                            time.monotonic() - t0,
                        )
                        for run_id in run_ids
                    ]
            if done or not self._procs or time.monotonic() >= deadline:
                return done
            time.sleep(min(0.05, max(0.0, deadline - time.monotonic())))

    def in_flight(self) -> int:
        return len(self._procs)

    def shutdown(self) -> None:
        stop_processes([proc for proc, _, _ in self._procs.values()])
        self._procs.clear()


def stop_processes(procs: Sequence[subprocess.Popen[bytes]]) -> None:
    """Stop train processes the way a stopped sweep does, locally or inside a Ray task.

    SIGTERM first: `iamx train` finishes the update in progress and checkpoints there. SIGKILL
    whatever is still there after STOP_GRACE_S, or at a second Ctrl-C / SIGTERM of the sweep;
    the checkpoint and the log's resume truncation make that safe too (it loses the updates
    since the last periodic checkpoint, never a metric)."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    deadline = time.monotonic() + STOP_GRACE_S
    try:
        for proc in procs:
            proc.wait(max(0.0, deadline - time.monotonic()))
    except BaseException:  # past the grace (TimeoutExpired), or a second Ctrl-C / SIGTERM
        pass
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


# ---- Ray: one remote task per attempt ---------------------------------------------------------


def _ray_train_task(job: TrainJob) -> JobOutcome:
    """Body of the Ray task: the same train subprocess, on whichever node Ray chose.

    The subprocess dies with this worker (PR_SET_PDEATHSIG on the worker's pid), so when Ray
    kills or loses the worker, no orphan keeps writing; Ray then retries the task (max_retries)
    and the new train process resumes from the run's checkpoint.
    """
    t0 = time.monotonic()
    proc = _spawn(job, train_command(job, parent_pid=os.getpid()), "ray")
    try:
        # Polled rather than proc.wait(): a stopping sweep's ray.cancel interrupts this thread
        # with a simulated SIGINT (_thread.interrupt_main), which does not wake a blocked
        # waitpid, only the next bytecode.
        while (returncode := proc.poll()) is None:
            time.sleep(0.2)
    except KeyboardInterrupt:  # the sweep is stopping: let the run checkpoint its update
        stop_processes([proc])
        raise
    return JobOutcome(job.run_id, returncode, None, socket.gethostname(), time.monotonic() - t0)


def _check_reachable(address: str, timeout: float = 10.0) -> None:
    """Fail fast for a HOST:PORT nobody listens on: ray.init would retry it for minutes."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return  # "auto", ray://…: let Ray interpret it
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as e:
        raise ExecutorError(
            f"cannot connect to the Ray cluster at {address}: {e.strerror or e}. Start it with "
            f"`ray start --head --port={port}` there, or check --address"
        ) from None


class RayExecutor(Executor):
    """Each attempt is a Ray task with `cpus_per_run` CPUs and `gpus_per_run` GPUs.

    `address`: "HOST:PORT" of a running cluster (``ray start --head``), or None to start a
    private one-machine Ray instance (or join the one ``RAY_ADDRESS`` names). Recent Ray (2.61
    here) authenticates with a token: the driver needs the cluster's (``RAY_AUTH_TOKEN`` or
    ``~/.ray/auth_token``), and a private instance writes a new ``~/.ray/auth_token`` if there
    is none. Ray's own `max_retries` re-runs a task whose worker died (node lost, OOM-killed,
    preempted); a train process that *exits* with an error is a failed attempt, retried by the
    sweep's ``--retries``.

    **Shared storage**: the results directory must be a path that every node sees, under the
    same name (NFS, a parallel filesystem, a bind mount...): a task writes its run directory
    wherever Ray placed it, the next attempt of that run may land on another node and must find
    the checkpoint, and the sweep reads progress.json and final.pt from the driver. Every node
    also needs the same Python environment with iamx installed (the task runs
    ``python -m iamx train`` with the worker's interpreter), and map files named by a grid
    must be at the same absolute path everywhere.
    """

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        cpus_per_run: float = 1.0,
        gpus_per_run: float = 0.0,
        max_retries: int = 3,
        *,
        jobs: int | None = None,
    ) -> None:
        if cpus_per_run <= 0 or gpus_per_run < 0:
            raise ExecutorError(
                f"--cpus-per-run must be > 0 and --gpus-per-run >= 0, got {cpus_per_run} and "
                f"{gpus_per_run}"
            )
        try:
            import ray
        except ImportError:
            raise ExecutorError(
                "--executor ray needs Ray, which is not installed here: pip install 'iamx[ray]' "
                "(or use --executor local)"
            ) from None
        self._ray = ray
        self.address = address
        self.cpus_per_run = float(cpus_per_run)
        self.gpus_per_run = float(gpus_per_run)
        self.max_retries = max_retries
        self.jobs = jobs
        self._refs: dict[Any, str] = {}
        self._capacity: tuple[float, int] | None = None  # (when measured, value)
        if address is not None:
            _check_reachable(address)
        try:
            if not ray.is_initialized():
                kwargs: dict[str, Any] = {"log_to_driver": False, "logging_level": "warning"}
                if address is None:
                    kwargs["include_dashboard"] = False  # only for an instance we start
                ray.init(address=address, **kwargs)
        except Exception as e:  # ray raises ConnectionError, RuntimeError, ValueError...
            where = f"the Ray cluster at {address}" if address else "a local Ray instance"
            raise ExecutorError(
                f"cannot connect to {where}: {type(e).__name__}: {e}. Is `ray start --head` "
                "running there, and does RAY_AUTH_TOKEN match the cluster's token?"
            ) from None
        self._task = ray.remote(_ray_train_task).options(
            num_cpus=self.cpus_per_run,
            num_gpus=self.gpus_per_run,
            max_retries=max_retries,
            retry_exceptions=False,
        )
        if self.capacity() < 1:
            total = ray.cluster_resources()
            raise ExecutorError(
                f"the Ray cluster cannot fit one run: it has {total.get('CPU', 0):g} CPUs and "
                f"{total.get('GPU', 0):g} GPUs, a run asks for {self.cpus_per_run:g} CPUs and "
                f"{self.gpus_per_run:g} GPUs (--cpus-per-run / --gpus-per-run)"
            )

    def capacity(self) -> int:
        # Runs the cluster can hold at once, re-read every 10 s so nodes that join (autoscaling)
        # are used. Submitting only that many keeps "running" in the manifest truthful: a task
        # queued in Ray would otherwise show as running.
        now = time.monotonic()
        if self._capacity is None or now - self._capacity[0] > 10:
            total = self._ray.cluster_resources()
            fit = math.floor(total.get("CPU", 0) / self.cpus_per_run + 1e-9)
            if self.gpus_per_run > 0:
                fit = min(fit, math.floor(total.get("GPU", 0) / self.gpus_per_run + 1e-9))
            if self.jobs is not None:
                fit = min(fit, self.jobs)
            self._capacity = (now, fit)
        return self._capacity[1]

    def threads_per_run(self) -> int:
        return max(1, math.floor(self.cpus_per_run))

    def describe(self) -> str:
        nodes = sum(1 for n in self._ray.nodes() if n.get("Alive"))
        return (
            f"ray ({nodes} nodes, {self.capacity()} runs at once, {self.cpus_per_run:g} CPUs "
            f"and {self.gpus_per_run:g} GPUs each)"
        )

    def submit(self, job: TrainJob) -> None:
        self._refs[self._task.remote(job)] = job.run_id

    def wait(self, timeout: float) -> list[JobOutcome]:
        if not self._refs:
            return []
        ready, _ = self._ray.wait(list(self._refs), num_returns=1, timeout=timeout)
        if ready:  # collect everything else that is ready too
            ready, _ = self._ray.wait(list(self._refs), num_returns=len(self._refs), timeout=0)
        out = []
        for ref in ready:
            run_id = self._refs.pop(ref)
            try:
                out.append(self._ray.get(ref))
            except self._ray.exceptions.RayError as e:
                first = str(e).strip().splitlines()[0] if str(e).strip() else ""
                out.append(
                    JobOutcome(
                        run_id,
                        None,
                        f"Ray task failed after {self.max_retries} retries: "
                        f"{type(e).__name__}: {first}",
                    )
                )
        return out

    def in_flight(self) -> int:
        return len(self._refs)

    def shutdown(self) -> None:
        # A plain cancel interrupts each running task, which stops its train process as a local
        # sweep does (`stop_processes`: finish the update, checkpoint) and ends; a pending task
        # is dropped. Whatever is still running after the grace, or at a second Ctrl-C, is
        # cancelled with force=True: that kills its worker, and the train process dies with it
        # (PDEATHSIG). Only unfinished tasks are cancelled: a cancel that meets a task as its
        # result comes in can trip a check in Ray's core worker ("Tried to complete task that
        # was not pending", seen with Ray 2.61; ray-project/ray#54798 fixed a sibling), which
        # aborts the sweep instead of letting it exit as interrupted.
        running = self._unfinished(list(self._refs))
        try:
            self._cancel(running, force=False)
            running = self._unfinished(running, timeout=STOP_GRACE_S + 10)
        except BaseException:  # a second Ctrl-C / SIGTERM: stop them now
            running = self._unfinished(running)
        finally:
            self._cancel(running, force=True)
            self._refs.clear()
            if self._ray.is_initialized():
                self._ray.shutdown()

    def _unfinished(self, refs: list[Any], timeout: float = 0) -> list[Any]:
        """The tasks of `refs` whose result has not come in within `timeout` seconds (all of
        them if Ray cannot say)."""
        try:
            return (
                list(self._ray.wait(refs, num_returns=len(refs), timeout=timeout)[1])
                if refs
                else []
            )
        except Exception:
            return refs

    def _cancel(self, refs: Sequence[Any], *, force: bool) -> None:
        for ref in refs:
            try:
                self._ray.cancel(ref, force=force)
            except Exception:  # already finished, or the cluster is gone: nothing to stop
                pass
