"""The branching dueling Q-network (BDQ, Tavakoli et al. 2018) on iamx's trunks.

``trunk -> shared features -> V(s)`` and ``-> A_k(s, ·)`` for every action component k, one
advantage head per component (stored as one Linear whose output is the K heads side by side,
in the flat sum(nvec) layout of the masks). The trunk is the one PPO's networks use:

- image observations (μRTS and other images): a study trunk (`iamx.learn.networks.TRUNKS`,
  picked by map size from the masked variants' table, or named by the config's ``trunk``),
  then ``Linear(flat, 128) -> ReLU`` as in the study's heads;
- flat observations: the MLP body (``mlp_layers`` x ``mlp_hidden``, ReLU as DQN usually has).

The network returns the raw heads; `iamx.learn.dqn.targets.q_values` aggregates them into
Q-values, because where the dueling mean is taken (all or valid actions) needs the mask.

dqn-mask-elim's network has a second part, ``validity``: a network of the same trunk with its own
parameters and a logit per action, an action elimination network. It shares nothing with the
Q-network, so learning the mask (binary cross-entropy against the stored masks) never moves the
Q-values; its initialisation draws from a forked RNG, so a dqn-mask-elim run's Q-network trains
exactly as the dqn-mask run of its seed. (A logistic head on the Q-network's features, detached,
was tried first: on Taxi its error grew from 20% to 25% over 60k steps, as those features are
shaped for values, not for validity.)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from iamx.learn.networks import HIDDEN, TRUNKS, Arch, ConvTrunk, select_trunk

__all__ = ["BranchingQNet", "make_qnet"]


class BranchingQNet(nn.Module):
    """Observations (N, ...) float -> (advantages (N, sum(nvec)), state value (N,) or None).

    Without dueling the advantage heads are the Q-values themselves and there is no value.
    `validity` (dqn-mask-elim): the action elimination network, body and logit head, or None.
    """

    def __init__(
        self,
        body: nn.Module,
        features: int,
        nvec: Sequence[int],
        *,
        dueling: bool,
        name: str,
        validity: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.body = body
        self.nvec = tuple(int(n) for n in nvec)
        self.dueling = bool(dueling)
        self.trunk_name = name
        self.advantage = nn.Linear(features, sum(self.nvec))
        self.value = nn.Linear(features, 1) if self.dueling else None
        self.validity = validity

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor | None]:
        h = self.body(obs)
        return self.advantage(h), (self.value(h).reshape(-1) if self.value is not None else None)

    def validity_logits(self, obs: Tensor) -> Tensor:
        """(N, sum(nvec)) logits that each action is valid (the elimination network's)."""
        if self.validity is None:
            raise ValueError("this Q-network has no validity network (only dqn-mask-elim's has)")
        return self.validity(obs)

    def q_parameters(self) -> list[nn.Parameter]:
        """The parameters the TD loss trains: all but the validity head's."""
        return [p for n, p in self.named_parameters() if not n.startswith("validity.")]


def make_qnet(
    obs_kind: str,
    obs_shape: Sequence[int],
    nvec: Sequence[int],
    *,
    dueling: bool,
    arch: str = "paper",
    trunk: str | None = None,
    mlp_hidden: int = 64,
    mlp_layers: int = 2,
    validity: bool = False,
) -> BranchingQNet:
    """The Q-network of an env: obs_kind "image" ((H, W, C) channel-last obs, given to the
    network as (N, C, H, W)) or "flat" ((D,)). `arch` "paper" and "paper-masked" pick the masked
    variants' trunk by map size, "paper-penalty" the penalty variants' (they differ on 16x16).
    `validity` adds dqn-mask-elim's elimination network, of the same trunk."""
    if obs_kind == "image":
        h, w, c = (int(x) for x in obs_shape)
        table = Arch.PAPER_PENALTY if arch == Arch.PAPER_PENALTY.value else Arch.PAPER_MASKED
        name = trunk if trunk is not None else select_trunk((h, w), table)

        def body() -> tuple[nn.Module, int]:
            conv = ConvTrunk(TRUNKS[name], (h, w), in_channels=c)
            return nn.Sequential(conv, nn.Linear(conv.out_features, HIDDEN), nn.ReLU()), HIDDEN

    else:
        if trunk is not None:
            raise ValueError(
                f"trunk {trunk!r} is a convolutional trunk, for image observations; this env "
                "has flat ones (an MLP: mlp_hidden, mlp_layers)"
            )
        name = "-".join(["mlp", *[str(mlp_hidden)] * mlp_layers, "relu"])

        def body() -> tuple[nn.Module, int]:
            layers: list[nn.Module] = []
            width = int(obs_shape[0])
            for _ in range(mlp_layers):
                layers += [nn.Linear(width, mlp_hidden), nn.ReLU()]
                width = mlp_hidden
            return nn.Sequential(*layers), width

    q_body, features = body()
    net = BranchingQNet(q_body, features, nvec, dueling=dueling, name=name)
    if validity:
        # drawn from a forked RNG: the stream after the Q-network is as if it were not there
        with torch.random.fork_rng(devices=[]):
            v_body, width = body()
            net.validity = nn.Sequential(v_body, nn.Linear(width, sum(net.nvec)))
    return net
