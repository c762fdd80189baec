"""The value-based family's core: its variant table, the masked target, the floor term, the
learned mask of dqn-mask-elim, BDQ's averaged target, the replay buffer's n-step windows,
ε-greedy, and the evaluation that plays the Q-function with its mask removed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from iamx.learn.algorithms import UnknownAlgorithmError, family_of, get_algorithm
from iamx.learn.config import ConfigError, preset_config
from iamx.learn.dqn.replay import ReplayBuffer
from iamx.learn.dqn.targets import (
    bdq_target,
    epsilon_greedy,
    floor_loss,
    greedy_actions,
    padded_valid,
    q_values,
    validity_loss,
)
from iamx.learn.dqn.trainer import DQNTrainer
from iamx.learn.dqn.variants import get_dqn_variant
from iamx.learn.padded import PaddedLayout

NVEC = (3, 2)
HUGE = 1e6


def tiny(algo="dqn-mask", map="4x4", **kw):
    base = dict(
        num_steps=32,
        dqn_learning_starts=16,
        dqn_buffer_size=64,
        dqn_batch_size=8,
        total_steps=64,
        torch_threads=1,
    )
    return preset_config("paper", algo=algo, map=map, seed=1, **{**base, **kw})


def test_variant_table_says_where_the_mask_acts():
    rows = {
        name: get_dqn_variant(name)
        for name in ("dqn-mask", "dqn-mask-select", "dqn-mask-floor", "dqn-mask-elim", "dqn-none")
    }
    assert rows["dqn-mask"].target_masked and not rows["dqn-mask-select"].target_masked
    assert rows["dqn-mask-floor"].floor and not rows["dqn-mask"].floor
    assert rows["dqn-mask-elim"].learns_mask and not rows["dqn-mask-elim"].floor
    assert sum(r.learns_mask for r in rows.values()) == 1
    assert all(r.behaviour_masked and r.greedy_masked for n, r in rows.items() if n != "dqn-none")
    assert not rows["dqn-none"].uses_mask and not rows["dqn-none"].mr_eval
    penalty = get_dqn_variant("dqn-penalty-0.1")
    assert penalty.penalty == 0.1 and not penalty.uses_mask
    assert family_of("dqn-mask") == "dqn" and family_of("on-piam") == "ppo"
    assert get_algorithm("on-piam").name == "on-piam"
    with pytest.raises(UnknownAlgorithmError, match="dqn-mask"):
        get_algorithm("dqn-msk")
    with pytest.raises(UnknownAlgorithmError, match="R must be"):
        get_algorithm("dqn-penalty--1")


def _huge_invalid_case():
    """One state, two components; component 0's action 2 is invalid and its Q-value huge."""
    layout = PaddedLayout(NVEC)
    q = layout.gather(torch.tensor([[1.0, 0.5, HUGE, 0.2, 0.4]]), float("-inf"))
    valid = padded_valid(layout, torch.tensor([[True, True, False, True, True]]))
    return layout, q, valid


@pytest.mark.parametrize("name", ["dqn-mask", "dqn-mask-select"])
def test_the_masked_target_ignores_a_huge_invalid_value(name):
    layout, q, valid = _huge_invalid_case()
    variant = get_dqn_variant(name)
    y = bdq_target(
        layout,
        torch.tensor([0.0]),
        torch.tensor([1.0]),
        q,
        q,
        valid if variant.target_masked else None,
    )
    if variant.target_masked:
        assert y.item() == pytest.approx((1.0 + 0.4) / 2)  # best valid of each component
    else:
        assert y.item() == pytest.approx((HUGE + 0.4) / 2)  # the invalid value leaks in


def test_the_trainers_target_follows_its_variant(tmp_path):
    """Through DQNTrainer.td_target: the online network's heads made to put a huge value on an
    action the mask forbids; dqn-mask's target stays small, dqn-mask-select's does not. (The
    dueling mean over valid actions: over all of them, the huge advantage would shift every
    valid value of its component by -HUGE/16, into both targets.)"""
    out = {}
    for name in ("dqn-mask", "dqn-mask-select"):
        trainer = DQNTrainer(tiny(name, dqn_dueling_mean="valid"), tmp_path / name)
        obs, _ = trainer.env.reset()
        mask = torch.as_tensor(trainer.env.action_masks())
        invalid = int(torch.nonzero(~mask[0])[0])  # a source cell without an own unit
        with torch.no_grad():
            for net in (trainer.model, trainer.target):
                net.advantage.bias[invalid] += HUGE
        valid = padded_valid(trainer.layout, mask)
        x = trainer._net_input(obs)
        out[name] = trainer.td_target(x, valid, torch.zeros(1), torch.ones(1)).item()
    assert abs(out["dqn-mask"]) < 1e3
    assert out["dqn-mask-select"] > HUGE / 10


