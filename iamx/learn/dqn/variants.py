"""The value-based variants as data: THE place where dqn-mask, dqn-mask-select, dqn-mask-floor,
dqn-mask-elim, dqn-penalty-R and dqn-none differ. One value-based loop
(`iamx.learn.dqn.trainer`) reads a :class:`DQNVariant`; nothing else branches on the name.

Every variant is Double DQN with action branching (BDQ): one Q-value per action of each
component k, Q_k(s, a_k), and one target shared by the components,
``y = R_n + γ^n · mean_k Q_k^target(s', argmax_a Q_k^online(s', a))``.
The mask can act in three places, the loss can add one term, and the mask-removed greedy
choice is over all actions or over those a learned head predicts valid:

===============  =========  =========  ==================  ============  =======  ==========
variant          behaviour  greedy     target's next       loss adds     penalty  MR greedy
                 (ε-greedy) choice     action (argmax                    R        over
                                       over)
===============  =========  =========  ==================  ============  =======  ==========
dqn-mask         masked     masked     valid actions       –             0        all
dqn-mask-select  masked     masked     all actions         –             0        all
dqn-mask-floor   masked     masked     valid actions       floor term    0        all
dqn-mask-elim    masked     masked     valid actions       mask's BCE    0        predicted
                                                           (own head)             valid
dqn-penalty-R    unmasked   unmasked   all actions         –             R        (no MR)
dqn-none         unmasked   unmasked   all actions         –             0        (no MR)
===============  =========  =========  ==================  ============  =======  ==========

- **behaviour**: masked ε-greedy explores uniformly over each component's valid actions and
  exploits by the masked argmax; unmasked ε-greedy over all actions.
- **greedy choice**: the argmax a masked evaluation plays (`iamx eval` without
  ``--mask-removed``). With the mask removed every variant plays its unmasked argmax (greedy)
  or unmasked ε-greedy at the final ε (sampled); dqn-mask-elim both over the actions its
  validity head predicts valid.
- **target**: dqn-mask never bootstraps from an invalid action's Q-value, so those values are
  never trained (they stay where initialisation left them: the value-based analogue of
  on-policy masking); dqn-mask-select maximises over all actions, a common slip, so an
  untrained invalid Q-value can leak into every target.
- **floor term** (dqn-mask-floor, `iamx.learn.dqn.targets.floor_loss`): for each state and
  component with both valid and invalid actions, the mean over its invalid actions of
  ``relu(Q_k(s, a) − max_{valid b} Q_k(s, b) + margin)`` (the max held fixed: the term only
  pushes invalid values down), averaged over those rows and scaled by ``dqn_floor_coef``. It is
  zero exactly when every invalid action sits at least ``dqn_margin`` below the best valid one,
  so that the unmasked greedy policy plays valid actions (action elimination in the spirit of
  Zahavy et al. 2018, "Learn What Not to Learn"). Measured on Taxi: it trains the shared
  outputs of pick-up and drop-off down in the 484 of 500 states where each is invalid, and
  the network then values them as low in the 16 where they are valid, so the rewarding moves
  are never chosen greedily and the delivery reward is not learned (results/FINDINGS.md,
  "Value-based masking").
- **mask's BCE** (dqn-mask-elim, `iamx.learn.dqn.targets.validity_loss`): an action
  elimination network, the Q-network's trunk with parameters of its own and a logit per action
  (`iamx.learn.dqn.qnet`), learns the mask itself by binary cross-entropy against the stored
  masks (an empty row counted all-valid), with an Adam of its own at the run's learning rate.
  The Q-values train exactly as dqn-mask's; with the mask removed the agent plays its argmax
  over the actions that network predicts valid (logit > 0; a row predicted all-invalid: all
  actions), so it carries its own eliminator instead of reshaping Q.
- **penalty R**: the training reward is reduced by R per invalid action (μRTS: null + busy +
  owner), as for PPO's penalty-R; logged returns are before the penalty.

An empty mask row (a component with no valid action, e.g. μRTS's attack target when no enemy is
in sight) is treated as all-valid in every masked place, as the study's mask form gives back the
unmasked distribution there.

This module imports nothing heavy (no torch): the config checks names with it.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, replace

__all__ = [
    "DQN_MASK",
    "DQN_MASK_ELIM",
    "DQN_MASK_FLOOR",
    "DQN_MASK_SELECT",
    "DQN_NONE",
    "DQN_VARIANT_NAMES",
    "DQNVariant",
    "UnknownDQNVariantError",
    "dqn_penalty_variant",
    "get_dqn_variant",
    "is_dqn_name",
]

PREFIX = "dqn-"


@dataclass(frozen=True)
class DQNVariant:
    """One row of the value-based variant table (module docstring)."""

    name: str
    """Canonical name: "dqn-mask", "dqn-mask-select", "dqn-mask-floor", "dqn-mask-elim",
    "dqn-penalty-<R>", "dqn-none"."""
    behaviour_masked: bool
    """ε-greedy during training over valid actions only (True) or over all actions."""
    greedy_masked: bool
    """The greedy choice of a masked evaluation takes the argmax over valid actions only."""
    target_masked: bool
    """The target's next action is the argmax over the valid actions of s' (True) or all."""
    floor: bool
    """The loss adds the floor term that pushes invalid Q-values below the valid ones."""
    penalty: float
    """R: the training reward gets −R per invalid action of each step; 0 for none."""
    mr_eval: bool
    """Whether the masking-removed evaluation after each interval applies (masked variants)."""
    summary: str = ""
    """One line for help texts and reports."""
    learns_mask: bool = False
    """A validity head learns the mask; the mask-removed choice is over its predicted valid
    actions (dqn-mask-elim)."""

    def __post_init__(self) -> None:
        if not math.isfinite(self.penalty) or self.penalty < 0:
            raise ValueError(f"expected a finite penalty R ≥ 0, actual {self.penalty!r}")
        if (self.target_masked or self.floor or self.learns_mask) and not self.behaviour_masked:
            # the target's, the floor's and the validity head's masks are those the masked
            # rollout stored
            raise ValueError(
                f"variant {self.name!r}: a masked target, floor or validity head needs the mask"
            )

    @property
    def family(self) -> str:
        return "dqn"

    @property
    def uses_mask(self) -> bool:
        """Whether the replay buffer stores each state's mask (the target or the floor reads
        it) and the behaviour reads the env's."""
        return self.behaviour_masked or self.greedy_masked or self.target_masked or self.floor

    @property
    def sample_masked(self) -> bool:
        """The name the evaluation shares with PPO's variants: does the trained policy play
        masked? (penalty and none have one, unmasked, policy.)"""
        return self.behaviour_masked


