"""The reference simulator replays every Java-engine trace in tests/golden/ exactly.

Each trace is one episode recorded from the Java engine (see tests/golden/FORMAT.md): applying
the recorded actions to `ReferenceSim` must give, at every step, the same raw observation,
reward, done flag, invalid-action counters, player-0 stockpile and engine-conflict count.
A second test regenerates the random traces' actions with the traces' own generator, which pins
the exact order of each unit's legal-action list (A.3).
"""

from __future__ import annotations

import gzip
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from iamx.envs.maps import GameMap, load_map, study_map_for_file
from tests.envs.reference_sim import AGENT, ReferenceSim

GOLDEN_DIR = Path(__file__).resolve().parent.parent / "golden"
EXPECTED_TRACES = 41
EXPECTED_STEPS = 8161
TRACES = sorted(GOLDEN_DIR.glob("*.jsonl.gz"))


# ----------------------------------------------------------------------------------------------
# A tiny trace reader (the package's own lives in iamx/envs/golden.py)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trace:
    name: str
    header: dict[str, Any]
    reset: dict[str, Any]  # the t = 0 line
    steps: list[dict[str, Any]]  # the lines t = 1..T


def read_trace(path: Path) -> Trace:
    with gzip.open(path, "rt") as f:
        lines = [json.loads(line) for line in f if line.strip()]
    header, reset, *steps = lines
    assert header.get("header") is True, f"{path.name}: first line is not a header"
    assert reset["t"] == 0 and [s["t"] for s in steps] == list(range(1, len(steps) + 1))
    return Trace(path.name.removesuffix(".jsonl.gz"), header, reset, steps)


def trace_map(header: dict[str, Any]) -> GameMap:
    """A study map by its engine file name, any other map from tests/golden/maps/."""
    study = study_map_for_file(header["map_file"])
    return load_map(study if study is not None else GOLDEN_DIR / "maps" / header["map_file"])


def describe_obs_diff(expected: np.ndarray, actual: np.ndarray, width: int) -> str:
    planes = ("hp", "resources", "owner+1", "type+1", "action")
    diffs = [
        f"{planes[p]}@(x={c % width},y={c // width}): expected {expected[p, c]}, "
        f"actual {actual[p, c]}"
        for p, c in zip(*np.nonzero(expected != actual), strict=True)
    ]
    return "; ".join(diffs[:8]) + (f"; ... ({len(diffs)} cells)" if len(diffs) > 8 else "")


# ----------------------------------------------------------------------------------------------
# The replay
# ----------------------------------------------------------------------------------------------


def test_golden_folder_is_complete() -> None:
    """The replay below must not pass vacuously: every shipped trace is there."""
    assert GOLDEN_DIR.is_dir(), f"expected the golden traces in {GOLDEN_DIR}, folder missing"
    assert len(TRACES) == EXPECTED_TRACES, (
        f"expected {EXPECTED_TRACES} traces in {GOLDEN_DIR}, found {len(TRACES)} "
        "(copy them from shared/golden/)"
    )
    steps = sum(len(read_trace(p).steps) for p in TRACES)
    assert steps == EXPECTED_STEPS, f"expected {EXPECTED_STEPS} steps in all, found {steps}"


# An empty folder gives one failing case rather than pytest's silent "empty parameter set" skip.
@pytest.mark.parametrize("path", TRACES or [None], ids=lambda p: p.name if p else "no-traces")
def test_replay_matches_trace(path: Path | None) -> None:
    assert path is not None, f"no *.jsonl.gz traces found in {GOLDEN_DIR}"
    trace = read_trace(path)
    game_map = trace_map(trace.header)
    sim = ReferenceSim(game_map)
    obs = sim.reset()
    np.testing.assert_array_equal(obs, np.array(trace.reset["obs"]), err_msg=f"{trace.name} reset")
    assert sim.stockpiles[AGENT] == trace.reset["res0"], f"{trace.name} reset: res0"

    for line in trace.steps:
        obs, reward, done, counters, res0, conflicts = sim.step(line["action"])
        where = f"{trace.name} step {line['t']} (action {line['action']})"
        expected_obs = np.array(line["obs"])
        if not np.array_equal(obs, expected_obs):
            diff = describe_obs_diff(expected_obs, obs, game_map.width)
            pytest.fail(f"{where}: obs differs: {diff}")
        expected = {
            "reward": line["reward"],
            "done": line["done"],
            "null": line["null"],
            "owner": line["ownership"],
            "busy": line["busy"],
            "res0": line["res0"],
            "engine_conflict": line.get("engine_conflict", 0),
            "time": line["time"],
        }
        actual = {
            "reward": reward,
            "done": done,
            **counters,
            "res0": res0,
            "engine_conflict": conflicts,
            "time": sim.time,
        }
        for field, value in expected.items():
            assert actual[field] == value, (
                f"{where}: {field} expected {value!r} actual {actual[field]!r}"
            )
    assert done or len(trace.steps) == trace.header["max_steps"], f"{trace.name}: trace too short"


