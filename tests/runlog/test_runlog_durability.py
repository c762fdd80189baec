"""A writer process killed with SIGKILL keeps every message whose write() had returned.

The brief allows losing the last ~1 s; the writer hands every message to the OS before write()
returns, so the test asserts the stronger property: nothing reported as written is lost, both
when the kill lands mid-stream and after a quiet spell (the case a time-based flush would miss).
"""

import os
import signal
import subprocess
import sys

import pytest

from iamx.runlog import read_run_log

CHILD = r"""
import itertools, sys, time
from iamx.runlog import Channel, RunLogWriter

path, mode = sys.argv[1], sys.argv[2]
log = RunLogWriter(path, config={"child": True})
for i in itertools.count():
    episode = {"step": i, "update": 0, "r_episode": 0.5, "length": 1,
               "a_null": 0, "a_busy": 0, "a_owner": 0}
    log.write(Channel.TRAIN_EPISODE, episode)
    print(i, flush=True)  # reported only after write() returned
    if mode == "idle" and i == 49:
        print("idle", flush=True)
        time.sleep(60)  # killed long before this ends
"""


@pytest.mark.parametrize("mode", ["streaming", "idle"])
def test_sigkilled_writer_keeps_every_reported_message(run_dir, mode):
    path = run_dir / "run.mcap"
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    reported = -1
    try:
        for line in child.stdout:
            if line.strip() == "idle":
                break
            reported = int(line)
            if mode == "streaming" and reported >= 300:
                break
        else:
            pytest.fail(f"child exited early: {child.wait()} {child.stderr.read()}")
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()  # no-op after SIGKILL; cleans up if the loop above raised
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL

    log = read_run_log(path)
    steps = [e["step"] for e in log.train_episodes]
    assert log.config == {"child": True}
    assert steps == list(range(len(steps)))  # a gap-free prefix ...
    assert len(steps) >= reported + 1  # ... holding every message reported as written
    assert not log.complete and log.error
