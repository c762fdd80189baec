"""What an environment is, resolved once: `EnvDescription` and `resolve_env`.

Everything below the command line receives one `EnvDescription` instead of re-parsing a map
string. A source is one of

- a study map name (``"4x4"``, ``"10x10"``, ``"16x16"``, ``"24x24"``) or a μRTS XML map path
  (``kind = "microrts"``: the native `MiningVecEnv`);
- a registered gymnasium id (``"Taxi-v4"``, ``"iamx/MicrortsMining10x10F9-v0"``);
- gymnasium's ``"module:EnvId"`` form: the module is imported first so that it registers its env
  (``"tests.envs.userenvs:InfoMaskEnv-v0"``);
- ``"module:ClassName"``, an entry point: when the name after the colon is not a registered id
  but a callable of that module (an `Env` subclass), it is used as the env's constructor. This is
  how envs that nobody registered are trained (sb3-contrib's
  ``"sb3_contrib.common.envs:InvalidActionEnvDiscrete"``); a plain string, not a Python callable,
  so that it fits in a config file, a run id and a checkpoint.

**Mask conventions** (``mask_source``), detected in this order at the first reset of one env:

- ``"obs"``: a `Dict` observation space with an ``"action_mask"`` key (PettingZoo / many board
  games);
- ``"info"``: ``info["action_mask"]`` returned by reset and step (gymnasium's Taxi, FrozenLake...);
- ``"method"``: a callable ``action_masks()`` on the env, found through its wrappers
  (sb3-contrib's `MaskablePPO` convention);
- ``"microrts"``: the native env's own masks (never detected: implied by the source).

Whatever the convention, a mask is sb3-contrib's flat layout: ``sum(nvec)`` entries, one block per
action component, 1 = allowed; bool or integer 0/1 (Taxi's is int8). Anything else is a
`MaskError` whose message names the convention, the expected and the actual shape or dtype.

**Observations** are converted to one canonical float32 form that the networks' normaliser sees:
``obs_kind = "image"`` (H, W, C) channel-last, or ``"flat"`` (D,). Box values are kept as they are
(no /255: the running normaliser scales them); `Discrete` becomes one-hot, other spaces are
flattened with `gymnasium.spaces.flatten`.
"""

from __future__ import annotations

import difflib
import importlib
import os
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec

from iamx.envs.maps import STUDY_MAPS, load_map

__all__ = [
    "MASK_KEY",
    "MASK_SOURCES",
    "EnvDescription",
    "MaskContext",
    "MaskError",
    "ObsPlan",
    "action_nvec",
    "check_mask",
    "check_mask_components",
    "detect_mask_source",
    "env_spec",
    "is_microrts_source",
    "read_mask",
    "resolve_env",
]

MASK_SOURCES = ("microrts", "method", "info", "obs")
MICRORTS_INVALID_NAMES = ("a_null", "a_busy", "a_owner")
MICRORTS_SOLVE_RETURN = 40.0  # the study's "solved": a return >= 40 (20 harvests + 20 returns)
MICRORTS_FIRST_RETURN = 0.0  # the study's t_first: the first episode with return > 0
MASK_KEY = "action_mask"  # the key of the "obs" and "info" conventions
_OBS_KEYS = ("observation", "observations")  # a Dict's observation proper, next to its mask
_MICRORTS_FIXED = ("num_envs", "autoreset_mode")  # chosen by the vector layer, not the user


class MaskError(ValueError):
    """An action mask that is missing or not in sb3-contrib's flat layout (sum(nvec) of 0/1)."""


