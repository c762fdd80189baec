"""`progress.json`: a run's last progress report, beside its log.

The trainer replaces it atomically after every update (`iamx.learn.ppo`), so that a sweep can
show every run's progress without reading its log (`iamx.runner.progress`), and a report can
tell a run stopped short of its total steps, whose log a signal closed cleanly mid-run
(`iamx.report.build`). Plain JSON: reading it imports nothing of the trainer or the runner.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

__all__ = ["PROGRESS_FILE", "RunProgress", "read_progress"]

PROGRESS_FILE = "progress.json"


@dataclass(frozen=True)
class RunProgress:
    """A run's ``progress.json``, written by the trainer after every update."""

    step: int
    update: int
    total_steps: int
    recent_return: float | None
    sps: float
    resumed_from: int | None = None
    """Global step the training process writing it resumed from; None if it started at 0."""


def read_progress(run_dir: Path) -> RunProgress | None:
    """The run's last progress report, or None before its first update (or if unreadable)."""
    try:
        data = json.loads((run_dir / PROGRESS_FILE).read_text())
        return RunProgress(
            int(data["step"]),
            int(data["update"]),
            int(data["total_steps"]),
            None if data.get("recent_return") is None else float(data["recent_return"]),
            float(data.get("sps") or 0.0),
            None if data.get("resumed_from") is None else int(data["resumed_from"]),
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None
