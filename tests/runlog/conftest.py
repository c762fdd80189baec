"""Fixtures of the run-log tests: a hostile run directory and a synthetic training stream."""

from collections.abc import Callable
from pathlib import Path

import pytest

from .messages import Stream, training_messages

# A run directory named like the worst a user or a grid could produce.
HOSTILE_NAME = "run dir 'single' \"double\" $x\nnewline"


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    path = tmp_path / HOSTILE_NAME
    path.mkdir()
    return path


@pytest.fixture
def stream() -> Callable[[range], Stream]:
    return training_messages