def test_bdq_target_averages_the_components():
    layout = PaddedLayout(NVEC)
    online = layout.gather(torch.tensor([[0.0, 5.0, 1.0, 2.0, 0.0]]), float("-inf"))
    target = layout.gather(torch.tensor([[7.0, 3.0, 9.0, 1.0, 4.0]]), float("-inf"))
    # the online net picks (1, 0); the target net values them 3 and 1; γ^n = 0.5
    y = bdq_target(layout, torch.tensor([2.0]), torch.tensor([0.5]), online, target, None)
    assert y.item() == pytest.approx(2.0 + 0.5 * (3.0 + 1.0) / 2)
    ended = bdq_target(layout, torch.tensor([2.0]), torch.tensor([0.0]), online, target, None)
    assert ended.item() == 2.0


def test_floor_loss_is_zero_only_below_the_margin():
    layout = PaddedLayout(NVEC)
    valid = padded_valid(layout, torch.tensor([[True, False, False, True, True]]))
    below = layout.gather(torch.tensor([[2.0, 0.9, 0.5, 0.0, 0.0]]), float("-inf"))
    assert floor_loss(below, valid, layout.real, margin=1.0).item() == 0.0
    close = layout.gather(torch.tensor([[2.0, 1.5, 0.5, 0.0, 0.0]]), float("-inf"))
    # one invalid of two is 0.5 inside the margin: mean 0.25 over the one row that has both
    assert floor_loss(close, valid, layout.real, margin=1.0).item() == pytest.approx(0.25)
    close.requires_grad_(True)
    floor_loss(close, valid, layout.real, margin=1.0).backward()
    assert close.grad[0, 0, 1] > 0 and close.grad[0, 0, 0] == 0  # pushes the invalid one only


def test_dueling_mean_over_valid_shifts_values_but_not_choices():
    layout = PaddedLayout(NVEC)
    adv = torch.tensor([[1.0, 2.0, 6.0, 0.0, 1.0]])
    valid = padded_valid(layout, torch.tensor([[True, True, False, True, True]]))
    all_q = q_values(layout, adv, torch.tensor([10.0]), valid, mean_over="all")
    valid_q = q_values(layout, adv, torch.tensor([10.0]), valid, mean_over="valid")
    assert all_q[0, 0, 0].item() == pytest.approx(10 + 1 - 3)
    assert valid_q[0, 0, 0].item() == pytest.approx(10 + 1 - 1.5)
    assert torch.equal(greedy_actions(layout, all_q, None), greedy_actions(layout, valid_q, None))


def test_dueling_max_centres_on_the_best_allowed_advantage():
    layout = PaddedLayout(NVEC)
    adv = torch.tensor([[1.0, 2.0, 6.0, 0.0, 1.0]])
    valid = padded_valid(layout, torch.tensor([[True, True, False, True, True]]))
    v = torch.tensor([10.0])
    all_max = q_values(layout, adv, v, valid, mean_over="all", agg="max")
    valid_max = q_values(layout, adv, v, valid, mean_over="valid", agg="max")
    # over all actions the invalid 6 is the max; over the valid ones the best valid (2) gets V
    assert all_max[0, 0].tolist() == pytest.approx([10 + 1 - 6, 10 + 2 - 6, 10.0])
    assert valid_max[0, 0].tolist() == pytest.approx([10 + 1 - 2, 10.0, 10 + 6 - 2])
    choices = [greedy_actions(layout, q, None) for q in (all_max, valid_max)]
    assert torch.equal(*choices)
    with pytest.raises(ConfigError, match="dqn_dueling_agg must be one of mean, max"):
        tiny(dqn_dueling_agg="median")


def test_epsilon_greedy_explores_only_valid_actions_when_masked():
    layout = PaddedLayout(NVEC)
    q = layout.gather(torch.tensor([[0.0, 0.0, 9.0, 0.0, 0.0]]).repeat(500, 1), float("-inf"))
    valid = padded_valid(layout, torch.tensor([[True, True, False, True, True]]).repeat(500, 1))
    torch.manual_seed(0)
    masked = epsilon_greedy(layout, q, valid, 1.0)
    unmasked = epsilon_greedy(layout, q, None, 1.0)
    assert set(masked[:, 0].tolist()) == {0, 1}
    assert set(unmasked[:, 0].tolist()) == {0, 1, 2}
    assert (epsilon_greedy(layout, q, None, 0.0)[:, 0] == 2).all()


