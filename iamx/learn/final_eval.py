"""The final evaluation a grid asks of every finished run, and whether a run's log holds it.

A grid's ``[final_eval]`` table (``episodes = 20``, ``modes = ["sampled", "greedy"]``) makes
`iamx sweep` play each finished run's final policy with the mask removed, once per mode, as
``iamx eval RUN --mask-removed --episodes N [--greedy] --record`` would (seed 0), and record
each result in the run's log. "sampled" is the study's masking-removed evaluation (the policy's
actions drawn from its unmasked distribution); "greedy" takes each component's mode, as
sb3-contrib's ``evaluate_policy`` does by default.

This module only reads run files (it imports no trainer, as the runner must not): the sweep asks
it which evaluations a run still lacks, so that a resumed sweep evaluates exactly those, and a
run evaluated by hand with the same settings is not evaluated again.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from iamx.runlog import RunLogFileError, read_run_log

__all__ = [
    "DONE_MARKER",
    "FINAL_CHECKPOINT",
    "FINAL_EVAL_MODES",
    "LATEST_CHECKPOINT",
    "RUN_LOG",
    "FinalEval",
    "missing_final_evals",
    "parse_modes",
    "recorded_final_evals",
]

FINAL_EVAL_MODES = ("sampled", "greedy")
# The trainer's file names (iamx.learn.ppo DONE, POLICY, CHECKPOINTS, RUN_LOG; checkpoint.FINAL),
# spelled here so that the runner asks without importing the trainer; test_final_eval runs both.
# The runner takes DONE_MARKER, RUN_LOG and the checkpoint paths from here too: one copy on
# its side.
DONE_MARKER, FINAL_CHECKPOINT = "done.json", "checkpoints/final.pt"
LATEST_CHECKPOINT = "checkpoints/latest.pt"  # checkpoint.LATEST: where a run resumes from
_POLICY, RUN_LOG = "policy.pt", "run.mcap"


@dataclass(frozen=True)
class FinalEval:
    """Evaluate a finished run's final policy with the mask removed: `episodes` games per mode."""

    episodes: int = 20
    modes: tuple[str, ...] = FINAL_EVAL_MODES

    def __post_init__(self) -> None:
        n = self.episodes
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"episodes must be a positive integer, got {n!r}")
        object.__setattr__(self, "modes", parse_modes(self.modes))

    def cli_args(self) -> list[str]:
        """The `iamx train` flags that ask for this evaluation."""
        return ["--final-eval", str(self.episodes), "--final-eval-modes", ",".join(self.modes)]


def parse_modes(modes: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Modes as a tuple in their canonical order; "sampled,greedy" or a sequence of names."""
    names = [m.strip() for m in modes.split(",")] if isinstance(modes, str) else list(modes)
    if not names or not all(isinstance(m, str) for m in names):
        raise ValueError(f"modes must be a non-empty list of {FINAL_EVAL_MODES}, got {modes!r}")
    unknown = [m for m in names if m not in FINAL_EVAL_MODES]
    if unknown:
        raise ValueError(
            f"modes: unknown {', '.join(map(repr, unknown))}; expected some of "
            f"{', '.join(FINAL_EVAL_MODES)}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"modes: each mode once, got {modes!r}")
    return tuple(m for m in FINAL_EVAL_MODES if m in names)


def recorded_final_evals(run_dir: str | Path, final_eval: FinalEval) -> dict[str, dict]:
    """mode -> the latest `/eval` message of the run's log that is `final_eval`'s evaluation in
    that mode: it played the finished run's last step with the mask removed, greedy or sampled
    as the mode says, over `episodes` games, whoever ran it. Empty for a run that is not
    finished or whose log cannot be read."""
    run = Path(run_dir)
    try:
        step = int(json.loads((run / DONE_MARKER).read_text())["global_step"])
        evals = read_run_log(run / RUN_LOG).evals
    except (OSError, ValueError, KeyError, TypeError, RunLogFileError):
        return {}
    wanted = {"step": step, "mask_removed": True, "episodes": final_eval.episodes}
    found = {}
    for e in evals:
        if all(e.get(k) == v for k, v in wanted.items()):
            found["greedy" if e.get("deterministic") else "sampled"] = e
    return {m: found[m] for m in final_eval.modes if m in found}


def missing_final_evals(run_dir: str | Path, final_eval: FinalEval | None) -> tuple[str, ...]:
    """The modes of `final_eval` whose evaluation (`recorded_final_evals`) the run's log lacks:
    none for a run that is not finished, has no final policy to play (a run from before
    `policy.pt` whose checkpoints are not on this machine), or when `final_eval` is None. A log
    that cannot be read lacks all of them (evaluating appends to it, which reports why)."""
    run = Path(run_dir)
    if final_eval is None or not (run / DONE_MARKER).exists():
        return ()
    if not (run / _POLICY).exists() and not (run / FINAL_CHECKPOINT).exists():
        return ()
    have = recorded_final_evals(run, final_eval)
    return tuple(m for m in final_eval.modes if m not in have)