@dataclass(frozen=True)
class EnvDescription:
    """One environment, resolved (see the module docstring); frozen, comparable and hashable
    (as long as the `make_kwargs` values are)."""

    source: str
    """What the user wrote: a study map name, an XML path, a gymnasium id or entry point."""
    name: str
    """Label for run ids: the study map name, the XML file's stem, or the gymnasium source with
    every character outside ``[A-Za-z0-9._-]`` replaced by ``_``."""
    kind: str
    """``"microrts"`` (the native batched env) or ``"gymnasium"``."""
    nvec: tuple[int, ...]
    """Action component sizes: ``(n,)`` for Discrete(n), the nvec of a MultiDiscrete."""
    discrete_action: bool
    """True when the env takes a scalar int (Discrete), not an array of components."""
    obs_kind: str
    """``"image"`` (channel-last) or ``"flat"``."""
    obs_shape: tuple[int, ...]
    """Shape of ONE canonical observation: images (H, W, C), flat (D,)."""
    mask_source: str
    """``"microrts"``, ``"method"``, ``"info"`` or ``"obs"`` (see the module docstring)."""
    invalid_names: tuple[str, ...]
    """Names of the env's own invalid-action counters (μRTS: null, busy, owner); () otherwise,
    where the vector layer counts one "invalid" per step (the action broke the mask)."""
    solve_threshold: float | None
    """An episode return >= this solves the env (t_solve); None: no threshold, never solved."""
    first_threshold: float | None
    """An episode return > this is the first that "gets anywhere" (t_first); None: undefined."""
    make_kwargs: tuple[tuple[str, Any], ...] = field(default=())
    """Constructor kwargs as sorted (key, value) pairs, so that the description stays hashable;
    `kwargs` gives them back as a dict."""
    map_hw: tuple[int, int] | None = None
    """(H, W) of a μRTS map; None for gymnasium envs."""
    max_episode_steps: int | None = None
    """The episode step limit when known (μRTS: max_steps; gymnasium: the TimeLimit)."""

    @property
    def kwargs(self) -> dict[str, Any]:
        """`make_kwargs` as a fresh dict."""
        return dict(self.make_kwargs)

    @property
    def num_actions(self) -> int:
        """sum(nvec): the width of one flat mask and of the policy's logits."""
        return int(sum(self.nvec))


def is_microrts_source(source: str) -> bool:
    """Whether `resolve_env(source)` is iamx's μRTS: a study map or a μRTS ``.xml`` map file."""
    return source in STUDY_MAPS or source.lower().endswith(".xml")


def resolve_env(
    source: str,
    *,
    kwargs: Mapping[str, Any] | None = None,
    mask_source: str | None = None,
    solve_threshold: float | None = None,
    first_threshold: float | None = None,
) -> EnvDescription:
    """Resolve `source` into an `EnvDescription`, creating (and closing) one env to read it.

    Args:
        source: a study map, a μRTS ``.xml`` path, a gymnasium id, ``"module:EnvId"`` or
            ``"module:ClassName"`` (module docstring).
        kwargs: constructor kwargs (μRTS: `MiningVecEnv`'s, e.g. ``mask_mode``, ``max_steps``;
            gymnasium: passed to `gymnasium.make`, so ``max_episode_steps`` sets the TimeLimit).
        mask_source: force a convention instead of detecting it; it is then verified.
        solve_threshold: t_solve's return; default μRTS 40, gymnasium ``spec.reward_threshold``
            (None when the spec has none: never solved).
        first_threshold: t_first's return (strictly above); default μRTS 0. For gymnasium envs
            the default is None (t_first not defined): "an episode that gets anywhere" has no
            env-independent meaning (return > 0 is every CartPole episode and a real success
            on Taxi), so the user names it.

    Raises:
        MapError: a μRTS map that cannot be read. MaskError: no usable mask. ValueError: an
        unknown id (with close matches), an unsupported action or observation space.
    """
    kwargs = dict(kwargs or {})
    if mask_source is not None and mask_source not in MASK_SOURCES:
        raise ValueError(f"mask_source: expected one of {MASK_SOURCES}, got {mask_source!r}")
    if is_microrts_source(source):
        return _resolve_microrts(source, kwargs, mask_source, solve_threshold, first_threshold)
    if mask_source == "microrts":
        raise ValueError(
            f"{source}: mask_source 'microrts' is only for μRTS maps "
            f"({', '.join(STUDY_MAPS)} or an .xml file)"
        )
    return _resolve_gymnasium(source, kwargs, mask_source, solve_threshold, first_threshold)


