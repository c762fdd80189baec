"""Suite-wide setup."""

from __future__ import annotations

import os

import pytest


def pytest_configure(config: pytest.Config) -> None:
    """In the controller, before xdist starts its workers: one torch thread a process, and the
    game's numba kernels compiled once.

    On a clean clone the kernels are not yet in their on-disk cache (`cache=True`, under
    iamx/envs/__pycache__), and compiling them takes about 30 s of CPU. Without this, both
    workers and every `iamx` process a test starts in the suite's first minute compile them
    at once, each for itself. Afterwards they all load the cache.
    """
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has done it
        return
    if getattr(config.option, "numprocesses", None):
        # One torch (OpenMP) thread per process, for the workers and every process they start:
        # xdist already runs a worker per core, and two workers of two threads each on two
        # cores spend their time spinning (tests/learn/test_trainer.py and tests/envs: 173 s
        # with torch's default, 126 s with one thread, on 2 cores, 2026-12-17). A test that
        # asks for threads (`--threads`, `torch_threads`) still gets them.
        os.environ.setdefault("OMP_NUM_THREADS", "1")
    from iamx.envs.random_play import MaskedRandomPolicy
    from iamx.envs.vector import MaskMode, MiningVecEnv

    for mode in MaskMode:
        env = MiningVecEnv(2, "4x4", mask_mode=mode)
        env.reset(seed=0)
        policy = MaskedRandomPolicy(env.nvec, seed=0)
        for _ in range(3):
            env.step(policy(env.action_masks()))  # full mode: the per-unit masks' kernel too
        env.close()
