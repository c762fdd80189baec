"""The hidden fraction: how much of an environment's action space its mask forbids.

`census(source)` plays masked random play (each component drawn uniformly among its valid
entries, a fixed seed, a stated number of steps) in `num_envs` games of the env and reads the
mask of every state it acts in. Per state and component k, with v_k of the component's n_k
entries valid:

- the component's hidden share is ``1 - v_k / n_k``;
- the joint hidden share is ``1 - prod_k v_k / n_k``: the share of the product space
  (one entry per component) that the mask forbids. This takes the mask as factorising per
  component, which sb3-contrib's flat layout (one block per component, read independently)
  always does; where the rules couple components (μRTS: which parameters are legal depends
  on the unit chosen), it is the share the mask forbids, not the share the rules do.

**μRTS: why one flat mask per state is what the policy sees.** Every learner masks μRTS with
``mask_mode`` ``paper`` (the study's) or ``exact`` (PPO refuses ``full``: its sampler draws
every component at once; a value-based run may mask per chosen source with it, which this
census does not measure), and so does sb3-contrib's
MaskablePPO, which reads the same flat row. In both modes the mask of a state is one row that
no component's choice changes (iamx.envs.engine.fill_masks): the source component offers the
cells of own units free to act, the attack component the cells of enemy units, and the action
type and the five parameter components (1-6) are all ones. So the policy's factorised
distribution applies each block as read here, whichever source unit it samples, and the census
reads components 1-6 as 0% hidden because nothing hides them: the engine takes a parameter that
the chosen unit cannot use (a move into a wall, a harvest with no resource beside) as a NONE
that holds the unit for the order's duration, which μRTS does not count as invalid (its a_null,
a_busy, a_owner are all about the source). The joint share counts the attack block too,
though only an attack reads it: 98.2% on 4x4 and above 99.9% on the larger maps, the source
alone 85.5% (4x4), 97.5%, 99.0% and 99.6% (24x24) (`iamx envs 4x4 10x10 16x16 24x24`).
A census of ``mask_mode`` ``full``, whose parameter blocks are the union over the offered units
and not what a unit-conditioned policy would see, is refused.

The hidden fraction is the mean of these over the visited states. For a Discrete space the one
component's share is the joint one. A state whose component has no valid entry (μRTS: every
unit busy) counts as hidden in full, since no action of it is allowed; masked random play then
draws any entry, as the trainer does.

`iamx envs ENV...` prints `census` for each env. Bad input is a `ValueError` with one line:
an unknown env (the valid kinds and iamx's ids), a missing extra (`MissingExtraError` names
it), or an env with no mask (`MaskError` lists the conventions tried).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from iamx.envs.description import EnvDescription, resolve_env

__all__ = [
    "CENSUS_STEPS",
    "RANDOM_ENVS",
    "RANDOM_EPISODES",
    "Census",
    "RandomReturn",
    "census",
    "format_hidden",
    "hidden_shares",
    "iamx_env_ids",
    "random_return",
]

CENSUS_STEPS = 4096
"""Steps of masked random play (over all games) that `iamx envs` reads masks over by default."""
CENSUS_ENVS = 4  # games played at once: a few games' worth of different states per step


@dataclass(frozen=True)
class Census:
    """One environment's action space, mask convention, threshold and hidden fraction."""

    source: str
    """The env as given (a study map, an id, ``module:EnvId``)."""
    action_space: str
    """``Discrete(4)`` or ``MultiDiscrete([6 6 6 6])``."""
    nvec: tuple[int, ...]
    mask_source: str
    """The convention detected: ``microrts``, ``obs``, ``info`` or ``method``."""
    solve_threshold: float | None
    """An episode return (gymnasium envs: a mean over 100 episodes) that solves it."""
    steps: int
    """Steps of masked random play taken over all games (`steps` asked, rounded up to a multiple
    of the games): the states whose masks were read."""
    seed: int
    episodes: int
    """Games that ended within the steps."""
    components: tuple[float, ...]
    """Mean hidden share per component (module docstring)."""
    joint: float
    """Mean joint hidden share (module docstring); the component's for a Discrete space."""

    @property
    def discrete(self) -> bool:
        return len(self.nvec) == 1


