"""Connect Four against a random opponent (iamx.envs.zoo): PettingZoo's rules, one seat."""

import subprocess
import sys

import gymnasium as gym
import numpy as np

import iamx  # noqa: F401  (registers the ids)
from iamx.envs.description import resolve_env


def test_resolves_with_the_mask_in_the_observation():
    desc = resolve_env("iamx/ConnectFourVsRandom-v0")
    assert desc.mask_source == "obs" and desc.nvec == (7,)
    assert desc.obs_kind == "image" and desc.obs_shape == (6, 7, 2)
    assert desc.solve_threshold == 1.0 and desc.max_episode_steps == 21


def test_each_step_is_a_move_and_the_reply_and_an_illegal_move_loses():
    env = gym.make("iamx/ConnectFourVsRandom-v0")
    obs, _ = env.reset(seed=1)
    assert obs["observation"].sum() == 0 and obs["action_mask"].all()
    obs, reward, terminated, truncated, _ = env.step(3)
    # the learner's stone and the opponent's reply are both on the board
    assert obs["observation"][..., 0].sum() == 1 and obs["observation"][..., 1].sum() == 1
    assert reward == 0 and not terminated
    for _ in range(2):  # fill column 0 to the top (6 stones) with both players' moves
        obs, *_ = env.step(0)
    while obs["action_mask"][0]:
        obs, reward, terminated, truncated, _ = env.step(0)
        if terminated:
            break
    if not terminated:  # column 0 is full: playing it is illegal, and the game is lost
        obs, reward, terminated, truncated, _ = env.step(0)
        assert terminated and reward == -1.0


def test_a_game_ends_with_the_winner_rewarded():
    env = gym.make("iamx/ConnectFourVsRandom-v0")
    outcomes = []
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed + 1000)  # not the opponent's stream (same seed)
        terminated = truncated = False
        while not (terminated or truncated):
            action = int(rng.choice(np.flatnonzero(obs["action_mask"])))
            obs, reward, terminated, truncated, _ = env.step(action)
        outcomes.append(reward)
    assert set(outcomes) <= {-1.0, 0.0, 1.0} and 1.0 in outcomes and -1.0 in outcomes


def test_makes_the_game_without_pettingzoos_deprecated_module_import():
    # PettingZoo 1.28 warns, on importing pettingzoo.classic.connect_four_v3, that this API
    # will be removed; a fresh interpreter, since the warning fires once, at first import.
    code = "import gymnasium as gym, iamx; gym.make('iamx/ConnectFourVsRandom-v0').reset(seed=0)"
    deprecated = "error:The old environment creation API:DeprecationWarning"
    cmd = [sys.executable, "-W", deprecated, "-c", code]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
