"""Suite-wide setup."""

from __future__ import annotations

import pytest


def pytest_configure(config: pytest.Config) -> None:
    """Compile the game's numba kernels once, in the controller, before xdist starts its workers.

    On a clean clone the kernels are not yet in their on-disk cache (`cache=True`, under
    iamx/envs/__pycache__), and compiling them takes about 30 s of CPU. Without this, both
    workers and every `iamx` process a test starts in the suite's first minute compile them
    at once, each for itself. Afterwards they all load the cache.
    """
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has done it
        return
    from iamx.envs.random_play import MaskedRandomPolicy
    from iamx.envs.vector import MaskMode, MiningVecEnv

    for mode in MaskMode:
        env = MiningVecEnv(2, "4x4", mask_mode=mode)
        env.reset(seed=0)
        policy = MaskedRandomPolicy(env.nvec, seed=0)
        for _ in range(3):
            env.step(policy(env.action_masks()))
        env.unit_action_masks()
        env.close()
