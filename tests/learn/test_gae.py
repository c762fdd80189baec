"""GAE against a plain per-environment Python loop."""

import pytest
import torch

from iamx.learn.gae import compute_gae


def reference_gae(rewards, values, dones, last_value, gamma, lam):
    """Obviously-correct scalar loop, one environment at a time (the study's recursion)."""
    T, N = len(rewards), len(rewards[0])
    adv = [[0.0] * N for _ in range(T)]
    for i in range(N):
        next_adv = 0.0
        for t in reversed(range(T)):
            next_value = last_value[i] if t == T - 1 else values[t + 1][i]
            nonterminal = 0.0 if dones[t][i] else 1.0
            delta = rewards[t][i] + gamma * next_value * nonterminal - values[t][i]
            next_adv = delta + gamma * lam * nonterminal * next_adv
            adv[t][i] = next_adv
    return adv


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gae_matches_python_loop(dtype):
    g = torch.Generator().manual_seed(0)
    T, N = 23, 4
    rewards = (torch.rand(T, N, generator=g) < 0.3).to(dtype)
    values = torch.randn(T, N, generator=g, dtype=dtype)
    dones = torch.rand(T, N, generator=g) < 0.15
    dones[-1, 0], dones[-1, 1] = True, False  # one env ends exactly at the cut, one is cut
    last_value = torch.randn(N, generator=g, dtype=dtype)
    out = compute_gae(rewards, values, dones, last_value, gamma=0.99, gae_lambda=0.97)
    expected = reference_gae(
        rewards.tolist(), values.tolist(), dones.tolist(), last_value.tolist(), 0.99, 0.97
    )
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(
        out.advantages, torch.tensor(expected, dtype=dtype), rtol=tol, atol=tol
    )
    torch.testing.assert_close(out.returns, out.advantages + values)
    assert out.advantages.dtype == dtype


def test_bootstrap_only_at_a_rollout_cut():
    # One step, reward 1, V = 0.5, last value 2: cut -> 1 + 0.9·2 − 0.5; done -> 1 − 0.5.
    rewards, values = torch.tensor([[1.0, 1.0]]), torch.tensor([[0.5, 0.5]])
    dones = torch.tensor([[False, True]])
    out = compute_gae(rewards, values, dones, torch.tensor([2.0, 2.0]), gamma=0.9, gae_lambda=0.5)
    assert out.advantages[0].tolist() == pytest.approx([1 + 0.9 * 2 - 0.5, 1 - 0.5])
    assert out.returns[0].tolist() == pytest.approx([1 + 0.9 * 2, 1.0])


def test_done_stops_the_advantage_from_flowing_back():
    # Two steps; episode ends after step 0: step 0 must not see step 1's reward.
    rewards = torch.tensor([[0.0], [5.0]])
    values = torch.zeros(2, 1)
    dones = torch.tensor([[True], [False]])
    out = compute_gae(rewards, values, dones, torch.zeros(1), gamma=0.99, gae_lambda=0.97)
    assert out.advantages[:, 0].tolist() == pytest.approx([0.0, 5.0])


def test_lambda_one_gives_discounted_returns_minus_values():
    rewards = torch.tensor([[1.0], [2.0], [3.0]], dtype=torch.float64)
    values = torch.tensor([[0.1], [0.2], [0.3]], dtype=torch.float64)
    dones = torch.zeros(3, 1, dtype=torch.bool)
    out = compute_gae(rewards, values, dones, torch.tensor([4.0], dtype=torch.float64), 0.5, 1.0)
    g = 0.5
    expected_returns = [1 + g * 2 + g**2 * 3 + g**3 * 4, 2 + g * 3 + g**2 * 4, 3 + g * 4]
    assert out.returns[:, 0].tolist() == pytest.approx(expected_returns, rel=1e-12)


def test_shape_errors():
    r = torch.zeros(5, 3)
    with pytest.raises(ValueError, match=r"expected values of shape \(5, 3\)"):
        compute_gae(r, torch.zeros(5, 2), torch.zeros(5, 3), torch.zeros(3), 0.99, 0.97)
    with pytest.raises(ValueError, match=r"last_value \(N,\) = \(3,\)"):
        compute_gae(r, r, r, torch.zeros(1, 3), 0.99, 0.97)
