"""The replay buffer: memory-mapped files in the run folder, resumable exactly without ever
being written whole at a checkpoint.

**Layout.** Transition j (j = 0, 1, ... in the order they were added; a step of N games adds N,
game e's at j = t*N + e) lives in slot ``j % P`` of five ``.npy`` files under
``RUN/replay/``: the observation the action was taken in (in the env's dtype: μRTS's 0/1
planes stay uint8), its mask (bit-packed; only for variants that read masks), the action, the
training reward (after any penalty) and whether the episode ended with it. The next state of a
transition that did not end its episode is transition j + N's; one that ended it needs none,
because episodes that end, by termination or by time limit, are terminal here, as the study's
PPO treats the time limit. So a transition costs one observation, not two.

**Masks per source** (μRTS's ``mask_mode = "full"``): a sixth file holds, bit-packed, every
source cell's own legal actions in the state (``unit_rows``, what the env's
``unit_action_masks()`` gives), because the target needs the row of whichever source the
online network picks in s', which is known only when the minibatch is drawn: `unit_rows`
reads one row per sampled state. 43.8 kB a transition on 24x24, 1.7 kB on 10x10.

**The window.** The buffer holds the last `capacity` transitions, [added − capacity, added);
minibatches are drawn from it with numpy's global generator (which the checkpoint restores).

**Exact resume.** The files hold P = capacity + slack slots, slack ≥ the transitions added
between two checkpoints (`checkpoint_interval` iterations). A checkpoint records only `added`.
After it, training writes transitions [added_ckpt, ...), into the slots of transitions
[added_ckpt − P, ...), all older than the checkpoint's window [added_ckpt − capacity,
added_ckpt) as long as at most `slack` are written before the next checkpoint: so a run killed
at any moment (SIGKILL included) finds its checkpoint's whole window intact on disk, and
resuming is just setting `added` back. No undo journal is needed, and a checkpoint costs a
flush of what the page cache already holds. (The slots written after the checkpoint are
outside the window and are overwritten again as the resumed run replays those steps.)
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["REPLAY_DIR", "ReplayBuffer", "ReplaySample"]

REPLAY_DIR = "replay"


class ReplaySample(dict):
    """A minibatch as numpy arrays: obs, mask (or None), action, returns (n-step, discounted),
    discount (γ^n, 0 where the window ended its episode), next_obs, next_mask (or None), and
    the slots of obs and next_obs (`ReplayBuffer.unit_rows` reads them)."""


class ReplayBuffer:
    """N games' transitions in memory-mapped files under `folder` (module docstring)."""

    def __init__(
        self,
        folder: str | os.PathLike[str],
        *,
        capacity: int,
        slack: int,
        num_envs: int,
        obs_shape: Sequence[int],
        obs_dtype: np.dtype | type,
        mask_width: int,
        num_components: int,
        unit_rows: tuple[int, int] = (0, 0),
    ) -> None:
        self.folder = Path(folder)
        self.capacity, self.slack, self.num_envs = int(capacity), int(slack), int(num_envs)
        self.slots = self.capacity + self.slack
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.obs_dtype = np.dtype(obs_dtype)
        self.mask_width = int(mask_width)
        self.num_components = int(num_components)
        # (sources, row width): each state's legal actions per source cell; (0, 0): none kept
        self.unit_shape = (int(unit_rows[0]), int(unit_rows[1]))
        self.added = 0
        self._arrays: dict[str, np.memmap] | None = None

    # ---- size -------------------------------------------------------------------------------
    def fields(self) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """File name -> (shape, dtype) of each array."""
        out = {
            "obs": ((self.slots, *self.obs_shape), self.obs_dtype),
            "action": ((self.slots, self.num_components), np.dtype(np.int32)),
            "reward": ((self.slots,), np.dtype(np.float32)),
            "done": ((self.slots,), np.dtype(np.bool_)),
        }
        if self.mask_width:
            out["mask"] = ((self.slots, math.ceil(self.mask_width / 8)), np.dtype(np.uint8))
        sources, width = self.unit_shape
        if sources:
            out["unit_rows"] = ((self.slots, sources, math.ceil(width / 8)), np.dtype(np.uint8))
        return out

    @property
    def nbytes(self) -> int:
        """Bytes of the files (the data; .npy headers add 128 bytes per file)."""
        return sum(math.prod(shape) * dtype.itemsize for shape, dtype in self.fields().values())

    def check_fits(self, where: str = "dqn_buffer_size", *, disk: bool = True) -> None:
        """ValueError naming the capacity if the files would not fit this machine's memory (a
        sampled minibatch touches random slots, so the buffer must stay in the page cache) or,
        with `disk`, the free disk of the run folder's filesystem."""
        per_slot = self.nbytes / self.slots
        limits = [("memory", _physical_memory())]
        if disk:
            existing = next(p for p in (self.folder, *self.folder.parents) if p.exists())
            limits.append((f"free disk at {existing}", shutil.disk_usage(existing).free))
        for what, limit in limits:
            if limit is not None and self.nbytes > limit:
                fit = max(0, int(limit // per_slot) - self.slack)
                raise ValueError(
                    f"{where} {self.capacity:,}: the replay buffer takes "
                    f"{self.nbytes / 2**30:.2f} GiB ({self.capacity:,} + {self.slack:,} slots of "
                    f"{per_slot:,.0f} bytes), more than this machine's {what} "
                    f"({limit / 2**30:.2f} GiB); valid: at most {fit:,}"
                )

    # ---- files ------------------------------------------------------------------------------
    def create(self) -> None:
        """New files (any old ones replaced); the buffer is empty."""
        self.folder.mkdir(parents=True, exist_ok=True)
        self._arrays = {
            name: np.lib.format.open_memmap(
                self.folder / f"{name}.npy", mode="w+", dtype=dtype, shape=shape
            )
            for name, (shape, dtype) in self.fields().items()
        }
        self.added = 0

    def reopen(self, added: int) -> None:
        """The files of a checkpointed run, cut back to its checkpoint: `added` transitions."""
        arrays = {}
        for name, (shape, dtype) in self.fields().items():
            path = self.folder / f"{name}.npy"
            try:
                array = np.lib.format.open_memmap(path, mode="r+")
            except FileNotFoundError:
                raise ValueError(
                    f"{path}: missing; the replay buffer of this run is gone, so it cannot "
                    "resume exactly (delete the run folder to start afresh)"
                ) from None
            if array.shape != shape or array.dtype != dtype:
                raise ValueError(
                    f"{path}: shape {array.shape} {array.dtype}, expected {shape} {dtype}"
                )
            arrays[name] = array
        self._arrays = arrays
        self.added = int(added)

    def flush(self) -> None:
        """Push the mapped pages to the files (a checkpoint does it; a SIGKILL'd process's
        pages reach the files anyway through the page cache)."""
        for array in (self._arrays or {}).values():
            array.flush()

    def close(self) -> None:
        self.flush()
        self._arrays = None

    def delete(self) -> None:
        self._arrays = None
        shutil.rmtree(self.folder, ignore_errors=True)

    @property
    def is_open(self) -> bool:
        return self._arrays is not None

    def end_episodes(self) -> None:
        """Mark the last step's transitions as ending their episodes: the games restart (a
        resumed gymnasium env), so no stored state follows them."""
        if self.added:
            last = (self.added - self.num_envs + np.arange(self.num_envs)) % self.slots
            self._arrays["done"][last] = True

    # ---- data -------------------------------------------------------------------------------
    def add(
        self,
        obs: np.ndarray,
        mask: np.ndarray | None,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        unit_rows: np.ndarray | None = None,
    ) -> None:
        """One step of the N games: obs (N, *obs_shape), mask (N, A) bool or None, action
        (N, K), reward (N,), done (N,); unit_rows (N, sources, width) bool where kept."""
        a = self._arrays
        slots = (self.added + np.arange(self.num_envs)) % self.slots
        a["obs"][slots] = obs
        a["action"][slots] = action
        a["reward"][slots] = reward
        a["done"][slots] = done
        if self.mask_width:
            a["mask"][slots] = np.packbits(np.asarray(mask, bool), axis=1)
        if self.unit_shape[0]:
            a["unit_rows"][slots] = np.packbits(np.asarray(unit_rows, bool), axis=2)
        self.added += self.num_envs

    @property
    def size(self) -> int:
        return min(self.added, self.capacity)

    def can_sample(self, n_step: int) -> bool:
        """Whether some transition has its whole n-step window (and its next state) stored."""
        return self._high(n_step) > self._low

    @property
    def _low(self) -> int:
        return max(0, self.added - self.capacity)

    def _high(self, n_step: int) -> int:
        # transition j needs j + k*N for k <= n: the next state of the last one is stored
        return self.added - n_step * self.num_envs

    def sample(self, batch: int, n_step: int, gamma: float) -> ReplaySample:
        """`batch` transitions uniformly from the window (numpy's global generator), with their
        n-step returns: R = Σ_{k<n} γ^k r_{j+kN} up to the first transition that ends its
        episode, bootstrapped with γ^n from the state n steps later if none does."""
        a, N = self._arrays, self.num_envs
        lo, hi = self._low, self._high(n_step)
        j = lo + np.random.randint(0, hi - lo, size=batch).astype(np.int64)
        returns = np.zeros(batch, np.float64)
        alive = np.ones(batch, bool)
        for k in range(n_step):
            slot = (j + k * N) % self.slots
            returns += np.where(alive, gamma**k * a["reward"][slot].astype(np.float64), 0.0)
            alive &= ~a["done"][slot]
        first, last = j % self.slots, (j + n_step * N) % self.slots
        return ReplaySample(
            obs=np.asarray(a["obs"][first]),
            mask=self._masks(first),
            action=np.asarray(a["action"][first], np.int64),
            returns=returns.astype(np.float32),
            discount=np.where(alive, gamma**n_step, 0.0).astype(np.float32),
            next_obs=np.asarray(a["obs"][last]),
            next_mask=self._masks(last),
            slot=first,
            next_slot=last,
        )

    def unit_rows(self, slots: np.ndarray, sources: np.ndarray) -> np.ndarray:
        """(B, width) bool: the legal actions of source `sources[i]` in the state of slot
        `slots[i]` (a `sample`'s slot or next_slot)."""
        packed = self._arrays["unit_rows"][np.asarray(slots), np.asarray(sources)]
        return np.unpackbits(packed, axis=1, count=self.unit_shape[1]).astype(bool)

    def _masks(self, slots: np.ndarray) -> np.ndarray | None:
        if not self.mask_width:
            return None
        packed = self._arrays["mask"][slots]
        return np.unpackbits(packed, axis=1, count=self.mask_width).astype(bool)

    def state_dict(self) -> dict[str, Any]:
        return {"added": self.added, "capacity": self.capacity, "slots": self.slots}


def _physical_memory() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # not a POSIX system: no check
        return None
