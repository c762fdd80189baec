"""The sweep's record of every run: ``RESULTS/manifest.json``, rewritten atomically on each change.

Shape (plain JSON, one object)::

    {"format": "iamx-manifest-v1", "grid": "smoke", "updated": "2025-01-01T12:00:00+00:00",
     "runs": {"on-piam__4x4__s1": {"state": "done", "attempts": 1, "error": null,
                                   "returncode": 0, "started": "...", "finished": "...",
                                   "host": "node3", "executor": "local"}, ...}}

``state`` is one of :class:`RunState`. ``attempts`` counts every start of a run, over all sweeps
on this results directory (a resumed run counts again). ``error`` holds the last lines of the
run's ``train.log`` for a failed run. The manifest describes; it does not decide: whether a run is
done is always read from its final checkpoint, so a manifest that is lost or stale is rebuilt.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Any

__all__ = [
    "MANIFEST",
    "Manifest",
    "ManifestError",
    "RunRecord",
    "RunState",
    "now_iso",
    "write_bytes_atomic",
    "write_text_atomic",
]

MANIFEST = "manifest.json"
_FORMAT = "iamx-manifest-v1"


class ManifestError(RuntimeError):
    """A manifest file that exists but is not one this version of iamx wrote."""


class RunState(StrEnum):
    """Where a run stands."""

    PENDING = "pending"
    """Not started yet, or interrupted (its next start resumes from its checkpoint)."""
    RUNNING = "running"
    """Started by the sweep that holds the lock (or by one that was killed: the next sweep
    turns such a run back into pending)."""
    DONE = "done"
    """Its final checkpoint exists."""
    FAILED = "failed"
    """Its last attempt ended without a final checkpoint; ``error`` says how."""


@dataclass(frozen=True)
class RunRecord:
    """One run's entry in the manifest."""

    state: RunState = RunState.PENDING
    attempts: int = 0
    """Starts of this run so far, over every sweep on this results directory."""
    error: str | None = None
    """For a failed run: the exit status and the last lines of its train.log."""
    returncode: int | None = None
    """Exit status of the last attempt's train process (None: none yet, or it never exited
    normally, e.g. its Ray worker died)."""
    started: str | None = None
    """ISO time of the last start."""
    finished: str | None = None
    """ISO time the last attempt ended."""
    host: str | None = None
    """Host that ran the last attempt."""
    executor: str | None = None
    """"local" or "ray"."""

    def to_json(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "state": self.state.value}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunRecord:
        fields = {f.name for f in dataclasses.fields(cls)}
        kept = {k: v for k, v in data.items() if k in fields}
        kept["state"] = RunState(kept.get("state", "pending"))
        return cls(**kept)


class Manifest:
    """The records of a results directory, saved to ``path`` after every change.

    Only the sweep that holds the results directory's lock writes it, from one thread, so
    there is no locking here; readers (``--dry-run``, a user's ``cat``) see whole files only.
    """

    def __init__(self, path: str | os.PathLike[str], grid: str) -> None:
        self.path = Path(path)
        self.grid = grid
        self._runs: dict[str, RunRecord] = {}

    # -- reading --------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike[str], grid: str) -> Manifest:
        """The manifest at `path`, or an empty one if there is none yet."""
        manifest = cls(path, grid)
        try:
            data = json.loads(manifest.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return manifest
        except (OSError, ValueError) as e:
            raise ManifestError(
                f"{manifest.path}: cannot read the manifest ({e}); move it away to rebuild it "
                "from the run directories"
            ) from None
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            raise ManifestError(
                f"{manifest.path}: not an iamx manifest (expected format {_FORMAT!r}); move it "
                "away to rebuild it from the run directories"
            )
        for run_id, record in data.get("runs", {}).items():
            manifest._runs[run_id] = RunRecord.from_json(record)
        return manifest

    def __contains__(self, run_id: str) -> bool:
        return run_id in self._runs

    def __getitem__(self, run_id: str) -> RunRecord:
        return self._runs[run_id]

    def __iter__(self) -> Iterator[str]:
        return iter(self._runs)

    def get(self, run_id: str) -> RunRecord:
        return self._runs.get(run_id, RunRecord())

    def counts(self, run_ids: Iterable[str]) -> dict[RunState, int]:
        """How many of `run_ids` are in each state."""
        out = dict.fromkeys(RunState, 0)
        for rid in run_ids:
            out[self.get(rid).state] += 1
        return out

    # -- writing --------------------------------------------------------------------------------
    def set(self, run_id: str, *, save: bool = True, **changes: Any) -> RunRecord:
        """Change fields of one record (adding it if new) and save the whole file."""
        record = dataclasses.replace(self.get(run_id), **changes)
        self._runs[run_id] = record
        if save:
            self.save()
        return record

    def to_json(self) -> dict[str, Any]:
        return {
            "format": _FORMAT,
            "grid": self.grid,
            "updated": now_iso(),
            "runs": {rid: rec.to_json() for rid, rec in self._runs.items()},
        }

    def save(self) -> None:
        write_text_atomic(self.path, json.dumps(self.to_json(), indent=2) + "\n")


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` so that a reader, or a crash, sees the old file or the new one.

    A uniquely named temp file in the same folder (one filesystem, so the rename is atomic),
    flushed to disk before the rename (so a power loss cannot leave a renamed empty file).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file private (0600); give it the mode a plain open() would, so that
        # other users and nodes sharing the results can read it.
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)  # the only way to read it is to set it; put it straight back
    os.umask(mask)
    return mask


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """UTF-8 `text` to `path` atomically (see :func:`write_bytes_atomic`)."""
    write_bytes_atomic(path, text.encode("utf-8"))
