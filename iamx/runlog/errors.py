"""Exceptions of the run-log package.

Each class formats its own message from structured fields, so callers raise them with data
(`RunLogValidationError("/update", "lr", "is missing")`) and tests can check the fields.
"""

from __future__ import annotations

import os


class RunLogError(Exception):
    """Base class: anything that goes wrong while writing or reading a run log."""


class RunLogFileError(RunLogError):
    """A run-log path that cannot be used: missing, unreadable, not MCAP, or already there.

    Attributes:
        path: the path as given.
        problem: what is wrong with it, phrased to follow the path ("does not exist").
    """

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path = os.fspath(path)
        self.problem = problem
        super().__init__(f"run log {self.path!r} {problem}")


class RunLogValidationError(RunLogError):
    """A message that does not match its channel's schema; nothing was written.

    Attributes:
        topic: the channel's topic, e.g. "/episode/train".
        field: dotted path of the offending field ("config.seed"), or None for the message itself.
        problem: what is wrong, phrased to follow the field ("is missing", "expected integer, ...").
    """

    def __init__(self, topic: str, field: str | None, problem: str) -> None:
        self.topic = topic
        self.field = field
        self.problem = problem
        where = "the message" if field is None else f"field {field!r}"
        super().__init__(f"invalid {topic} message: {where} {problem}")
