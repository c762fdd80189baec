"""Masks per chosen source (μRTS's mask_mode "full") in the value-based learner: every choice
is made source first, the other components over the chosen source's own legal actions, in the
behaviour, the greedy choice and the masked target; the replay buffer keeps each state's rows
per source, and a run so masked issues no order the engine rejects."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iamx.envs.vector import MiningVecEnv
from iamx.learn.config import ConfigError, preset_config
from iamx.learn.dqn.targets import (
    bdq_target,
    conditioned_valid,
    epsilon_greedy,
    greedy_actions,
    padded_valid,
)
from iamx.learn.dqn.trainer import DQNTrainer
from iamx.learn.padded import PaddedLayout
from iamx.runlog import read_run_log

HUGE = 1e6
# two sources; source 0 may only take action 2 of component 1, source 1 only actions 0 and 1
LAYOUT = PaddedLayout((2, 3))
FLAT = torch.tensor([[True, True, True, True, True]])  # the union over the sources
ROWS = torch.tensor([[[False, False, True], [True, True, False]]])


def condition_for(flat, rows):
    games = torch.arange(len(flat))
    return lambda source: conditioned_valid(LAYOUT, flat, rows[games, source])


def q_of(row):
    return LAYOUT.gather(torch.tensor([row]), float("-inf"))


def test_the_greedy_choice_takes_the_rest_from_the_chosen_source():
    q = q_of([0.0, 1.0, 0.5, 0.2, HUGE])  # source 1 is best; action 2 is source 0's only
    flat = padded_valid(LAYOUT, FLAT)
    assert greedy_actions(LAYOUT, q, flat).tolist() == [[1, 2]]  # the union lets 2 through
    by_source = greedy_actions(LAYOUT, q, flat, condition_for(FLAT, ROWS))
    assert by_source.tolist() == [[1, 0]]


def test_the_masked_target_values_the_chosen_sources_actions_only():
    q = q_of([0.0, 1.0, 0.5, 0.2, HUGE])
    flat = padded_valid(LAYOUT, FLAT)
    args = (LAYOUT, torch.zeros(1), torch.ones(1), q, q, flat)
    assert bdq_target(*args).item() == pytest.approx((1.0 + HUGE) / 2)
    assert bdq_target(*args, condition_for(FLAT, ROWS)).item() == pytest.approx((1.0 + 0.5) / 2)


def test_epsilon_greedy_explores_within_the_drawn_sources_actions():
    n = 400
    flat, rows = FLAT.repeat(n, 1), ROWS.repeat(n, 1, 1)
    q = q_of([0.0, 1.0, 0.5, 0.2, HUGE]).repeat(n, 1, 1)
    valid = padded_valid(LAYOUT, flat)
    torch.manual_seed(0)
    actions = epsilon_greedy(LAYOUT, q, valid, 1.0, condition=condition_for(flat, rows))
    pairs = {tuple(a) for a in actions.tolist()}
    assert pairs == {(0, 2), (1, 0), (1, 1)}  # every legal pair, no other
    # rows that allow what the flat mask allows: the same draws give the same actions
    same = torch.ones_like(rows)
    torch.manual_seed(0)
    plain = epsilon_greedy(LAYOUT, q, valid, 0.5)
    torch.manual_seed(0)
    conditioned = epsilon_greedy(LAYOUT, q, valid, 0.5, condition=condition_for(flat, same))
    assert torch.equal(plain, conditioned)


def test_the_env_gives_flat_masks_and_unit_rows_from_one_pass():
    env = MiningVecEnv(2, "10x10", mask_mode="full")
    env.reset()
    flat, rows = env.masks_and_unit_rows()
    assert np.array_equal(flat, env.action_masks())
    assert np.array_equal(rows, env.unit_action_masks())
    paper = MiningVecEnv(2, "10x10")
    paper.reset()
    flat, rows = paper.masks_and_unit_rows()
    assert np.array_equal(flat, paper.action_masks()) and np.array_equal(
        rows, env.unit_action_masks()
    )


def _run(tmp_path, mode):
    cfg = preset_config(
        "fast",
        algo="dqn-mask",
        map="4x4",
        seed=1,
        mask_mode=mode,
        num_envs=2,
        num_steps=128,
        total_steps=3 * 256,
        dqn_learning_starts=128,
        dqn_buffer_size=1024,
        torch_threads=1,
        mr_eval=False,
    )
    out = tmp_path / mode
    assert DQNTrainer(cfg, out).run()["status"] == "done"
    episodes = read_run_log(out / "run.mcap").train_episodes
    assert episodes
    return sum(e["a_invalid"] for e in episodes)


def test_a_run_masked_per_source_issues_no_order_the_engine_rejects(tmp_path):
    """With the study's mask a masked DQN still sends orders to busy units (its quirk) and
    types a unit cannot take; masked per chosen source, none of either."""
    assert _run(tmp_path, "paper") > 0
    assert _run(tmp_path, "full") == 0


def test_full_is_refused_where_it_cannot_act():
    with pytest.raises(ConfigError, match="mask_mode 'full' .* valid: 'paper' or 'exact'"):
        preset_config("paper", algo="on-piam", mask_mode="full")
    cfg = preset_config("taxi", algo="dqn-mask", map="Taxi-v4", seed=1, mask_mode="full")
    with pytest.raises(ValueError, match="masks per chosen source unit are μRTS's"):
        DQNTrainer(cfg, "/nonexistent/never-written")
