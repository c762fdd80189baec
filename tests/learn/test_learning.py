"""Learning, pinned: 4x4, paper preset, seed 1, 150,000 steps (SPEC D's "what to expect early").

Both runs train at once, as subprocesses with one torch thread each, so the pair costs the time
of one run on a 2-core machine.
"""

import subprocess
import sys

import pytest

from iamx.report.build import summarize_run

STEPS = 150_000
THRESHOLD = 30.0  # mean training return over the last 10 episodes (the near pile gives 40)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("learning")
    procs = {
        algo: subprocess.Popen(
            [
                sys.executable,
                "-m",
                "iamx",
                "train",
                "--algo",
                algo,
                "--map",
                "4x4",
                "--seed",
                "1",
                "--steps",
                str(STEPS),
                "--preset",
                "paper",
                "--threads",
                "1",
                "--quiet",
                "--out",
                str(root / algo),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for algo in ("on-piam", "off-piam")
    }
    for algo, proc in procs.items():
        out, _ = proc.communicate(timeout=900)
        assert proc.returncode == 0, f"{algo} failed:\n{out}"
    return root


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["on-piam", "off-piam"])
def test_masked_ppo_learns_to_mine_4x4(trained, algo):
    metrics = summarize_run(trained / algo).to_json()
    assert metrics["steps"] >= STEPS
    assert metrics["train"]["r_episode"] >= THRESHOLD, metrics["train"]