# ---- μRTS ------------------------------------------------------------------------------------
def _resolve_microrts(
    source: str,
    kwargs: dict[str, Any],
    mask_source: str | None,
    solve_threshold: float | None,
    first_threshold: float | None,
) -> EnvDescription:
    from iamx.envs.vector import NUM_PLANES, MiningVecEnv  # the batched env is only needed here

    if mask_source not in (None, "microrts"):
        raise ValueError(f"{source}: a μRTS map has its own masks (mask_source 'microrts')")
    fixed = sorted(set(kwargs) & set(_MICRORTS_FIXED))
    if fixed:
        raise ValueError(f"{source}: kwargs {fixed} are set by the vector layer, not per env")
    game_map = load_map(source)  # MapError names the file and the problem
    try:
        env = MiningVecEnv(1, game_map, **kwargs)  # checks the kwargs (names and values)
    except TypeError as e:
        raise ValueError(f"{source}: cannot create the env with kwargs {kwargs}: {e}") from e
    name = source if source in STUDY_MAPS else Path(source).stem
    return EnvDescription(
        source=source,
        name=name,
        kind="microrts",
        nvec=tuple(int(n) for n in env.nvec),
        discrete_action=False,
        obs_kind="image",
        obs_shape=(env.height, env.width, NUM_PLANES),
        mask_source="microrts",
        invalid_names=MICRORTS_INVALID_NAMES,
        solve_threshold=float(
            MICRORTS_SOLVE_RETURN if solve_threshold is None else solve_threshold
        ),
        first_threshold=float(
            MICRORTS_FIRST_RETURN if first_threshold is None else first_threshold
        ),
        make_kwargs=_frozen_kwargs(kwargs),
        map_hw=(env.height, env.width),
        max_episode_steps=env.max_steps,
    )


