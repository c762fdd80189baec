"""The shipped value-based grids: each cross-domain one is its PPO twin's env, preset and seeds
with every value-based variant (so the two folders report side by side), and dqn-10x10,
dqn-16x16 and dqn-24x24 are dqn-4x4's settings on the larger maps (the larger two at twice the
budget)."""

from __future__ import annotations

from pathlib import Path

import pytest

from iamx.learn.algorithms import family_of
from iamx.runner.grid import load_grid

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"
VALUE_BASED = (
    "dqn-mask",
    "dqn-mask-select",
    "dqn-mask-floor",
    "dqn-mask-elim",
    "dqn-penalty-0.01",
    "dqn-penalty-0.1",
    "dqn-none",
)
TWINS = ["bench-leduc", "bench-jobshop", "bench-knapsack", "bench-chess", "connect-four"]


@pytest.mark.parametrize("ppo", TWINS)
def test_a_cross_domain_value_based_grid_mirrors_its_ppo_twin(ppo):
    twin, dqn = load_grid(EXPERIMENTS / f"{ppo}.toml"), load_grid(EXPERIMENTS / f"{ppo}-dqn.toml")
    assert dqn.name == f"{ppo}-dqn" and dqn.algorithms == VALUE_BASED
    assert (dqn.envs, dqn.maps, dqn.seeds, dqn.preset) == (
        twin.envs,
        twin.maps,
        twin.seeds,
        twin.preset,
    )
    assert all(family_of(a) == "ppo" for a in twin.algorithms)
    # the settings both families read, other than the learning rate, are the twin's
    shared = (
        "num_envs",
        "num_steps",
        "mr_interval",
        "mr_steps",
        "mr_num_envs",
        "gamma",
        "mlp_hidden",
    )
    ref = twin.runs()[0].config
    for run in dqn.runs():
        assert all(getattr(run.config, f) == getattr(ref, f) for f in shared), run.run_id
    # every finished value-based run is played with its mask removed, sampled and greedy
    assert dqn.final_eval is not None and dqn.final_eval.episodes == 20


@pytest.mark.parametrize(
    ("map_name", "steps"), [("10x10", 100_000), ("16x16", 200_000), ("24x24", 200_000)]
)
def test_a_larger_map_value_based_grid_is_dqn_4x4_on_that_map(map_name, steps):
    small = {r.run_id: r.config for r in load_grid(EXPERIMENTS / "dqn-4x4.toml").runs()}
    large = {r.run_id: r.config for r in load_grid(EXPERIMENTS / f"dqn-{map_name}.toml").runs()}
    assert len(large) == len(small) == len(VALUE_BASED) * 4
    for rid, cfg in small.items():
        expected = cfg.replace(map=map_name, total_steps=steps)
        assert large[rid.replace("__4x4__", f"__{map_name}__")] == expected


def test_dqn_4x4_full_is_dqn_4x4_masked_per_chosen_unit():
    """Each run has its twin in dqn-4x4: the same seed and settings, the mask the only change."""
    flat = {r.run_id: r.config for r in load_grid(EXPERIMENTS / "dqn-4x4.toml").runs()}
    full = {r.run_id: r.config for r in load_grid(EXPERIMENTS / "dqn-4x4-full.toml").runs()}
    assert sorted(full) == sorted(
        k for k in flat if k.split("__")[0] in ("dqn-mask", "dqn-mask-elim")
    )
    for rid, cfg in full.items():
        assert cfg.mask_mode == "full" and cfg == flat[rid].replace(mask_mode="full")
