"""Checkpoints: everything a run needs to continue exactly, in a file that cannot run code.

Saved atomically (temp file in the same folder, then rename), loaded with
`torch.load(..., weights_only=True)`, so a checkpoint from someone else is data, never code: only
tensors, numbers, strings, lists, tuples and dicts may be in it. RNG states are converted to such
types (numpy's MT19937 key becomes a list of ints).
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

LATEST = "latest.pt"
FINAL = "final.pt"


class CheckpointError(RuntimeError):
    """A checkpoint file that cannot be read or does not fit the run."""


def rng_state() -> dict[str, Any]:
    """python `random`, numpy's global generator and torch's CPU (and CUDA) generators."""
    kind, key, pos, has_gauss, gauss = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": [kind, key.tolist(), int(pos), int(has_gauss), float(gauss)],
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    kind, key, pos, has_gauss, gauss_np = state["numpy"]
    np.random.set_state((kind, np.asarray(key, np.uint32), pos, has_gauss, gauss_np))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | os.PathLike[str], state: dict[str, Any]) -> None:
    """Write `state` to `path` atomically: a crash leaves the previous checkpoint intact."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint as data only (`weights_only=True`)."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except Exception as e:  # torch raises several types for foreign or damaged files
        raise CheckpointError(f"{path}: not a loadable iamx checkpoint ({_why(e)})") from None


def _why(e: Exception) -> str:
    """torch's reason in a few words: its data-only refusal runs to a page of advice (one piece
    of which, loading with weights_only=False, is exactly what must not be done with a file
    from elsewhere), and a file that is not a torch file at all gives a bare pickle opcode."""
    lines = str(e).strip().splitlines()
    first = lines[0] if lines else ""
    if first.startswith("Weights only load failed"):
        return "it holds objects other than tensors and plain data, or is not a torch file"
    if isinstance(e, KeyError) or not first:  # pickle read a stray byte as an opcode
        return "not a torch file"
    return first[:200]