# ---- gymnasium -------------------------------------------------------------------------------
def _import_from_here(name: str) -> Any:
    """Import a user's module as `python -m` would: also from the current directory (the
    `iamx` console script, unlike `python -m iamx`, does not put it on sys.path)."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError:
        here = os.getcwd()
        if here in sys.path:
            raise
        sys.path.append(here)
        return importlib.import_module(name)


def env_spec(source: str) -> EnvSpec:
    """The `EnvSpec` of a gymnasium source: a registered id, ``"module:EnvId"`` (the module is
    imported first) or ``"module:ClassName"`` (an unregistered spec built on the fly)."""
    module_name, _, env_name = source.rpartition(":")
    module = None
    if module_name:
        try:
            module = _import_from_here(module_name)
        except ImportError as e:
            raise ValueError(
                f"{source}: cannot import module {module_name!r} ({e}); the 'module:EnvId' form "
                "imports the module that registers EnvId, 'module:ClassName' names an env class"
            ) from None
    if env_name in gym.registry:
        return gym.registry[env_name]
    if module is not None and callable(getattr(module, env_name, None)):
        # An entry point nobody registered: the spec lives only in this description's source.
        # The id must parse as a gymnasium id; a class name does.
        return EnvSpec(id=env_name, entry_point=source)
    close = difflib.get_close_matches(env_name, list(gym.registry) + list(STUDY_MAPS), n=5)
    hint = f"; close matches: {', '.join(close)}" if close else ""
    where = f" after importing {module_name!r}" if module_name else ""
    raise ValueError(
        f"unknown environment {source!r}: not a study map ({', '.join(STUDY_MAPS)}), not a μRTS "
        f".xml file, and not a gymnasium id registered{where}{hint} (an env of another package: "
        "'module:EnvId' imports the module that registers it; 'module:ClassName' uses a class)"
    )


def _resolve_gymnasium(
    source: str,
    kwargs: dict[str, Any],
    mask_source: str | None,
    solve_threshold: float | None,
    first_threshold: float | None,
) -> EnvDescription:
    spec = env_spec(source)
    try:
        env = gym.make(spec, **kwargs)
    except TypeError as e:  # an unknown or missing constructor argument
        raise ValueError(f"{source}: cannot create the env with kwargs {kwargs}: {e}") from e
    try:
        nvec, discrete = action_nvec(source, env.action_space)
        plan = ObsPlan.for_space(source, env.observation_space)
        obs, info = env.reset(seed=0)  # seeded: the detection (and its checks) is reproducible
        found = detect_mask_source(env, info) if mask_source is None else mask_source
        if found is None:
            raise MaskError(
                f"{source}: no action mask found: expected a Dict observation with an "
                f"{MASK_KEY!r} key (mask_source 'obs'), info[{MASK_KEY!r}] from reset (mask_source "
                "'info'), or an action_masks() method (mask_source 'method'), each a bool or 0/1 "
                f"array of shape ({sum(nvec)},) = sum(nvec) for {env.action_space!r} "
                "(sb3-contrib's flat layout)"
            )
        context = MaskContext(source, found, nvec, repr(env.action_space))
        mask = context.check(read_mask(found, env, obs, info), "at the first reset")
        check_mask_components(mask, context)
        converted = plan.convert(obs)  # the conversion works on a real observation
        if converted.shape != plan.shape:
            raise ValueError(
                f"{source}: observation converts to shape {converted.shape}, expected "
                f"{plan.shape} from {env.observation_space!r} (does reset's obs match the space?)"
            )
        max_steps = env.spec.max_episode_steps if env.spec is not None else None
    finally:
        env.close()
    name = re.sub(r"[^A-Za-z0-9._-]", "_", source)
    return EnvDescription(
        source=source,
        name=name,
        kind="gymnasium",
        nvec=nvec,
        discrete_action=discrete,
        obs_kind=plan.kind,
        obs_shape=plan.shape,
        mask_source=found,
        invalid_names=(),
        solve_threshold=_float_or_none(
            spec.reward_threshold if solve_threshold is None else solve_threshold
        ),
        first_threshold=_float_or_none(first_threshold),
        make_kwargs=_frozen_kwargs(kwargs),
        map_hw=None,
        max_episode_steps=max_steps,
    )


def _float_or_none(value: float | None) -> float | None:
    return None if value is None else float(value)  # Taxi's reward_threshold is an int


def _frozen_kwargs(kwargs: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted(kwargs.items()))


def action_nvec(source: str, space: gym.Space) -> tuple[tuple[int, ...], bool]:
    """(nvec, discrete_action) of a Discrete or a one-dimensional MultiDiscrete space."""
    if isinstance(space, gym.spaces.Discrete):
        if int(space.start) != 0:
            raise ValueError(f"{source}: {space!r} starts at {space.start}, expected 0")
        return (int(space.n),), True
    if isinstance(space, gym.spaces.MultiDiscrete):
        if space.nvec.ndim != 1 or (np.asarray(space.start) != 0).any():
            raise ValueError(
                f"{source}: {space!r}: expected a one-dimensional MultiDiscrete starting at 0"
            )
        return tuple(int(n) for n in space.nvec), False
    raise ValueError(
        f"{source}: action space {space!r} is not supported: masking needs Discrete or "
        "MultiDiscrete actions (one categorical per component, sb3-contrib's layout)"
    )


# ---- masks -----------------------------------------------------------------------------------
def detect_mask_source(env: gym.Env, info: Mapping[str, Any]) -> str | None:
    """The convention of a single env just reset (order: obs, info, method), None if none."""
    space = env.observation_space
    if isinstance(space, gym.spaces.Dict) and MASK_KEY in space.spaces:
        return "obs"
    if MASK_KEY in info:
        return "info"
    if callable(_method(env)):
        return "method"
    return None


def _method(env: gym.Env) -> Any:
    try:  # through gymnasium's wrappers (TimeLimit, OrderEnforcing, the passive checker...)
        return env.get_wrapper_attr("action_masks")
    except AttributeError:
        return None


def read_mask(source: str, env: gym.Env, obs: Any, info: Mapping[str, Any]) -> Any:
    """The raw mask of a single env's current state under `source` (None when absent)."""
    if source == "obs":
        return obs.get(MASK_KEY) if isinstance(obs, Mapping) else None
    if source == "info":
        return info.get(MASK_KEY)
    method = _method(env)
    return method() if callable(method) else None


