"""Every algorithm name iamx trains, and the learner family each belongs to.

Two families share the run folder, the log channels and the evaluation: ``ppo`` (the study's
variants, `iamx.learn.variants`) and ``dqn`` (value-based, `iamx.learn.dqn.variants`). A name
picks its family by its form: ``dqn-...`` is value-based, every other name is a PPO variant.
A reference row (``sb3-...``, `iamx.learn.reference`) reads PPO's settings, so its family is
``ppo``; `iamx.learn.learner` gives it its own trainer.
This module only looks names up (no trainer is imported), so the config, the grid reader and
the CLI can check names cheaply; `iamx.learn.learner` builds the trainer of a family.
"""

from __future__ import annotations

import difflib

from iamx.learn.dqn.variants import (
    DQN_VARIANT_NAMES,
    DQNVariant,
    UnknownDQNVariantError,
    get_dqn_variant,
    is_dqn_name,
)
from iamx.learn.reference import (
    REFERENCE_NAMES,
    UnknownReferenceError,
    get_reference,
    is_reference_name,
)
from iamx.learn.variants import VARIANT_NAMES, UnknownVariantError, Variant, get_variant

__all__ = [
    "ALGORITHM_NAMES",
    "FAMILIES",
    "UnknownAlgorithmError",
    "family_of",
    "get_algorithm",
]

#: The learner families, in the order help texts list them.
FAMILIES: tuple[str, ...] = ("ppo", "dqn")

#: Names `get_algorithm` accepts (``penalty-<r>`` and ``dqn-penalty-<R>`` take any R ≥ 0).
ALGORITHM_NAMES: tuple[str, ...] = (*VARIANT_NAMES, *DQN_VARIANT_NAMES, *REFERENCE_NAMES)


class UnknownAlgorithmError(UnknownVariantError):
    """A name that is no algorithm of either family; the message lists both families' names."""

    def __init__(self, name: str, detail: str) -> None:
        ValueError.__init__(self, detail)
        self.name = name


def family_of(name: str) -> str:
    """ "dqn" for a value-based name, else "ppo" (the name itself is not checked)."""
    return "dqn" if is_dqn_name(name) else "ppo"


def get_algorithm(name: str) -> Variant | DQNVariant:
    """The variant row of `name` in its family's table; UnknownAlgorithmError otherwise."""
    if is_reference_name(name):  # sb3-...: a reference row (PPO's settings, its own trainer)
        try:
            return get_reference(name)
        except UnknownReferenceError as e:
            raise UnknownAlgorithmError(name, str(e)) from None
    try:
        return get_dqn_variant(name) if is_dqn_name(name) else get_variant(name)
    except UnknownDQNVariantError as e:
        raise UnknownAlgorithmError(name, str(e)) from None
    except UnknownVariantError as e:
        close = difflib.get_close_matches(str(name).strip().lower(), DQN_VARIANT_NAMES, n=1)
        if close and "did you mean" not in str(e):
            raise UnknownAlgorithmError(name, f"{e}; did you mean {close[0]!r}?") from None
        raise UnknownAlgorithmError(
            name,
            f"{e}; value-based variants: {', '.join(DQN_VARIANT_NAMES)}; reference rows: "
            f"{', '.join(REFERENCE_NAMES)}",
        ) from None
