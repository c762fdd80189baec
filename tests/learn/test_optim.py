"""The multi-tensor Adam step: the weights of a trained run are the per-tensor step's, bit for
bit, in both learner families, and a resumed run keeps the faster step."""

from __future__ import annotations

import pytest
import torch

from iamx.learn.config import preset_config
from iamx.learn.dqn.trainer import DQNTrainer
from iamx.learn.optim import adam, load_adam_state
from iamx.learn.ppo import Trainer


def per_tensor_adam(params, lr, eps=1e-8):
    """torch's CPU default, which iamx used before iamx.learn.optim."""
    return torch.optim.Adam(params, lr=lr, eps=eps, foreach=False)


def ppo_run(algo: str):
    # two updates of every minibatch's step, the MR evaluation on (it feeds the normaliser)
    return preset_config(
        "paper", algo=algo, map="4x4", seed=1, total_steps=256, num_steps=128,
        num_minibatches=2, update_epochs=2, mr_steps=32, mr_num_envs=2, torch_threads=1,
    )  # fmt: skip


def dqn_run(algo: str):
    return preset_config(
        "paper", algo=algo, map="4x4", seed=1, num_steps=32, total_steps=96,
        dqn_learning_starts=16, dqn_buffer_size=64, dqn_batch_size=8, torch_threads=1,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("family", "module", "algo"),
    [
        (Trainer, "iamx.learn.ppo", "on-piam"),
        (Trainer, "iamx.learn.ppo", "co-iam"),  # two networks, two optimisers
        (DQNTrainer, "iamx.learn.dqn.trainer", "dqn-mask-elim"),  # Q and validity optimisers
    ],
)
def test_a_run_trains_to_the_per_tensor_steps_weights(tmp_path, monkeypatch, family, module, algo):
    config = ppo_run(algo) if family is Trainer else dqn_run(algo)
    fast = family(config, tmp_path / "multi-tensor")
    assert all(g["foreach"] for o in fast.optimizers.values() for g in o.param_groups)
    fast.run()
    monkeypatch.setattr(f"{module}.adam", per_tensor_adam)
    slow = family(config, tmp_path / "per-tensor")
    assert not any(g["foreach"] for o in slow.optimizers.values() for g in o.param_groups)
    slow.run()
    fast_w, slow_w = fast.model.state_dict(), slow.model.state_dict()
    assert fast_w.keys() == slow_w.keys()
    moved = [k for k in fast_w if not torch.equal(fast_w[k], slow_w[k])]
    assert moved == []
    # and training moved them: the comparison is of learnt weights, not of the initial ones
    fresh = family(config, tmp_path / "untrained").model.state_dict()
    assert any(not torch.equal(fresh[k], fast_w[k]) for k in fast_w)


def test_a_resumed_optimiser_keeps_the_multi_tensor_step():
    w = torch.nn.Parameter(torch.ones(3))
    old = per_tensor_adam([w], lr=0.1)
    w.grad = torch.ones(3)
    old.step()
    new = adam([torch.nn.Parameter(torch.ones(3))], lr=0.1)
    load_adam_state(new, old.state_dict())
    assert new.param_groups[0]["foreach"] is True
    assert new.param_groups[0]["lr"] == 0.1 and new.state_dict()["state"][0]["step"] == 1