_WHERE = {
    "obs": f"obs[{MASK_KEY!r}]",
    "info": f"info[{MASK_KEY!r}]",
    "method": "action_masks()",
    "microrts": "action_masks()",
}


@dataclass(frozen=True)
class MaskContext:
    """What a mask is checked against, and how error messages name it."""

    label: str
    """The env's source, first in every message."""
    source: str
    """The mask convention."""
    nvec: tuple[int, ...]
    space: str
    """repr of the action space, e.g. ``Discrete(6)``."""

    def check(self, mask: Any, when: str = "", *, batch: int | None = None) -> np.ndarray:
        """`check_mask` with this context."""
        return check_mask(mask, self, when, batch=batch)


def check_mask(
    mask: Any, context: MaskContext, when: str = "", *, batch: int | None = None
) -> np.ndarray:
    """`mask` as a (sum(nvec),) bool array (or (batch, sum(nvec)) for a vector env's masks), or a
    `MaskError` naming what is wrong.

    Accepts bool and integer 0/1 arrays (or lists of them, as sb3-contrib's envs return); a
    float mask is refused rather than rounded, since 0.5 has no meaning as a mask.
    """
    total = sum(context.nvec)
    head = f"{context.label}: mask_source {context.source!r}: {_WHERE[context.source]}"
    when = f" {when}" if when else ""
    expected = (total,) if batch is None else (batch, total)
    size = "sum(nvec)" if batch is None else "(num_envs, sum(nvec))"
    layout = f"{expected} = {size} for {context.space} (sb3-contrib's flat layout)"
    if mask is None:
        raise MaskError(f"{head} is missing{when}; expected a bool or 0/1 array of shape {layout}")
    try:
        arr = np.asarray(mask)
    except ValueError:  # a ragged list: per-component masks of different lengths
        raise MaskError(f"{head} is ragged{when}; expected one array of shape {layout}") from None
    if arr.shape != expected:
        raise MaskError(f"{head} has shape {arr.shape}{when}, expected {layout}")
    if arr.dtype == np.bool_:
        return arr.copy()
    if not np.issubdtype(arr.dtype, np.integer):
        raise MaskError(f"{head} has dtype {arr.dtype}{when}, expected bool or integer 0/1")
    bad = (arr != 0) & (arr != 1)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise MaskError(
            f"{head} holds {arr[bad][0]} at index {where[0] if batch is None else where}{when}, "
            f"expected only 0 and 1 (dtype {arr.dtype})"
        )
    return arr.astype(bool)


def check_mask_components(mask: np.ndarray, context: MaskContext) -> None:
    """MaskError if a component's slice of a first-reset mask is all zero.

    Only checked at resolution: an empty component at the very first state is a layout bug (a
    mask inverted or for another space). Mid-episode, an empty component can be legitimate (μRTS:
    every unit busy) and goes to the learner, which counts and handles all-zero rows.
    """
    start = 0
    for k, n in enumerate(context.nvec):
        if not mask[start : start + n].any():
            what = (
                "every action"
                if len(context.nvec) == 1
                else f"component {k} (mask[{start}:{start + n}], nvec[{k}] = {n})"
            )
            raise MaskError(
                f"{context.label}: mask_source {context.source!r}: {_WHERE[context.source]} at "
                f"the first reset is all zero for {what} of {context.space}: no action left "
                "to take; expected at least one 1 per component (sb3-contrib's flat layout, "
                "1 = allowed)"
            )
        start += n


