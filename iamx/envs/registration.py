"""Gymnasium ids of the four study environments (cheap: entry points are strings)."""

from __future__ import annotations

import gymnasium as gym

from iamx.envs.maps import STUDY_MAPS


def env_id(map_name: str) -> str:
    """`iamx/MicrortsMining10x10F9-v0` for "10x10"."""
    return f"iamx/MicrortsMining{map_name}F9-v0"


def register_envs() -> None:
    """Register every study map once; `gymnasium.make` then returns the bare env, so that
    `action_masks()` is reachable without unwrapping (the time limit is the env's own)."""
    for name in STUDY_MAPS:
        if env_id(name) in gym.registry:
            continue
        gym.register(
            id=env_id(name),
            entry_point="iamx.envs.single:MiningEnv",
            vector_entry_point="iamx.envs.vector:MiningVecEnv",
            kwargs={"map": name},
            order_enforce=False,
            disable_env_checker=True,
        )