# ----------------------------------------------------------------------------------------------
# The random traces' generator, to pin the legal-action order
# ----------------------------------------------------------------------------------------------


class JavaRandom:
    """java.util.Random: the 48-bit linear congruential generator, bit for bit."""

    MULTIPLIER = 0x5DEECE66D
    MASK = (1 << 48) - 1

    def __init__(self, seed: int) -> None:
        self.seed = (seed ^ self.MULTIPLIER) & self.MASK

    def next(self, bits: int) -> int:
        self.seed = (self.seed * self.MULTIPLIER + 0xB) & self.MASK
        value = self.seed >> (48 - bits)
        return value - (1 << 32) if value >= 1 << 31 else value  # Java's (int) cast

    def next_int(self, bound: int) -> int:
        if bound & -bound == bound:  # a power of two
            return (bound * self.next(31)) >> 31
        while True:
            bits = self.next(31)
            value = bits % bound
            if bits - value + (bound - 1) < 1 << 31:  # Java: no int overflow
                return value

    def next_double(self) -> float:
        return ((self.next(26) << 27) + self.next(27)) * 2.0**-53


def mixed_generator_action(rng: JavaRandom, sim: ReferenceSim, prev_obs: np.ndarray) -> list[int]:
    """One action of the traces' MixedGen (tests/golden/FORMAT.md), drawn from `sim`'s state."""
    cells = sim.width * sim.height
    if rng.next_double() < 0.5:
        # The study's source mask: own unit whose action plane is 0.
        candidates = np.flatnonzero((prev_obs[2] == 1) & (prev_obs[4] == 0))
        if len(candidates):
            source = int(candidates[rng.next_int(len(candidates))])
        else:
            source = rng.next_int(cells)
    else:
        source = rng.next_int(cells)
    action = [source, rng.next_int(6)] + [rng.next_int(4) for _ in range(4)]
    action += [rng.next_int(7), rng.next_int(cells)]
    unit = sim.unit_at(source % sim.width, source // sim.width)
    if rng.next_double() < 0.7 and unit is not None and unit.player == AGENT:
        legal = sim.legal_actions(unit)  # ignores whether the unit is busy, as in the generator
        chosen = legal[rng.next_int(len(legal))]
        for index, value in chosen.to_vector(unit, sim.width).items():
            action[index] = value
    return action


RANDOM_TRACES = [p for p in TRACES if "_seed" in p.name]


@pytest.mark.parametrize("path", RANDOM_TRACES or [None], ids=lambda p: p.name if p else "none")
def test_mixed_generator_reproduces_trace_actions(path: Path | None) -> None:
    """Regenerating the random traces' actions from the simulator's own legal-action lists gives
    the recorded actions: any difference in the lists' content or order would change the draws."""
    assert path is not None, f"no *_seed*.jsonl.gz traces found in {GOLDEN_DIR}"
    trace = read_trace(path)
    sim = ReferenceSim(trace_map(trace.header))
    obs = sim.reset()
    rng = JavaRandom(trace.header["seed"])
    for line in trace.steps:
        action = mixed_generator_action(rng, sim, obs)
        assert action == line["action"], (
            f"{trace.name} step {line['t']}: action expected {line['action']} actual {action}"
        )
        obs = sim.step(action)[0]
