"""Reference traces recorded from the Java engine (golden/FORMAT.md), and replaying them.

`verify_trace` replays a trace's actions through `MiningVecEnv` and compares, step by step, the
raw observation, reward, done, the three invalid-action counters, player 0's stockpile and (where
the trace records it) the engine's conflict count. The first difference is reported.
"""

from __future__ import annotations

import gzip
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from iamx.envs.maps import GameMap, MapError, load_map, study_map_for_file

FORMAT = "gym-microrts-mining-golden-v1"


class TraceError(ValueError):
    """A trace file that cannot be read, or whose map cannot be found."""


@dataclass(frozen=True)
class Trace:
    path: Path
    header: dict[str, Any]
    reset: dict[str, Any]
    steps: list[dict[str, Any]] = field(repr=False)


@dataclass(frozen=True)
class Mismatch:
    trace: Path
    step: int
    field: str
    expected: Any
    actual: Any

    def __str__(self) -> str:
        return (
            f"{self.trace}: step {self.step}: {self.field}: expected {self.expected}, "
            f"actual {self.actual}"
        )


def load_trace(path: str | Path) -> Trace:
    """Read a trace (.jsonl or .jsonl.gz)."""
    path = Path(path)
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt") as f:
            lines = [json.loads(line) for line in f if line.strip()]
    except (OSError, EOFError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TraceError(f"{path}: cannot read trace ({e})") from None
    if len(lines) < 2 or not lines[0].get("header") or lines[0].get("format") != FORMAT:
        raise TraceError(f"{path}: expected a header line with format {FORMAT!r} and a reset line")
    return Trace(path, lines[0], lines[1], lines[2:])


def trace_map(trace: Trace) -> GameMap:
    """The trace's map: a study map by its engine file name, else `maps/<map_file>` beside it."""
    map_file = trace.header.get("map_file", "")
    study = study_map_for_file(map_file)
    if study is not None:
        return load_map(study)
    candidate = trace.path.parent / "maps" / Path(map_file).name
    if not candidate.exists():
        raise TraceError(
            f"{trace.path}: map_file {map_file!r} is not a study map, "
            f"and {candidate} does not exist"
        )
    try:
        return load_map(candidate)
    except MapError as e:
        raise TraceError(f"{trace.path}: {e}") from None


def verify_trace(trace: Trace) -> tuple[int, Mismatch | None]:
    """Replay a trace; returns (steps matched, first mismatch or None)."""
    from iamx.envs.vector import MiningVecEnv  # the engine compiles on first use

    game_map = trace_map(trace)
    env = MiningVecEnv(
        1,
        game_map,
        frame_skip=int(trace.header.get("frame_skip", 9)),
        max_steps=int(trace.header.get("max_steps", 200)),
        autoreset_mode=AutoresetMode.DISABLED,
        raw_obs=True,
    )
    _, info = env.reset()
    mismatch = _compare(trace, 0, trace.reset, info["raw_obs"][0], env.stockpiles[0, 0], None)
    if mismatch:
        return 0, mismatch
    for i, line in enumerate(trace.steps):
        t = line.get("t", i + 1)
        _, reward, terminated, _, info = env.step(np.asarray([line["action"]], np.int64))
        actual = {
            "reward": float(reward[0]),
            "done": bool(terminated[0]),
            "null": int(info["invalid"][0, 0]),
            "busy": int(info["invalid"][0, 1]),
            "ownership": int(info["invalid"][0, 2]),
            "engine_conflict": int(info["engine_conflicts"][0]),
            "time": int(t) * (env.frame_skip + 1),
        }
        mismatch = _compare(trace, t, line, info["raw_obs"][0], info["stockpile"][0], actual)
        if mismatch:
            return i, mismatch
    return len(trace.steps), None


PLANES = ("obs[0] hit points", "obs[1] resources", "obs[2] owner", "obs[3] type", "obs[4] action")


def _compare(
    trace: Trace,
    t: int,
    line: dict[str, Any],
    raw: np.ndarray,
    stock: int,
    actual: dict[str, Any] | None,
) -> Mismatch | None:
    expected_obs = np.asarray(line["obs"], np.int64).reshape(raw.shape)
    for p in range(5):
        diff = np.argwhere(expected_obs[p] != raw[p])
        if len(diff):
            y, x = diff[0]
            return Mismatch(
                trace.path,
                t,
                f"{PLANES[p]} at cell {y * raw.shape[2] + x} (x={x}, y={y})",
                int(expected_obs[p, y, x]),
                int(raw[p, y, x]),
            )
    if "res0" in line and int(line["res0"]) != int(stock):
        return Mismatch(trace.path, t, "res0 (player 0 stockpile)", line["res0"], int(stock))
    if actual is None:
        return None
    for key in ("reward", "done", "null", "busy", "ownership", "engine_conflict"):
        expected = line.get(key, 0 if key == "engine_conflict" else None)
        if expected is None:
            continue
        if key == "done":
            expected = bool(expected)
        if expected != actual[key]:
            return Mismatch(trace.path, t, key, expected, actual[key])
    return None
