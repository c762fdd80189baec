"""The batched μRTS mining environment: N games stepped at once by the compiled engine.

Shapes and dtypes at this boundary (N = num_envs, H x W the map):
- action `(N, 8)` integer, MultiDiscrete nvec `[H*W, 6, 4, 4, 4, 4, 7, H*W]`;
- observation `(N, H, W, 27)` uint8 one-hot planes (docs/game.md); raw planes `(N, 5, H, W)` int32
  on request (`raw_obs=True` puts them in `info["raw_obs"]`; `raw_observation()` any time);
- reward `(N,)` float32, terminated / truncated `(N,)` bool (truncated at `max_steps`);
- `info["invalid"]` `(N, 3)` int64: the step's null, busy, owner counts;
  `info["stockpile"]` `(N,)` player 0's stockpile; `info["engine_conflicts"]` `(N,)`;
- `action_masks()` `(N, sum(nvec))` bool.

`info` has gymnasium's vector layout (`VectorEnv._add_info`): every key `k` comes with a bool
mask `info["_k"]` `(N,)` of the games that gave it; rows outside the mask are zeros, and a key no
game gave is absent. A game being reset gives its reset info (`raw_obs` only), not its step info.

Autoreset follows gymnasium's `AutoresetMode` (declared in `metadata["autoreset_mode"]`), with
the same outputs as gymnasium's `SyncVectorEnv` over `iamx.envs.single.MiningEnv`:
- NEXT_STEP (gymnasium's default): the step after an episode's end resets that game and ignores
  its action (reward 0, not done, no step info: its `_invalid` is False);
- SAME_STEP: the game is reset inside the step that ends it. `obs` holds its reset observation;
  `info["final_obs"]` is an object array `(N,)` with the last observation `(H, W, 27)` of each
  game that ended and None elsewhere, `info["_final_obs"]` the games that ended;
  `info["final_info"]` is that step's info of those games (same layout, its own `_k` masks, so
  `info["final_info"]["raw_obs"]` holds the last raw planes), `info["_final_info"]` the games
  that ended. `step_info(info, key)` gathers a key's step values of all games, ended or not;
  `np.stack(info["final_obs"][info["_final_obs"]])` the dense last observations. iamx's trainer
  uses SAME_STEP.
- DISABLED: nothing resets by itself; reset with `options={"reset_mask": mask}`.
"""

from __future__ import annotations

from enum import Enum, StrEnum
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from iamx.envs import engine as E
from iamx.envs.maps import GameMap, load_map
from iamx.envs.render import render_frame

NUM_PLANES = 27
_NO_UNIT_MASKS = np.zeros((1, 1, 1), bool)  # fill_masks only writes it in full mode


class MaskMode(StrEnum):
    """Which invalid-action mask `action_masks()` returns (docs/game.md, Masks)."""

    PAPER = "paper"  # the study's: source = own unit with action plane 0; attack = enemy units
    EXACT = "exact"  # source = own unit with no assignment at all
    FULL = "full"  # also action types and parameters, by the legal actions of offered units


_MASK_CODES = {
    MaskMode.PAPER: E.MASK_PAPER,
    MaskMode.EXACT: E.MASK_EXACT,
    MaskMode.FULL: E.MASK_FULL,
}


def _enum(kind: type[Enum], value: object, what: str) -> Any:
    if isinstance(value, kind):
        return value
    for member in kind:  # accept the value or the name, any case: "paper", "same_step"
        if str(value).lower().replace("_", "") in (
            member.value.lower(),
            member.name.lower().replace("_", ""),
        ):
            return member
    else:
        valid = ", ".join(repr(m.value) for m in kind)
        raise ValueError(f"{what}: expected one of {valid}, got {value!r}") from None


