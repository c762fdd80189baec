"""Numerical check of Theorem 1 of the study, with autograd.

For a valid action a, with A_inv(s) the invalid actions and I(s) = Σ_{valid} π_θ(a|s),

    ∇ log π^ϖ_θ(a|s) = ∇ log π_θ(a|s) + (1/I(s)) Σ_{a' ∈ A_inv(s)} ∇ π_θ(a'|s),

so the masked policy gradient g_mask = ∇ Σ_t Â_t log π^ϖ(a_t|s_t) differs from the naive one
g_naive = ∇ Σ_t Â_t log π(a_t|s_t) by  ∇ Σ_t Â_t/I(s_t) · Σ_{inv} π_θ(a'|s_t)  with I(s_t) held
constant. The policy factorises over the action components, so the identity holds per component
and the residual is the sum over components of the per-component term.

:func:`verify_gradients` builds a random policy network for each map (float64), random
observations, masks (every component row with at least one valid and one invalid entry) and
advantages, samples valid actions from the masked policy, and compares g_mask with
g_naive + residual over every parameter of the network. g_mask is taken through
:class:`~iamx.learn.distributions.MaskedMultiCategorical`; g_naive and the residual straight from
the softmax, so the check also cross-checks the masked distribution.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from iamx.learn.distributions import MaskedMultiCategorical, MaskForm
from iamx.learn.networks import Arch, make_networks
from iamx.learn.spaces import OBS_PLANES, STUDY_MAPS, action_nvec, parse_hw

__all__ = [
    "GradientCheckResult",
    "format_results",
    "random_masks",
    "run_verify_gradients",
    "verify_gradients",
]


@dataclass(frozen=True)
class GradientCheckResult:
    """Outcome of the Theorem 1 check on one map."""

    map_name: str
    """Map as given ("10x10" or "HxW")."""
    num_params: int
    """Number of policy-network parameters the gradients cover."""
    batch_size: int
    """Number of (s, a, Â) samples."""
    max_abs_grad: float
    """max |g_mask|: the scale the relative difference is measured against."""
    max_abs_correction: float
    """max |g_mask − g_naive|: how much masking changes the gradient (non-trivial check)."""
    max_abs_diff: float
    """max |g_mask − (g_naive + residual)| (residual omitted: max |g_mask − g_naive|)."""
    max_rel_diff: float
    """max_abs_diff / max_abs_grad."""
    tol: float
    """Relative tolerance."""
    passed: bool
    """max_rel_diff ≤ tol."""


def random_masks(batch_size: int, nvec: Sequence[int], generator: torch.Generator) -> Tensor:
    """(B, sum(nvec)) bool masks, each component row with ≥ 1 valid and (if n_k ≥ 2) ≥ 1 invalid."""
    parts = []
    rows = torch.arange(batch_size)
    for n in nvec:
        m = torch.rand(batch_size, n, generator=generator) < 0.5
        valid = torch.randint(n, (batch_size,), generator=generator)
        m[rows, valid] = True
        if n >= 2:
            # A different entry (offset 1..n-1 from the valid one) is made invalid.
            offset = torch.randint(1, n, (batch_size,), generator=generator)
            m[rows, (valid + offset) % n] = False
        parts.append(m)
    return torch.cat(parts, dim=1)


def _flat_grad(output: Tensor, params: list[torch.nn.Parameter]) -> Tensor:
    grads = torch.autograd.grad(output, params, retain_graph=True, allow_unused=True)
    return torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1)
            for g, p in zip(grads, params, strict=True)
        ]
    )


def _check_map(
    map_name: str,
    *,
    seed: int,
    tol: float,
    batch_size: int,
    form: MaskForm,
    include_residual: bool,
    arch: Arch,
) -> GradientCheckResult:
    hw = parse_hw(map_name)
    nvec = action_nvec(hw)
    gen = torch.Generator().manual_seed(seed)
    # Seed the weight initialisation without disturbing the caller's global RNG state.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        nets = make_networks(hw, arch).double()
    params = nets.parameter_groups()["policy"]
    obs = torch.randn(batch_size, OBS_PLANES, *hw, dtype=torch.float64, generator=gen)
    mask = random_masks(batch_size, nvec, gen)
    adv = torch.randn(batch_size, dtype=torch.float64, generator=gen)

    logits = nets.logits(obs)
    masked = MaskedMultiCategorical(logits, nvec, mask, form=form)
    actions = masked.sample(gen)
    assert bool(masked.is_valid(actions).all()), "masked sampling returned an invalid action"

    g_mask = _flat_grad((adv * masked.log_prob_joint(actions)).sum(), params)

    naive_logp = torch.zeros(batch_size, dtype=torch.float64)
    residual = torch.zeros(batch_size, dtype=torch.float64)
    for k, (lk, mk) in enumerate(
        zip(torch.split(logits, nvec, dim=1), torch.split(mask, nvec, dim=1), strict=True)
    ):
        naive_logp = (
            naive_logp + torch.log_softmax(lk, dim=1)[torch.arange(batch_size), actions[:, k]]
        )
        p = torch.softmax(lk, dim=1)
        valid_mass = (p * mk).sum(dim=1).detach()  # I(s): a constant factor in the identity
        residual = residual + (p * ~mk).sum(dim=1) / valid_mass
    g_naive = _flat_grad((adv * naive_logp).sum(), params)
    g_residual = _flat_grad((adv * residual).sum(), params)

    predicted = g_naive + g_residual if include_residual else g_naive
    max_abs_grad = float(g_mask.abs().max())
    max_abs_diff = float((g_mask - predicted).abs().max())
    max_rel = max_abs_diff / max_abs_grad if max_abs_grad > 0 else float("inf")
    return GradientCheckResult(
        map_name=map_name,
        num_params=int(g_mask.numel()),
        batch_size=batch_size,
        max_abs_grad=max_abs_grad,
        max_abs_correction=float((g_mask - g_naive).abs().max()),
        max_abs_diff=max_abs_diff,
        max_rel_diff=max_rel,
        tol=tol,
        passed=max_rel <= tol,
    )


def verify_gradients(
    maps: Sequence[str | tuple[int, int]] = tuple(STUDY_MAPS),
    seed: int = 1,
    tol: float = 1e-9,
    *,
    batch_size: int = 16,
    form: MaskForm | str = MaskForm.LOGIT,
    include_residual: bool = True,
    arch: Arch | str = Arch.PAPER_MASKED,
) -> list[GradientCheckResult]:
    """Check Theorem 1 on random networks for each map; one result per map, in order.

    Args:
        maps: map names or (H, W) pairs (default: the four study maps).
        seed: seeds the network weights (without touching the global RNG) and the data.
        tol: relative tolerance on max |g_mask − (g_naive + residual)| / max |g_mask|; float64
            keeps the true error near 1e-15.
        form: mask form used for g_mask (all three satisfy the identity to ~1e-38).
        include_residual: False omits the theorem's correction term, which must then fail
            (a check that the check can fail).
    """
    results = []
    for m in maps:
        name = m if isinstance(m, str) else f"{m[0]}x{m[1]}"
        results.append(
            _check_map(
                name,
                seed=seed,
                tol=tol,
                batch_size=batch_size,
                form=MaskForm(form),
                include_residual=include_residual,
                arch=Arch(arch),
            )
        )
    return results


def format_results(results: Sequence[GradientCheckResult]) -> str:
    """A small fixed-width table of :func:`verify_gradients` results."""
    header = (
        f"{'map':>7} {'params':>9} {'max|g_mask|':>12} {'max|g_mask-g_naive|':>20} "
        f"{'max abs diff':>13} {'max rel diff':>13} {'tol':>8}  result"
    )
    lines = [header]
    for r in results:
        lines.append(
            f"{r.map_name:>7} {r.num_params:>9d} {r.max_abs_grad:>12.4e} "
            f"{r.max_abs_correction:>20.4e} {r.max_abs_diff:>13.4e} {r.max_rel_diff:>13.4e} "
            f"{r.tol:>8.1e}  {'pass' if r.passed else 'FAIL'}"
        )
    return "\n".join(lines)


def run_verify_gradients(args: argparse.Namespace) -> int:
    """``iamx verify-gradients`` (its options are the CLI's): print the check's table; exit
    status 0 iff every map passes.

    Raises:
        ValueError: a map that is not HxW, a mask form that does not exist, a tolerance that is
            not positive or a batch size below 1 (the CLI prints it as one line, exit 2).
    """
    maps = args.maps or list(STUDY_MAPS)
    for m in maps:
        parse_hw(m)
    forms = [f.value for f in MaskForm]
    if args.form not in forms:
        raise ValueError(f"--form {args.form!r}: expected one of {', '.join(forms)}")
    if not args.tol > 0:
        raise ValueError(f"--tol {args.tol}: expected a positive relative tolerance, e.g. 1e-9")
    if args.batch_size < 1:
        raise ValueError(f"--batch-size {args.batch_size}: expected at least 1 sample per map")
    results = verify_gradients(
        maps,
        seed=args.seed,
        tol=args.tol,
        batch_size=args.batch_size,
        form=args.form,
        include_residual=not args.omit_residual,
    )
    print(format_results(results))
    ok = all(r.passed for r in results)
    print("all maps pass" if ok else "Theorem 1 check FAILED")
    return 0 if ok else 1
