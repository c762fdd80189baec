"""Exec a command that the kernel kills when its parent dies (Linux ``PR_SET_PDEATHSIG``).

Usage: ``python _die_with_parent.py PARENT_PID PROGRAM [ARG...]``.

Run as a *script*, not ``-m``, so it imports nothing of iamx (it starts in ~20 ms). It asks the
kernel to send SIGKILL when the thread that forked it exits, checks that the parent it was given
is still its parent (otherwise the parent died before the request and no signal will ever come),
then replaces itself with PROGRAM: the death signal survives ``execve``, so PROGRAM itself dies
with the sweep (or the Ray worker) that started it, even when that one is SIGKILLed.

Why not ``preexec_fn``: Python documents it as unsafe in a process with threads (the child can
deadlock between fork and exec), and both a sweep (tqdm's monitor) and a Ray worker (gRPC) have
threads. Here the request runs in a fresh, single-threaded interpreter.

It also keeps ``nice iamx sweep`` meaning what it says. A local run starts in a session of its
own, and Linux's autogroup scheduler (``/proc/sys/kernel/sched_autogroup_enabled``, on by
default on desktop and many server kernels) shares the CPU between sessions first and applies
a process's niceness only within its session: a run niced to 19 but alone in its session took
as much CPU as the user's whole shell session (measured on a 2-core machine: a clean clone's CI
took 50 min beside two runs niced to 19, and 23 min once their sessions were niced too). So the
wrapper gives the run's session the niceness the run inherited (``/proc/self/autogroup``),
where there is such a file and the run is niced at all; a kernel that refuses leaves the run
as it was.

On other systems there is no ``prctl``; the command is exec'd as is (children then share only the
sweep's process group, which a terminal's Ctrl-C still reaches).
"""

import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
AUTOGROUP = "/proc/self/autogroup"


def nice_session() -> None:
    """Give this process's autogroup (its session's share of the CPU) its own niceness, if
    the session is its own: a run that shares a session (a Ray worker's, a user's shell)
    leaves it alone, since the others in it did not ask to be niced."""
    niceness = os.nice(0)
    if niceness <= 0 or os.getsid(0) != os.getpid():
        return  # a new autogroup starts at 0 already; raising priority needs privileges
    try:
        with open(AUTOGROUP, "w") as f:
            f.write(str(niceness))
    except OSError:
        pass  # no autogroup support, or not allowed: the run keeps the default share


def main() -> None:
    parent, argv = int(sys.argv[1]), sys.argv[2:]
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            err = ctypes.get_errno()
            sys.exit(f"iamx: prctl(PR_SET_PDEATHSIG) failed: {os.strerror(err)}")
        if os.getppid() != parent:
            sys.exit(f"iamx: parent {parent} died before its run started; not starting it")
        nice_session()
    os.execv(argv[0], argv)


if __name__ == "__main__":
    main()