class MiningVecEnv(VectorEnv):
    """`num_envs` μRTS mining games (one order per step, 10 ticks per step, passive
    opponent, +1 per accepted harvest and return, 200-step episodes).

    `max_episode_steps` is the time limit a registered spec declares (`gymnasium.make_vec` passes
    it): like a `TimeLimit` over the game's own `max_steps`, an episode is truncated at the
    smaller of the two, so `make` and `make_vec` of one id end episodes at the same step.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": None}

    def __init__(
        self,
        num_envs: int = 1,
        map: str | GameMap = "10x10",
        *,
        frame_skip: int = 9,
        max_steps: int = 200,
        max_episode_steps: int | None = None,
        mask_mode: str | MaskMode = MaskMode.PAPER,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        raw_obs: bool = False,
        copy_obs: bool = True,
        render_mode: str | None = None,
    ) -> None:
        if not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        if frame_skip < 0 or max_steps < 1:
            raise ValueError(
                f"expected frame_skip >= 0 and max_steps >= 1, got {frame_skip}, {max_steps}"
            )
        if max_episode_steps is not None:
            if max_episode_steps < 1:
                raise ValueError(f"max_episode_steps: expected >= 1, got {max_episode_steps}")
            max_steps = min(max_steps, int(max_episode_steps))
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.game_map = map if isinstance(map, GameMap) else load_map(map)
        self.mask_mode = _enum(MaskMode, mask_mode, "mask_mode")
        self.autoreset_mode = _enum(AutoresetMode, autoreset_mode, "autoreset_mode")
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.num_envs = int(num_envs)
        self.frame_skip = frame_skip
        self.max_steps = max_steps
        self.render_mode = render_mode
        self.raw_obs = raw_obs
        self.copy_obs = copy_obs
        H, W = self.height, self.width = self.game_map.height, self.game_map.width
        self.nvec = self.game_map.nvec

        self.single_observation_space = gym.spaces.Box(0, 1, (H, W, NUM_PLANES), np.uint8)
        self.single_action_space = gym.spaces.MultiDiscrete(self.nvec)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        # One slot per map unit plus one per step: at most one production order per step, so an
        # episode never runs out of slots (the engine compacts dead slots if it ever would).
        n0 = len(self.game_map.units)
        capacity = n0 + max_steps + 1
        self._init_units = np.zeros((n0, E.NF), np.int32)
        for s, u in enumerate(self.game_map.units):
            row = self._init_units[s]
            row[[E.F_TYPE, E.F_OWNER, E.F_X, E.F_Y, E.F_HP, E.F_RES]] = (
                int(u.type),
                u.player,
                u.x,
                u.y,
                u.hp,
                u.resources,
            )
            row[E.F_ALIVE] = 1
            row[E.F_ACELL] = -1
        self._init_games = np.zeros(E.NG, np.int32)
        self._init_games[E.G_NUNITS] = n0
        self._init_games[E.G_STOCK0], self._init_games[E.G_STOCK1] = self.game_map.stockpiles
        self._terrain = np.asarray(self.game_map.terrain, np.int8)
        N = self.num_envs
        self._units = np.zeros((N, capacity, E.NF), np.int32)
        self._games = np.zeros((N, E.NG), np.int32)
        self._cells = np.full((N, H * W), -1, np.int32)
        self._obs = np.zeros((N, H, W, NUM_PLANES), np.uint8)
        self._scratch = np.zeros(3 * capacity, np.int64)
        self._rewards = np.zeros(N, np.float32)
        self._terminated = np.zeros(N, bool)
        self._truncated = np.zeros(N, bool)
        self._invalid = np.zeros((N, 3), np.int64)
        self._conflicts = np.zeros(N, np.int64)
        self._needs_reset = np.zeros(N, bool)
        self._all = np.ones(N, bool)
        self._started = False

    # ---- gymnasium API ------------------------------------------------------------------------
    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all games (or those of `options["reset_mask"]`, shape (N,) bool).

        The game has no randomness; `seed` only seeds the action space's sampler.
        """
        if seed is not None:
            self.action_space.seed(seed if isinstance(seed, int) else int(seed[0]))
            self._np_random = np.random.default_rng(seed)
        mask = self._all
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (self.num_envs,) or mask.dtype != bool:
                raise ValueError(
                    f"options['reset_mask']: expected a bool array of shape ({self.num_envs},), "
                    f"got {mask.dtype} {mask.shape}"
                )
        self._reset_games(mask)
        self._needs_reset[mask] = False
        self._started = True
        info: dict[str, Any] = {}
        if self.raw_obs:  # the reset games' info; the others give none
            _add_info(info, {"raw_obs": self.raw_observation()}, mask, every=mask is self._all)
        return self._out_obs(), info

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Apply one order per game (actions (N, 8) int) and run frame_skip + 1 ticks."""
        if not self._started:
            raise RuntimeError("step() called before reset()")
        actions = self._check_actions(actions)
        resetting = (
            self._needs_reset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else None
        )
        E.step_batch(
            self._units,
            self._games,
            self._cells,
            self._terrain,
            actions,
            self.frame_skip + 1,
            self.max_steps,
            self.height,
            self.width,
            self._obs,
            self._rewards,
            self._terminated,
            self._truncated,
            self._invalid,
            self._conflicts,
            self._scratch,
        )
        step = {  # this step's info of every game, before any reset
            "invalid": self._invalid.copy(),
            "stockpile": self._games[:, E.G_STOCK0].astype(np.int64),
            "engine_conflicts": self._conflicts.copy(),
        }
        rewards = self._rewards.copy()
        terminated, truncated = self._terminated.copy(), self._truncated.copy()
        done = terminated | truncated
        info: dict[str, Any] = {}
        stepped = self._all  # the games whose info is their step's, as in SyncVectorEnv
        if resetting is not None and resetting.any():
            # NEXT_STEP: this step of a finished game is its reset; its action is ignored.
            self._reset_games(resetting)
            rewards[resetting] = 0.0
            terminated[resetting] = truncated[resetting] = done[resetting] = False
            stepped = ~resetting
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._needs_reset = done
        elif self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            # gymnasium's layout: the ended games' last observation and step info, then their
            # reset; the built objects cost nothing on the steps where no game ends.
            last = self._obs[done]  # a copy: the reset overwrites self._obs
            final_obs = np.full(self.num_envs, None, dtype=object)
            for slot, e in enumerate(np.flatnonzero(done)):
                final_obs[e] = last[slot]
            final_info = {k: v.copy() for k, v in step.items()}
            if self.raw_obs:
                final_info["raw_obs"] = self.raw_observation()
            info["final_obs"], info["_final_obs"] = final_obs, done.copy()
            info["final_info"], info["_final_info"] = _add_info({}, final_info, done), done.copy()
            self._reset_games(done)
            stepped = ~done
        _add_info(info, step, stepped, every=stepped is self._all)
        if self.raw_obs:  # the planes of the observation returned (a reset game's: its reset's)
            _add_info(info, {"raw_obs": self.raw_observation()}, self._all, every=True)
        return self._out_obs(), rewards, terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """Invalid-action masks (N, sum(nvec)) bool of the current observation (see MaskMode).

        A game whose source component is all zeros (every own unit visibly busy) keeps its
        all-zero row: `empty_source_mask(masks)` says which; the learner decides what to do.
        """
        unit = self._unit_masks_buffer() if self.mask_mode == MaskMode.FULL else _NO_UNIT_MASKS
        return self._fill_masks(_MASK_CODES[self.mask_mode], unit)

    def unit_action_masks(self) -> np.ndarray:
        """Per-source-cell legal parameters (N, H*W, 29 + H*W) bool, in the later Gym-μRTS
        layout [6 types | 4 move | 4 harvest | 4 return | 4 produce dir | 7 produce type | H*W
        attack]; rows are zero for cells without an idle own unit. Independent of mask_mode."""
        unit = self._unit_masks_buffer()
        self._fill_masks(E.MASK_FULL, unit)
        return unit

    def masks_and_unit_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """`action_masks()` and `unit_action_masks()` together, from one pass in full mode: what
        a learner that masks per chosen source reads at every step."""
        unit = self._unit_masks_buffer()
        if self.mask_mode == MaskMode.FULL:
            return self._fill_masks(E.MASK_FULL, unit), unit
        flat = self._fill_masks(_MASK_CODES[self.mask_mode], _NO_UNIT_MASKS)
        self._fill_masks(E.MASK_FULL, unit)
        return flat, unit

    def raw_observation(self) -> np.ndarray:
        """The five raw integer planes (N, 5, H, W) int32 (FORMAT.md), unclipped."""
        out = np.zeros((self.num_envs, 5, self.height * self.width), np.int32)
        for e in range(self.num_envs):
            E.write_raw(self._units, self._games, e, self.width, out[e])
        return out.reshape(self.num_envs, 5, self.height, self.width)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One RGB frame (H*32, W*32, 3) uint8 per game in `rgb_array` mode."""
        if self.render_mode != "rgb_array":
            return None
        raw = self.raw_observation()
        return tuple(
            render_frame(raw[e], self._terrain.reshape(self.height, self.width))
            for e in range(self.num_envs)
        )

    @property
    def stockpiles(self) -> np.ndarray:
        """Both players' stockpiles (N, 2) int64 (not observable by the agent)."""
        return self._games[:, [E.G_STOCK0, E.G_STOCK1]].astype(np.int64)

    @property
    def episode_steps(self) -> np.ndarray:
        """Steps taken in each game's current episode (N,) int64."""
        return self._games[:, E.G_STEP].astype(np.int64)

    def get_state(self) -> dict[str, np.ndarray]:
        """Every game's full state (copies), for checkpoints: a resumed run continues exactly."""
        return {
            "units": self._units.copy(),
            "games": self._games.copy(),
            "cells": self._cells.copy(),
            "obs": self._obs.copy(),
            "needs_reset": self._needs_reset.copy(),
        }

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what `get_state` returned (same map, num_envs and max_steps)."""
        for key, current in (
            ("units", self._units),
            ("games", self._games),
            ("cells", self._cells),
            ("obs", self._obs),
            ("needs_reset", self._needs_reset),
        ):
            value = np.asarray(state[key])
            if value.shape != current.shape:
                raise ValueError(
                    f"env state {key!r}: expected shape {current.shape}, got {value.shape} "
                    "(a checkpoint of another map, num_envs or max_steps?)"
                )
            current[...] = value
        self._started = True

    # ---- internals ----------------------------------------------------------------------------
    def _unit_masks_buffer(self) -> np.ndarray:
        hw = self.height * self.width
        return np.zeros((self.num_envs, hw, E.UNIT_MASK_WIDTH + hw), bool)

    def _fill_masks(self, mode: int, unit: np.ndarray) -> np.ndarray:
        """Flat masks (N, sum(nvec)); in full mode also each source cell's row of `unit`."""
        out = np.empty((self.num_envs, int(self.nvec.sum())), bool)
        E.fill_masks(
            self._units,
            self._games,
            self._cells,
            self._terrain,
            mode,
            self.height,
            self.width,
            out,
            unit,
        )
        return out

    def _reset_games(self, mask: np.ndarray) -> None:
        for e in np.flatnonzero(mask):
            E.reset_game(
                self._units,
                self._games,
                self._cells,
                self._init_units,
                self._init_games,
                int(e),
                self.width,
                self._obs,
            )

    def _out_obs(self) -> np.ndarray:
        return self._obs.copy() if self.copy_obs else self._obs

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 8):
            raise ValueError(
                f"actions: expected shape ({self.num_envs}, 8) (one 8-integer order per game: "
                f"source cell, type, 4 directions, produce type, attack cell), got {a.shape}"
            )
        check_action_values(a, self.nvec)
        return np.ascontiguousarray(a, dtype=np.int64)