def format_hidden(fraction: float) -> str:
    """A hidden fraction as a percentage, to one decimal, or above 99.9% to as many as show two
    digits of the share left valid: the larger μRTS maps hide 99.95% to 99.999% jointly, which
    one decimal would print as 100.0%, as if nothing were left.

    >>> format_hidden(0.982), format_hidden(0.9995), format_hidden(0.999988)
    ('98.2%', '99.950%', '99.9988%')
    """
    if not 0.999 <= fraction < 1.0:
        return f"{fraction:.1%}"
    decimals = 1 - math.floor(math.log10((1.0 - fraction) * 100))
    return f"{fraction * 100:.{decimals}f}%"


def hidden_shares(masks: np.ndarray, nvec: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Per-state hidden shares of flat masks (S, sum(nvec)): ((S, K) per component, (S,) joint).

    >>> hidden_shares(np.array([[1, 0, 0, 1, 1]], bool), (3, 2))
    (array([[0.66666667, 0.        ]]), array([0.66666667]))
    """
    masks = np.asarray(masks, bool)
    if masks.ndim != 2 or masks.shape[1] != sum(nvec):
        raise ValueError(
            f"masks: expected shape (S, {sum(nvec)}) for nvec {nvec}, got {masks.shape}"
        )
    n = np.asarray(nvec, np.float64)
    bounds = np.cumsum((0, *nvec))
    valid = np.stack(
        [masks[:, a:b].sum(axis=1) for a, b in zip(bounds[:-1], bounds[1:], strict=True)], axis=1
    )
    allowed = valid / n
    return 1.0 - allowed, 1.0 - allowed.prod(axis=1)


def _masked_random(
    masks: np.ndarray, nvec: tuple[int, ...], rng: np.random.Generator
) -> np.ndarray:
    """(N, K) actions: per component, uniform among its valid entries (any if none is)."""
    bounds = np.cumsum((0, *nvec))
    out = np.empty((masks.shape[0], len(nvec)), np.int64)
    for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        keys = rng.random((masks.shape[0], b - a))
        block = masks[:, a:b]
        has = block.any(axis=1)
        # the largest key among the valid entries is a uniform draw among them
        out[:, k] = np.where(has, np.where(block, keys, -1.0).argmax(axis=1), keys.argmax(axis=1))
    return out


def iamx_env_ids() -> list[str]:
    """The ids `import iamx` registers: the study maps' and the other domains'."""
    import gymnasium as gym

    import iamx  # noqa: F401  (registers them)

    return sorted(k for k in gym.registry if k.startswith("iamx/"))


def _resolve(source: str) -> EnvDescription:
    try:
        return resolve_env(source)
    except ValueError as e:
        if not str(e).startswith("unknown environment"):
            raise
        from iamx.envs.maps import STUDY_MAPS

        raise ValueError(
            f"unknown environment {source!r}; valid: a study map ({', '.join(STUDY_MAPS)}), a μRTS "
            f".xml file, iamx's domains ({', '.join(iamx_env_ids())}), Taxi-v4 or any other "
            "registered gymnasium id with a mask, or module:EnvId"
        ) from None


def _checked(what: str, source: str | EnvDescription, **counts: int) -> EnvDescription:
    """`source` resolved for masked random play, each of `counts` checked >= 1 (ValueError)."""
    for name, value in counts.items():
        if value < 1:
            raise ValueError(f"{what}: {name} must be >= 1, got {value}")
    desc = source if isinstance(source, EnvDescription) else _resolve(source)
    if desc.kwargs.get("mask_mode") in ("full", "FULL"):
        raise ValueError(
            f"{what}: {desc.source} with mask_mode 'full' conditions the action type and "
            "parameters on the chosen unit, which one flat mask per state cannot show; use "
            "'paper' or 'exact', as the learners do"
        )
    return desc


class _RandomPlay:
    """Masked random play in `num_envs` games of `desc` (SAME_STEP autoreset, as the trainer
    steps them), one RNG seeded `seed` drawing every action: what `census` and
    `random_return` both measure, so that one seed gives one trajectory for both."""

    def __init__(self, desc: EnvDescription, num_envs: int, seed: int) -> None:
        from iamx.envs.masked import make_vec_env  # the vector layer: only when play runs

        self.desc = desc
        self.env = make_vec_env(desc, num_envs, seed=seed)
        self.rng = np.random.default_rng(seed)
        self.env.reset(seed=seed)
        self.space = repr(self.env.single_action_space)

    def __enter__(self) -> _RandomPlay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.env.close()

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step of every game: (the masks acted on (N, sum(nvec)), reward (N,), done (N,))."""
        masks = np.asarray(self.env.action_masks(), bool)
        _, reward, terminated, truncated, _ = self.env.step(
            _masked_random(masks, self.desc.nvec, self.rng)
        )
        done = np.asarray(terminated, bool) | np.asarray(truncated, bool)
        return masks, np.asarray(reward, np.float64), done


def census(
    source: str | EnvDescription,
    *,
    steps: int = CENSUS_STEPS,
    num_envs: int = CENSUS_ENVS,
    seed: int = 0,
) -> Census:
    """Masked random play in `source` for `steps` steps (over `num_envs` games, `seed`): the
    hidden fraction and what `iamx envs` prints (module docstring).

    Raises:
        ValueError: an unknown env (naming the valid kinds), `MissingExtraError` (naming the
            extra), `MaskError` (no mask under any convention, naming those tried), or steps /
            num_envs below 1.
    """
    desc = _checked("census", source, steps=steps, num_envs=num_envs)
    components, joint, states, episodes = [], [], 0, 0
    with _RandomPlay(desc, num_envs, seed) as play:
        for _ in range(-(-steps // num_envs)):
            masks, _, done = play.step()
            per, together = hidden_shares(masks, desc.nvec)
            components.append(per.sum(axis=0))
            joint.append(together.sum())
            states += masks.shape[0]
            episodes += int(np.sum(done))
    return Census(
        source=desc.source,
        action_space=play.space,
        nvec=desc.nvec,
        mask_source=desc.mask_source,
        solve_threshold=desc.solve_threshold,
        steps=states,
        seed=seed,
        episodes=episodes,
        components=tuple(float(c) for c in np.sum(components, axis=0) / states),
        joint=float(np.sum(joint) / states),
    )


RANDOM_EPISODES = 1000
"""Episodes of masked random play whose mean return `random_return` gives by default: enough
that a game won or lost by 1 (Leduc, Connect Four, chess) has its mean within about ±0.06 (two
standard errors), at seconds per env (Taxi's 200-step episodes, chess's board copies: tens)."""
RANDOM_ENVS = 50
"""Games `random_return` plays at once, 20 episodes each by default: μRTS steps them in one
compiled batch (1000 episodes of 4x4 in about 1 s, against 15 s in 4 games)."""


@dataclass(frozen=True)
class RandomReturn:
    """The episodic return of masked uniform random play in one environment."""

    source: str
    episodes: int
    """Episodes played to their end (terminated or truncated), each game its share of them."""
    steps: int
    """Steps taken over all games until the last of them finished its share."""
    seed: int
    mean: float
    """Mean return over the episodes (undiscounted, the env's reward as the trainer logs it)."""
    std: float
    """Their population standard deviation."""


def random_return(
    source: str | EnvDescription,
    *,
    episodes: int = RANDOM_EPISODES,
    num_envs: int = RANDOM_ENVS,
    seed: int = 0,
) -> RandomReturn:
    """The mean episodic return of masked uniform random play in `source`: each action component
    drawn uniformly among its valid entries (any entry where none is), as `census` plays.

    `episodes` are split among `num_envs` games as evenly as may be (game i plays its first
    ``episodes // num_envs`` episodes, one more for the first ``episodes % num_envs``), so that
    the mean is over whole episodes from reset and is not tilted towards short ones, as
    stopping at the first `episodes` to end anywhere would be. Seeded by `seed` (the games and
    the draws): the same call gives the same numbers.

    Raises:
        ValueError: as `census` (an unknown env, a missing extra, no mask), or episodes /
            num_envs below 1.
    """
    desc = _checked("random return", source, episodes=episodes, num_envs=num_envs)
    num_envs = min(num_envs, episodes)  # a game with no episode to play would only cost steps
    quota = np.full(num_envs, episodes // num_envs)
    quota[: episodes % num_envs] += 1
    running = np.zeros(num_envs, np.float64)
    played: list[list[float]] = [[] for _ in range(num_envs)]
    steps = 0
    with _RandomPlay(desc, num_envs, seed) as play:
        while any(len(p) < q for p, q in zip(played, quota, strict=True)):
            _, reward, done = play.step()
            running += reward
            steps += num_envs
            for e in np.flatnonzero(done):
                if len(played[e]) < quota[e]:
                    played[e].append(float(running[e]))
                running[e] = 0.0
    returns = np.array([r for p in played for r in p], np.float64)
    return RandomReturn(
        source=desc.source,
        episodes=len(returns),
        steps=steps,
        seed=seed,
        mean=float(returns.mean()),
        std=float(returns.std()),
    )
