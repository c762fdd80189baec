"""Benchmarks: measured, never asserted. `iamx bench env` times masked random play."""

from __future__ import annotations

import time
from dataclasses import dataclass

from iamx.envs.random_play import MaskedRandomPolicy
from iamx.envs.vector import MiningVecEnv


@dataclass(frozen=True)
class EnvBenchResult:
    map: str
    num_envs: int
    steps: int  # environment steps (games x batch steps)
    seconds: float
    mask_sample_fraction: float  # share of the time spent computing masks and sampling

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds


def bench_env(
    map_name: str, num_envs: int, min_env_steps: int = 200_000, min_batch_steps: int = 400
) -> EnvBenchResult:
    """Masked random play on `num_envs` games: masks, sampling and the step, as a learner sees
    them (observations copied out, SAME_STEP autoreset). The first step (compilation) is not
    timed."""
    env = MiningVecEnv(num_envs, map_name, autoreset_mode="same_step")
    policy = MaskedRandomPolicy(env.nvec, seed=0)
    env.reset()
    env.step(policy(env.action_masks()))
    batch_steps = max(min_batch_steps, min_env_steps // num_envs)
    in_masks = 0.0
    start = time.perf_counter()
    for _ in range(batch_steps):
        t0 = time.perf_counter()
        actions = policy(env.action_masks())
        in_masks += time.perf_counter() - t0
        env.step(actions)
    seconds = time.perf_counter() - start
    return EnvBenchResult(map_name, num_envs, batch_steps * num_envs, seconds, in_masks / seconds)


def format_env_results(results: list[EnvBenchResult]) -> str:
    lines = [
        "| map | num_envs | env steps/s | share in masks+sampling |",
        "|---|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r.map} | {r.num_envs} | {r.steps_per_second:,.0f} | "
            f"{100 * r.mask_sample_fraction:.0f}% |"
        )
    return "\n".join(lines)
