"""What a sweep shows while it runs.

On a terminal: one tqdm bar over the grid, counted in training steps (so its ETA is meaningful
from the first update on, not only after the first whole run), with runs done/total beside it,
plus one line per running run read from its ``progress.json`` (step/total, steps per second,
mean return of its last 10 episodes). Elsewhere (a log file, CI, a cluster's job output): no
bar, one line per run that ends.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from tqdm import tqdm

__all__ = ["RunProgress", "SweepDisplay", "read_progress"]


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
        data = json.loads((run_dir / "progress.json").read_text())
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


def _line(run_id: str, p: RunProgress | None, width: int) -> str:
    if p is None:
        return f"  {run_id:<{width}}  starting"
    ret = "-" if p.recent_return is None else f"{p.recent_return:.2f}"
    return (
        f"  {run_id:<{width}}  {p.step:>9,}/{p.total_steps:,} steps  {p.sps:>7,.0f} sps  "
        f"return {ret}"
    )


class SweepDisplay:
    """The progress view; :meth:`refresh` is cheap enough to call twice a second."""

    def __init__(
        self,
        name: str,
        total_runs: int,
        total_steps: int,
        slots: int,
        *,
        stream: TextIO | None = None,
        live: bool | None = None,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.live = self.stream.isatty() if live is None else live
        self.total_runs = total_runs
        self._bar: tqdm | None = None
        self._lines: list[tqdm] = []
        if self.live:
            self._bar = tqdm(
                total=total_steps,
                unit="step",
                unit_scale=True,
                desc=name,
                file=self.stream,
                dynamic_ncols=True,
                position=0,
            )
            self._lines = [
                tqdm(total=0, bar_format="{desc}", file=self.stream, position=i + 1, leave=False)
                for i in range(max(0, slots))
            ]

    def refresh(
        self, done_runs: int, steps_done: int, running: dict[str, RunProgress | None]
    ) -> None:
        """Update the bar to `steps_done` and the per-run lines to the `running` runs."""
        if self._bar is None:
            return
        self._bar.n = min(steps_done, self._bar.total)
        self._bar.set_postfix_str(f"runs {done_runs}/{self.total_runs}", refresh=False)
        self._bar.refresh()
        width = max((len(r) for r in running), default=0)
        items = list(running.items())
        for i, line in enumerate(self._lines):
            text = _line(items[i][0], items[i][1], width) if i < len(items) else ""
            line.set_description_str(text, refresh=True)

    def event(self, text: str) -> None:
        """A line that stays: a run finished or failed, a note."""
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        for line in self._lines:
            line.close()
        if self._bar is not None:
            self._bar.close()
        self._lines, self._bar = [], None