def test_mr_evaluation_plays_the_unmasked_q_function(tmp_path):
    trainer = DQNTrainer(tiny("dqn-mask", dqn_eps_end=0.0), tmp_path / "run")
    obs, _ = trainer.env.reset()
    mask = torch.as_tensor(trainer.env.action_masks())
    invalid = int(torch.nonzero(~mask[0])[0])
    with torch.no_grad():
        trainer.model.advantage.bias[invalid] += HUGE
    greedy = trainer.act(trainer.env, obs, mask_removed=True, deterministic=True)
    sampled = trainer.act(trainer.env, obs, mask_removed=True, deterministic=False)
    masked = trainer.act(trainer.env, obs, mask_removed=False, deterministic=True)
    assert greedy[0, 0].item() == invalid == sampled[0, 0].item()  # ε_end 0: the argmax
    assert masked[0, 0].item() != invalid
    # sampled at the final ε: ε 1 explores every action of a component, valid or not
    trainer.cfg = dataclasses.replace(trainer.cfg, dqn_eps_end=1.0)
    many = np.repeat(obs, 300, axis=0)
    env = type("Masks", (), {"action_masks": lambda self: mask.repeat(300, 1).numpy()})()
    picks = trainer.act(env, many, mask_removed=True, deterministic=False)[:, 0]
    assert not mask[0, picks].all()


def test_a_value_based_mr_evaluation_leaves_the_normaliser_alone(tmp_path):
    """Unlike the study's PPO, whose evaluation observes (its protocol), a
    value-based run's training must not depend on how it plays without its mask."""
    trainer = DQNTrainer(tiny("dqn-mask", mr_num_envs=2), tmp_path / "run")
    assert trainer.normalizer is not None
    before = (trainer.normalizer.count, trainer.normalizer.mean.copy())
    episodes = trainer.evaluate(trainer.mr_env, 400, mask_removed=True)
    assert episodes  # it played whole games
    assert trainer.normalizer.count == before[0]
    assert np.array_equal(trainer.normalizer.mean, before[1])


def small_replay(folder, **kw) -> ReplayBuffer:
    base = dict(capacity=8, slack=2, num_envs=1, obs_shape=(1,), obs_dtype=np.float32)
    return ReplayBuffer(folder, **{**base, **kw})


def test_replay_n_step_returns_stop_at_an_episode_end(tmp_path):
    buf = small_replay(tmp_path / "replay", mask_width=3, num_components=1)
    buf.create()
    for t in range(6):  # rewards 1..6; the episode ends with transition 2
        mask = np.array([[t % 2 == 0, True, False]])
        buf.add(np.array([[t]], np.float32), mask, np.array([[t % 3]]), np.array([t + 1.0]),
                np.array([t == 2]))  # fmt: skip
    np.random.seed(0)
    s = buf.sample(200, n_step=2, gamma=0.5)
    rows = zip(s["obs"][:, 0], s["returns"], s["discount"], s["next_obs"][:, 0], strict=True)
    for o, r, d, nxt in rows:
        t = int(o)
        assert t <= 3  # transition j needs j + 2 stored
        if t == 2:  # its episode ends at once
            assert (r, d) == (3.0, 0.0)
        elif t == 1:  # 2 + 0.5 * 3, then the end
            assert (r, d) == (3.5, 0.0)
        else:
            assert r == pytest.approx((t + 1) + 0.5 * (t + 2)) and d == 0.25 and nxt == t + 2
    assert np.array_equal(s["mask"][:, 0], s["obs"][:, 0] % 2 == 0)
    for t in range(6, 14):  # wraps: the window is the last 8 of 14
        buf.add(np.array([[t]], np.float32), np.ones((1, 3), bool), np.zeros((1, 1)),
                np.zeros(1), np.zeros(1, bool))  # fmt: skip
    assert buf.sample(300, 1, 0.9)["obs"].min() == 14 - 8


