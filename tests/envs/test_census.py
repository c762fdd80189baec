"""The hidden fraction (iamx.envs.census) and `iamx envs`: values known by construction."""

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import tests.envs.userenvs as U
from iamx.cli import main
from iamx.envs.census import census, hidden_shares
from tests.envs.domains import without_module


class NoMaskEnv(gym.Env):
    """Discrete actions and no mask under any convention (entry point form for `iamx envs`)."""

    action_space = spaces.Discrete(3)
    observation_space = spaces.Box(0.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}


def test_shares_per_component_and_joint():
    # component 0: 1 of 3 valid, component 1: both valid; the second state: 3 of 3 and 1 of 2
    masks = np.array([[1, 0, 0, 1, 1], [1, 1, 1, 0, 1]], bool)
    per, joint = hidden_shares(masks, (3, 2))
    np.testing.assert_allclose(per, [[2 / 3, 0.0], [0.0, 0.5]])
    np.testing.assert_allclose(joint, [2 / 3, 0.5])
    with pytest.raises(ValueError, match=r"expected shape \(S, 5\) for nvec \(3, 2\)"):
        hidden_shares(masks[:, :4], (3, 2))


def test_an_env_that_forbids_k_of_n_actions_hides_k_over_n():
    # the pick game forbids exactly 2 of its 5 actions in every state, whatever the convention
    for env_id in ("InfoMaskEnv-v0", "MethodMaskEnv-v0", "DictObsMaskEnv-v0"):
        c = census(f"tests.envs.userenvs:{env_id}", steps=64, seed=1)
        assert c.nvec == (U.N_ACTIONS,) and c.steps == 64 and c.episodes > 0
        assert c.joint == pytest.approx(2 / U.N_ACTIONS) and c.components == (c.joint,)


def test_multidiscrete_per_component_and_the_product_space():
    c = census("tests.envs.userenvs:MultiDiscreteMaskEnv-v0", steps=40, seed=2)
    n0, n1 = U.MultiDiscreteMaskEnv.NVEC  # 2 forbidden in each component
    assert c.components == pytest.approx((2 / n0, 2 / n1))
    assert c.joint == pytest.approx(1 - (n0 - 2) / n0 * (n1 - 2) / n1)
    assert c.mask_source == "method" and not c.discrete


def test_masked_random_play_only_takes_valid_actions_and_is_seeded():
    a = census("iamx/ConnectFourVsRandom-v0", steps=256, seed=3)
    assert a == census("iamx/ConnectFourVsRandom-v0", steps=256, seed=3)
    # a full column is the only thing hidden: none at the start, a few late in a game
    assert 0.0 < a.joint < 0.2 and a.mask_source == "obs" and a.solve_threshold == 1.0


def test_the_cli_prints_a_row_per_env(capsys):
    argv = ["envs", "tests.envs.userenvs:InfoMaskEnv-v0", "4x4", "--steps", "40"]
    assert main([*argv, "--episodes", "0"]) == 0  # the census alone: no return column
    out = capsys.readouterr().out.splitlines()
    assert out[2].startswith(
        "| tests.envs.userenvs:InfoMaskEnv-v0 | Discrete(5) | info | 3 | 40.0% |"
    )
    assert out[3].startswith("| 4x4 | MultiDiscrete(") and "| microrts | 40 |" in out[3]
    assert len(out[3].split("|")[6].split(",")) == 8  # μRTS's 8 components, each its share
    assert "40 steps of masked random play (seed 0)" in out[-1]
    assert out[0].endswith("| hidden per component |")
    # with episodes: each env's masked random return, the floor of the report's MR retention
    assert main([*argv, "--episodes", "4"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("| hidden per component | masked random return |")
    # the pick game ends at its third hit or its eighth step: 0 to 3 points an episode
    mean, std = (float(x) for x in out[2].split("|")[7].split("±"))
    assert 0 < mean <= 3 and std >= 0 and out[3].count("|") == 8
    assert "over 4 episodes (seed 0)" in out[-1]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["Taxi-v9"], r"unknown environment 'Taxi-v9'; valid: a study map .*iamx/Leduc"),
        (
            ["tests.envs.test_census:NoMaskEnv"],
            r"no action mask found: expected .*'obs'.*'info'.*'method'",
        ),
        (["4x4", "--steps", "0"], r"census: steps must be >= 1, got 0"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, argv, message):
    assert main(["envs", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1
    assert re.search(message, err), err


def test_a_missing_extra_is_named(capsys, monkeypatch):
    without_module(monkeypatch, "pettingzoo")
    assert main(["envs", "iamx/ConnectFourVsRandom-v0"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "pip install 'iamx[zoo]'" in err


def test_microrts_first_state_hides_what_the_map_says():
    # The 4x4 map starts with 2 own units (base, worker) and 2 enemy ones on 16 cells: the mask
    # offers those 2 as sources and the 2 enemies as attack cells, nothing else is hidden.
    c = census("4x4", steps=1, num_envs=1)
    assert c.steps == 1
    assert c.components == pytest.approx((14 / 16, 0, 0, 0, 0, 0, 0, 14 / 16))
    assert c.joint == pytest.approx(1 - (2 / 16) * (2 / 16))


@pytest.mark.parametrize("mode", ["paper", "exact"])
def test_microrts_masks_the_learners_use_hide_no_action_type_or_parameter(mode):
    # In the modes the learners train with, the mask's blocks 1-6 are all ones whatever the
    # state, so they are hidden 0% exactly, and the census reads what the policy applies.
    from iamx.envs.description import resolve_env

    c = census(resolve_env("4x4", kwargs={"mask_mode": mode}), steps=200, seed=4)
    assert c.components[1:7] == (0.0,) * 6
    assert 0.5 < c.components[0] < 1.0 and 0.5 < c.components[7] <= 1.0


def test_a_census_of_the_unit_conditioned_mask_is_refused():
    from iamx.envs.description import resolve_env

    desc = resolve_env("4x4", kwargs={"mask_mode": "full"})
    with pytest.raises(ValueError, match=r"mask_mode 'full' conditions .* use 'paper' or 'exact'"):
        census(desc, steps=8)