# ---- observations ----------------------------------------------------------------------------
@dataclass(frozen=True)
class ObsPlan:
    """How one raw observation becomes the canonical float32 one (module docstring).

    `convert` takes one observation, `convert_batch` the batch a vector env returns.
    """

    space: gym.Space
    """The space converted (for a Dict, its observation proper: the key or the kept keys)."""
    kind: str
    """``"image"`` or ``"flat"``."""
    shape: tuple[int, ...]
    """Canonical shape of one observation."""
    key: str | None = None
    """Dict key holding the observation proper ("observation"), None for the whole space."""
    keep: tuple[str, ...] | None = None
    """Dict keys kept (all but the mask) when no observation key exists."""
    channel_first: bool = False
    """A (C, H, W) image, moved to (H, W, C)."""

    @classmethod
    def for_space(cls, label: str, space: gym.Space) -> ObsPlan:
        key = keep = None
        if isinstance(space, gym.spaces.Dict):
            obs_key = next((k for k in _OBS_KEYS if k in space.spaces), None)
            if obs_key is not None:
                key, space = obs_key, space.spaces[obs_key]
            else:
                keep = tuple(k for k in space.spaces if k != MASK_KEY)
                if not keep:
                    raise ValueError(f"{label}: observation space {space!r} holds only a mask")
                space = gym.spaces.Dict({k: space.spaces[k] for k in keep})
        if isinstance(space, gym.spaces.Box) and len(space.shape) == 3:
            c, h, w = space.shape
            # Channel-first when the first axis is small and smaller than both others:
            # (3, 64, 64) and (1, 84, 84) are, (10, 10, 27) and (64, 64, 3) are not.
            first = c <= 16 and c < h and c < w
            shape = (h, w, c) if first else tuple(int(s) for s in space.shape)
            return cls(space, "image", shape, key, keep, first)
        if isinstance(space, gym.spaces.Box):
            return cls(space, "flat", (int(np.prod(space.shape, dtype=np.int64)),), key, keep)
        flat = gym.spaces.flatten_space(space)
        if not isinstance(flat, gym.spaces.Box):
            raise ValueError(
                f"{label}: observation space {space!r} has no fixed-size flat form "
                f"(flatten_space gives {flat!r})"
            )
        return cls(space, "flat", (int(flat.shape[0]),), key, keep)

    def _select(self, obs: Any) -> Any:
        if self.key is not None:
            return obs[self.key]
        if self.keep is not None:
            return {k: obs[k] for k in self.keep}
        return obs

    def convert(self, obs: Any) -> np.ndarray:
        """One raw observation -> float32 array of `shape`."""
        x = self._select(obs)
        if isinstance(self.space, gym.spaces.Box):
            x = np.asarray(x, dtype=np.float32)
            if self.channel_first:
                return np.ascontiguousarray(np.moveaxis(x, 0, -1))
            return x.reshape(self.shape)
        return np.asarray(gym.spaces.flatten(self.space, x), dtype=np.float32)

    def convert_batch(self, obs: Any, n: int) -> np.ndarray:
        """A vector env's batched observations (n of them) -> float32 (n, *shape)."""
        x = self._select(obs)
        if isinstance(self.space, gym.spaces.Box):  # one vectorised conversion
            x = np.asarray(x, dtype=np.float32)
            if self.channel_first:
                return np.ascontiguousarray(np.moveaxis(x, 1, -1))
            return x.reshape(n, *self.shape)
        items = gym.vector.utils.iterate(gym.vector.utils.batch_space(self.space, n), x)
        return np.stack([gym.spaces.flatten(self.space, o) for o in items]).astype(np.float32)