def test_the_replay_buffer_keeps_each_sources_row(tmp_path):
    """Masked per chosen source (mask_mode "full"), each state's legal actions per source."""
    buf = small_replay(tmp_path / "r", num_envs=2, mask_width=5, num_components=2, unit_rows=(2, 3))
    buf.create()
    rng = np.random.default_rng(0)
    rows = rng.random((6, 2, 2, 3)) < 0.5
    for t in range(6):
        buf.add(
            np.zeros((2, 1)),
            np.ones((2, 5), bool),
            np.zeros((2, 2)),
            np.zeros(2),
            np.zeros(2, bool),
            unit_rows=rows[t],
        )
    # transition j (step j // 2, game j % 2) is in slot j % 10: 10 and 11 overwrote 0 and 1
    transitions = np.array([3, 5, 10, 11])
    sources = np.array([1, 0, 1, 0])
    want = np.stack([rows[j // 2, j % 2, s] for j, s in zip(transitions, sources, strict=True)])
    assert np.array_equal(buf.unit_rows(transitions % buf.slots, sources), want)
    sample = buf.sample(4, 1, 0.9)
    assert np.array_equal(sample["next_slot"], (sample["slot"] + 2) % buf.slots)


def test_value_based_config_is_checked():
    with pytest.raises(ConfigError, match="update_epochs = 4 is a PPO setting"):
        tiny(update_epochs=4)
    with pytest.raises(ConfigError, match="dqn_n_step = 3 is a value-based"):
        preset_config("paper", algo="on-piam", dqn_n_step=3)
    with pytest.raises(ConfigError, match="dqn_dueling_mean 'valid' needs the mask"):
        tiny("dqn-none", dqn_dueling_mean="valid")
    with pytest.raises(ConfigError, match="dqn_tau must be"):
        tiny(dqn_tau=0.0)
    with pytest.raises(ConfigError, match="arch 'shared' is PPO's"):
        tiny(arch="shared")
    # a preset serves both families: its PPO fields do not reach a value-based run
    fast = preset_config("fast", algo="dqn-mask")
    assert fast.num_envs == 16 and fast.update_epochs == preset_config("paper").update_epochs
    assert preset_config("fast", algo="on-piam").update_epochs == 4


def test_validity_loss_learns_the_mask_and_counts_an_empty_row_valid():
    layout = PaddedLayout(NVEC)
    mask = padded_valid(layout, torch.tensor([[True, False, True, False, False]]))  # 1: none valid
    right = torch.tensor([[9.0, -9.0, 9.0, 9.0, 9.0]])  # the empty row read as all-valid
    wrong = -right
    loss_right, err_right = validity_loss(layout, right, mask)
    loss_wrong, err_wrong = validity_loss(layout, wrong, mask)
    assert err_right.item() == 0.0 and err_wrong.item() == 1.0
    assert loss_right.item() < 1e-3 < loss_wrong.item()
    half = torch.tensor([[9.0, -9.0, 9.0, -9.0, -9.0]])  # the empty row read as all-invalid
    assert validity_loss(layout, half, mask)[1].item() == pytest.approx(2 / 5)


def test_dqn_mask_elim_trains_its_q_values_as_dqn_mask_does(tmp_path):
    """The elimination network shares nothing with the Q-network and draws its initialisation
    from a forked RNG, and the MR evaluations (which play differently) do not move the
    normaliser: the Q-network's weights after training equal dqn-mask's bit for bit, while the
    elimination network has learned (its loss logged, falling)."""
    kw = dict(total_steps=3 * 32, mr_interval=1, mr_steps=64, mr_num_envs=2)
    # one after the other: a trainer seeds torch's global RNG when it is made
    mask_run = DQNTrainer(tiny("dqn-mask", **kw), tmp_path / "mask")
    mask_run.run()
    elim_run = DQNTrainer(tiny("dqn-mask-elim", **kw), tmp_path / "elim")
    elim_run.run()
    q_mask, q_elim = mask_run.model.state_dict(), elim_run.model.state_dict()
    assert set(q_elim) - set(q_mask) and all(
        k.startswith("validity.") for k in set(q_elim) - set(q_mask)
    )
    for k, v in q_mask.items():
        assert torch.equal(v, q_elim[k]), k
    from iamx.runlog import read_run_log

    updates = read_run_log(tmp_path / "elim" / "run.mcap").updates
    learned = [u["validity_loss"] for u in updates if u.get("validity_loss")]
    assert learned and learned[-1] < learned[0]
    assert "validity_loss" not in read_run_log(tmp_path / "mask" / "run.mcap").updates[-1]


def test_dqn_mask_elim_plays_unmasked_over_its_predicted_valid_actions(tmp_path):
    """With the mask removed, an action the elimination network rules out is not played even
    with a huge Q-value; a component it rules out entirely falls back to all actions."""
    trainer = DQNTrainer(tiny("dqn-mask-elim", dqn_eps_end=0.0), tmp_path / "run")
    obs, _ = trainer.env.reset()
    mask = torch.as_tensor(trainer.env.action_masks())
    invalid = int(torch.nonzero(~mask[0])[0])
    head = trainer.model.validity[-1]
    with torch.no_grad():
        trainer.model.advantage.bias[invalid] += HUGE
        head.weight.zero_()
        head.bias.copy_(torch.where(mask[0], 5.0, -5.0))  # it predicts the true mask
    greedy = trainer.act(trainer.env, obs, mask_removed=True, deterministic=True)
    assert greedy[0, 0].item() != invalid and mask[0, greedy[0, 0]].item()
    with torch.no_grad():
        head.bias.fill_(-5.0)  # everything predicted invalid: the plain unmasked argmax
    assert trainer.act(trainer.env, obs, mask_removed=True, deterministic=True)[0, 0] == invalid


@pytest.mark.parametrize("algo", ["dqn-mask-floor", "dqn-mask-elim", "dqn-penalty-0.1"])
def test_a_run_writes_the_run_folder_and_drops_its_buffer(tmp_path, algo):
    run = tmp_path / "run"
    result = DQNTrainer(tiny(algo, mr_steps=400, mr_num_envs=2), run).run()
    assert result["status"] == "done" and result["global_step"] == 64
    assert {p.name for p in run.iterdir()} >= {"run.mcap", "policy.pt", "done.json"}
    assert not (run / "replay").exists()
    from iamx.runlog import read_run_log

    log = read_run_log(run / "run.mcap")
    assert [u["update"] for u in log.updates] == [1, 2]
    assert log.updates[-1]["grad_steps"] > 0 and log.updates[-1]["value_loss"] > 0
    assert bool(log.mr_episodes) == get_dqn_variant(algo).mr_eval


class _Killed(Exception):
    """Stands for a SIGKILL: the process stops mid-update, its mapped pages already written
    (the page cache keeps them after a real kill too), nothing saved."""


def _policy_and_updates(run):
    from iamx.learn.checkpoint import load_checkpoint
    from iamx.runlog import read_run_log

    updates = [
        {k: v for k, v in u.items() if not k.endswith("_s") and k != "sps"}  # timings vary
        for u in read_run_log(run / "run.mcap").updates
    ]
    return load_checkpoint(run / "policy.pt")["model"], updates


@pytest.mark.parametrize(
    ("algo", "mask_mode"),
    [("dqn-mask-floor", "paper"), ("dqn-mask-elim", "paper"), ("dqn-mask-floor", "full")],
)
def test_a_killed_run_resumes_bit_identical_with_its_buffer(tmp_path, monkeypatch, algo, mask_mode):
    """Killed in the middle of its 4th update, two updates after its last checkpoint, with
    transitions of the lost updates already in the replay files: resumed, the run ends with the
    same weights and the same log as one never interrupted (masked per chosen source too, its
    rows per source in the buffer)."""
    cfg = tiny(
        algo,
        total_steps=4 * 32,
        checkpoint_interval=2,
        dqn_n_step=2,
        mr_eval=False,
        mask_mode=mask_mode,
    )
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    DQNTrainer(cfg, whole).run()

    steps = {"n": 0}
    real_step = DQNTrainer._gradient_step

    def dies(self, timers, **kw):
        steps["n"] += 1
        if self.update == 3 and steps["n"] % 5 == 0:  # mid-way through update 4
            raise _Killed
        return real_step(self, timers, **kw)

    monkeypatch.setattr(DQNTrainer, "_gradient_step", dies)
    with pytest.raises(_Killed):
        DQNTrainer(cfg, cut).run()
    assert (cut / "replay" / "obs.npy").exists()  # the buffer lives in the run folder
    monkeypatch.setattr(DQNTrainer, "_gradient_step", real_step)
    result = DQNTrainer(cfg, cut).run()
    assert result["status"] == "done" and result["resumed_from"] == 2 * 32

    (w_model, w_updates), (c_model, c_updates) = (
        _policy_and_updates(whole),
        _policy_and_updates(cut),
    )
    assert w_updates == c_updates
    assert w_model.keys() == c_model.keys()
    assert all(torch.equal(w_model[k], c_model[k]) for k in w_model)
