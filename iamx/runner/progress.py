"""What a sweep shows while it runs.

On a terminal: one tqdm bar over the grid, counted in training steps (so its ETA is meaningful
from the first update on, not only after the first whole run), with runs done/total beside it,
plus one line per running run read from its ``progress.json`` (step/total, steps per second,
mean return of its last 10 episodes, time left at its current speed). Elsewhere (a log file,
CI, a cluster's job output): no bar, one line per run that ends, and every ``status_every``
seconds a plain-text status of the same content, so that a sweep left running for hours under
``nohup`` says how far it is without a terminal.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

from tqdm import tqdm

from iamx.runlog.progress import RunProgress, read_progress

__all__ = ["RunProgress", "SweepDisplay", "format_duration", "read_progress"]


def format_duration(seconds: float, *, to_the_minute: bool = False) -> str:
    """ "1h28m14s", "4m09s", "7s"; `to_the_minute`: "1h28m", "4m" (for estimates)."""
    if to_the_minute:
        h, m = divmod(round(seconds / 60), 60)
        return f"{h}h{m:02d}m" if h else f"{m}m"
    m, s = divmod(round(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s" if m else f"{s}s"


def _line(run_id: str, p: RunProgress | None, width: int) -> str:
    if p is None:
        return f"  {run_id:<{width}}  starting"
    ret = "-" if p.recent_return is None else f"{p.recent_return:.2f}"
    # At the last update's speed: the trainer's sps is per update, so this moves with the
    # machine's load, which is what a user deciding whether to wait wants to know.
    left = max(0, p.total_steps - p.step)
    eta = (
        f"  {format_duration(left / p.sps, to_the_minute=True)} left" if p.sps > 0 and left else ""
    )
    return (
        f"  {run_id:<{width}}  {p.step:>9,}/{p.total_steps:,} steps  {p.sps:>7,.0f} sps  "
        f"return {ret}{eta}"
    )


def _lines(running: dict[str, RunProgress | None]) -> list[str]:
    """One `_line` per running run, their ids padded to one width."""
    width = max((len(r) for r in running), default=0)
    return [_line(rid, p, width) for rid, p in running.items()]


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
        status_every: float = 600.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """`status_every`: seconds between the plain-text status lines of a display that is
        not live (0: none, only the lines of runs that end). `clock` is for tests."""
        self.stream = stream if stream is not None else sys.stderr
        self.live = self.stream.isatty() if live is None else live
        self.name = name
        self.total_runs = total_runs
        self.total_steps = total_steps
        self.status_every = status_every
        self._clock = clock
        self._last_status = clock()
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
        """Update the bar to `steps_done` and the per-run lines to the `running` runs; not
        live, write a status line and the running runs' lines when `status_every` is due."""
        if self._bar is None:
            self._status(done_runs, steps_done, running)
            return
        self._bar.n = min(steps_done, self._bar.total)
        self._bar.set_postfix_str(f"runs {done_runs}/{self.total_runs}", refresh=False)
        self._bar.refresh()
        texts = _lines(running)
        for i, line in enumerate(self._lines):
            line.set_description_str(texts[i] if i < len(texts) else "", refresh=True)

    def _status(
        self, done_runs: int, steps_done: int, running: dict[str, RunProgress | None]
    ) -> None:
        now = self._clock()
        if self.status_every <= 0 or now - self._last_status < self.status_every:
            return
        self._last_status = now
        share = f" ({100 * steps_done / self.total_steps:.0f} %)" if self.total_steps else ""
        head = (
            f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')} {self.name}: {done_runs}/{self.total_runs} "
            f"runs done, {steps_done:,}/{self.total_steps:,} steps{share}"
        )
        self.event("\n".join([head, *_lines(running)]))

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