DQN_MASK = DQNVariant(
    name="dqn-mask",
    behaviour_masked=True,
    greedy_masked=True,
    target_masked=True,
    floor=False,
    penalty=0.0,
    mr_eval=True,
    summary="masked ε-greedy and a masked target: invalid Q-values are never trained",
)

DQN_MASK_SELECT = DQNVariant(
    name="dqn-mask-select",
    behaviour_masked=True,
    greedy_masked=True,
    target_masked=False,
    floor=False,
    penalty=0.0,
    mr_eval=True,
    summary="masked ε-greedy, but the target maximises over all actions",
)

# the two are dqn-mask and one thing more, as their rows of the table say
DQN_MASK_FLOOR = replace(
    DQN_MASK,
    name="dqn-mask-floor",
    floor=True,
    summary="dqn-mask plus a margin loss pushing invalid Q-values below the valid ones",
)

DQN_MASK_ELIM = replace(
    DQN_MASK,
    name="dqn-mask-elim",
    learns_mask=True,
    summary="dqn-mask plus a head that learns the mask; unmasked it plays the predicted valid",
)

DQN_NONE = DQNVariant(
    name="dqn-none",
    behaviour_masked=False,
    greedy_masked=False,
    target_masked=False,
    floor=False,
    penalty=0.0,
    mr_eval=False,
    summary="plain Double DQN: no mask, no penalty",
)


def dqn_penalty_variant(r: float) -> DQNVariant:
    """``dqn-penalty-R``: unmasked Double DQN with reward −R per invalid action."""
    return DQNVariant(
        name=f"dqn-penalty-{float(r):g}",
        behaviour_masked=False,
        greedy_masked=False,
        target_masked=False,
        floor=False,
        penalty=float(r),
        mr_eval=False,
        summary=f"no mask; reward −{float(r):g} per invalid action",
    )


_FIXED = {v.name: v for v in (DQN_MASK, DQN_MASK_SELECT, DQN_MASK_FLOOR, DQN_MASK_ELIM, DQN_NONE)}

#: Names :func:`get_dqn_variant` accepts; ``dqn-penalty-<R>`` takes any finite R ≥ 0.
DQN_VARIANT_NAMES: tuple[str, ...] = (
    "dqn-mask",
    "dqn-mask-select",
    "dqn-mask-floor",
    "dqn-mask-elim",
    "dqn-penalty-<R>",
    "dqn-none",
)


class UnknownDQNVariantError(ValueError):
    """A ``dqn-`` name that is not one of :data:`DQN_VARIANT_NAMES`."""

    def __init__(self, name: str, reason: str = "") -> None:
        candidates = [*_FIXED, "dqn-penalty-0.01", "dqn-penalty-0.1"]
        close = difflib.get_close_matches(name.strip().lower(), candidates, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        why = f" ({reason})" if reason else ""
        super().__init__(
            f"expected a value-based variant name in {list(DQN_VARIANT_NAMES)} (dqn-penalty-<R> "
            f"with R ≥ 0, e.g. dqn-penalty-0.01), actual {name!r}{why}{hint}"
        )


def is_dqn_name(name: str) -> bool:
    """Whether `name` belongs to the value-based family (valid or not)."""
    return isinstance(name, str) and name.strip().lower().startswith(PREFIX)


def get_dqn_variant(name: str) -> DQNVariant:
    """Variant by name (module docstring); raises UnknownDQNVariantError otherwise."""
    if name in _FIXED:
        return _FIXED[name]
    if name.startswith("dqn-penalty-"):
        text = name[len("dqn-penalty-") :]
        try:
            r = float(text)
        except ValueError:
            raise UnknownDQNVariantError(name, f"{text!r} is not a number") from None
        if not math.isfinite(r) or r < 0 or text.strip() != text:
            raise UnknownDQNVariantError(name, "R must be a finite number ≥ 0")
        return dqn_penalty_variant(r)
    raise UnknownDQNVariantError(name)
