"""Learning primitives of iamx: everything a PPO run needs below the training loop.

Modules, each importing only from the ones above it in this list:

- ``spaces``: the array layout of the mining task (nvec, observation planes, study maps).
- ``distributions``: the masked factorised categorical (logit / action / paper action masking,
  explicit handling of all-False mask rows).
- ``networks``: the study's policy and value networks per map (with its 16x16 quirk).
- ``variants``: on-piam / off-piam / co-iam / penalty-r / none as data, and the ratio and entropy
  each variant uses (the one place a reader finds how the variants differ).
- ``losses``: the clipped PPO policy loss (per-component or joint) and clipped value loss.
- ``gae``, ``normalizer``: advantage estimation and running observation normalisation.
- ``theorem``: numerical check of the study's Theorem 1 (``iamx verify-gradients``).
"""

from iamx.learn.distributions import (
    EmptyMaskRowError,
    EmptyRowPolicy,
    MaskedMultiCategorical,
    MaskError,
    MaskForm,
)
from iamx.learn.gae import GAEResult, compute_gae
from iamx.learn.networks import ActorCritic, Arch, make_networks
from iamx.learn.normalizer import ObsNormalizer
from iamx.learn.spaces import STUDY_MAPS, action_nvec
from iamx.learn.variants import (
    PolicyKind,
    RatioMode,
    Variant,
    get_variant,
    policy_terms,
    sample_actions,
)

__all__ = [
    "STUDY_MAPS",
    "ActorCritic",
    "Arch",
    "EmptyMaskRowError",
    "EmptyRowPolicy",
    "GAEResult",
    "MaskError",
    "MaskForm",
    "MaskedMultiCategorical",
    "ObsNormalizer",
    "PolicyKind",
    "RatioMode",
    "Variant",
    "action_nvec",
    "compute_gae",
    "get_variant",
    "make_networks",
    "policy_terms",
    "sample_actions",
]