def check_action_values(a: np.ndarray, nvec: np.ndarray) -> None:
    """Raise ValueError unless `a` (N, K) holds integers with 0 <= a[:, k] < nvec[k]."""
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"actions: expected an integer dtype, got {a.dtype}")
    bad = (a < 0) | (a >= nvec)
    if bad.any():
        e, k = np.argwhere(bad)[0]
        raise ValueError(
            f"actions[{e}, {k}] = {a[e, k]} is out of range: component {k} expects "
            f"0 <= value < {nvec[k]} (nvec {nvec.tolist()})"
        )


def _add_info(
    info: dict[str, Any], values: dict[str, np.ndarray], games: np.ndarray, *, every: bool = False
) -> dict[str, Any]:
    """Put batched `values` into `info` as gymnasium's `VectorEnv._add_info` lays them out for
    the games of the (N,) bool mask `games` (`every`: all of them, as `games` says): each key with
    its `_key` mask, rows of other games zeroed (in place), keys dropped when no game gave them."""
    if every:  # the common step: nothing to zero, and a copy is cheaper than np.ones
        for key, value in values.items():
            info[key], info[f"_{key}"] = value, games.copy()
    elif games.any():
        others = ~games
        for key, value in values.items():
            value[others] = 0
            info[key], info[f"_{key}"] = value, games.copy()
    return info


def step_info(info: dict[str, Any], key: str) -> np.ndarray:
    """The values (N, ...) that this step gave for `key` in every game, from a vector `info`.

    In SAME_STEP mode a game that ended this step gave its step's info in `info["final_info"]`
    (and `info` holds its reset info), so e.g. `step_info(info, "invalid")` is the step's (N, 3)
    invalid-action counts of all games and `step_info(info, "raw_obs")` each game's planes before
    any reset. Other modes: `info[key]` (a NEXT_STEP game being reset has zeros: it took no step).
    """
    final = info.get("final_info")
    if final is None or key not in final:
        return info[key]
    if key not in info:  # every game ended
        return final[key]
    ended = final[f"_{key}"]
    out = info[key].copy()
    out[ended] = final[key][ended]
    return out


def empty_source_mask(masks: np.ndarray, cells: int) -> np.ndarray:
    """(N,) bool: games whose mask offers no source unit at all (masks (N, sum(nvec)))."""
    return ~masks[:, :cells].any(axis=1)
